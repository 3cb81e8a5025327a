//! sppkit's renderer: a scene and a camera path to EXR frames.
//!
//! Each pixel sample is keyed by (seed, frame, pixel, sample), so a frame's bits
//! do not depend on the thread count; tiles are rendered in parallel with rayon
//! into owned buffers, with no locks.

pub mod bvh;
pub mod camera;
pub mod integrator;
pub mod light;
pub mod material;
pub mod sampler;

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use frames::{Frame, FrameInfo};
use glam::{DVec3, Vec3};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use scene::{CameraPath, Scene};

use crate::bvh::Bvh;
use crate::camera::Camera;
use crate::integrator::Integrator;
use crate::light::Lights;
use crate::sampler::Sampler;

#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("{}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    #[error(transparent)]
    Frame(#[from] frames::FrameError),
    #[error("{}: already holds a frame rendered otherwise ({difference}); pass --update to replace such frames or --force to re-render all", path.display())]
    Mismatch { path: PathBuf, difference: String },
    #[error("{0}")]
    Settings(String),
    #[error(transparent)]
    Scene(#[from] scene::SceneError),
    #[error(transparent)]
    Files(#[from] files::Error),
}

impl RenderError {
    pub fn io(path: &Path, error: std::io::Error) -> Self {
        Self::Io { path: path.to_path_buf(), error }
    }
}

/// What to render, apart from the scene and camera.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderSettings {
    pub width: u32,
    pub height: u32,
    pub spp: u32,
    pub seed: u64,
    /// Indirect bounces after the first hit; 0 is direct light only.
    pub max_bounces: u32,
}

impl RenderSettings {
    pub fn validate(&self) -> Result<(), RenderError> {
        if self.width == 0 || self.height == 0 {
            return Err(RenderError::Settings(format!(
                "--width and --height must be at least 1, got {}x{}",
                self.width, self.height
            )));
        }
        if self.spp == 0 {
            return Err(RenderError::Settings("--spp must be at least 1".into()));
        }
        let pixels = u64::from(self.width) * u64::from(self.height);
        let needed = pixels * FRAME_BYTES_PER_PIXEL;
        if let Some(available) = files::available_memory_bytes().filter(|&available| needed > available) {
            return Err(RenderError::Settings(format!(
                "a {}x{} frame needs about {:.1} GiB while it is rendered and written, \
                 and this machine has {:.1} GiB available",
                self.width,
                self.height,
                needed as f64 / files::GIB,
                available as f64 / files::GIB
            )));
        }
        Ok(())
    }
}

/// Peak bytes per pixel of a frame being rendered and written: the tiles'
/// results, the frame's ten floats, and the EXR encoder's copy of them; a
/// bound on the peak memory `sppkit render` reports (docs/DESIGN.md).
pub const FRAME_BYTES_PER_PIXEL: u64 = 160;

/// A frame with the count of samples that were NaN or infinite and left out.
pub struct RenderedFrame {
    pub frame: Frame,
    pub nonfinite_samples: u64,
}

const TILE: u32 = 16;

pub struct Renderer<'a> {
    pub scene: &'a Scene,
    pub bvh: Bvh,
    pub lights: Lights,
}

impl<'a> Renderer<'a> {
    pub fn new(scene: &'a Scene) -> Self {
        Self { scene, bvh: Bvh::build(scene), lights: Lights::new(scene) }
    }

    /// Renders one frame; `paths_done` is advanced by each tile's paths as it finishes.
    pub fn render_frame(
        &self,
        camera: &Camera,
        frame_number: u32,
        settings: &RenderSettings,
        paths_done: &AtomicU64,
    ) -> RenderedFrame {
        let integrator =
            Integrator { scene: self.scene, bvh: &self.bvh, lights: &self.lights, max_bounces: settings.max_bounces };
        let (width, height) = (settings.width, settings.height);
        let tiles: Vec<(u32, u32)> = (0..height.div_ceil(TILE))
            .flat_map(|ty| (0..width.div_ceil(TILE)).map(move |tx| (tx * TILE, ty * TILE)))
            .collect();
        let rendered: Vec<(Vec<PixelSums>, (u32, u32))> = tiles
            .par_iter()
            .map(|&(x0, y0)| {
                let mut pixels = Vec::with_capacity((TILE * TILE) as usize);
                for y in y0..(y0 + TILE).min(height) {
                    for x in x0..(x0 + TILE).min(width) {
                        pixels.push(render_pixel(&integrator, camera, frame_number, settings, x, y));
                    }
                }
                paths_done.fetch_add(pixels.len() as u64 * settings.spp as u64, Ordering::Relaxed);
                (pixels, (x0, y0))
            })
            .collect();

        let n = width as usize * height as usize;
        let mut frame = Frame {
            width: width as usize,
            height: height as usize,
            color: vec![[0.0; 3]; n],
            albedo: vec![[0.0; 3]; n],
            normal: vec![[0.0; 3]; n],
            depth: vec![0.0; n],
        };
        let mut nonfinite_samples = 0;
        for (pixels, (x0, y0)) in rendered {
            let tile_width = (x0 + TILE).min(width) - x0;
            for (i, sums) in pixels.into_iter().enumerate() {
                let (x, y) = (x0 + i as u32 % tile_width, y0 + i as u32 / tile_width);
                let index = y as usize * width as usize + x as usize;
                nonfinite_samples += sums.nonfinite as u64;
                let finite = (settings.spp - sums.nonfinite).max(1) as f32;
                let samples = settings.spp as f32;
                frame.color[index] = (sums.radiance / finite as f64).as_vec3().to_array();
                frame.albedo[index] = (sums.albedo / samples).to_array();
                frame.normal[index] = sums.normal.normalize_or_zero().to_array();
                frame.depth[index] = if sums.hits > 0 { sums.depth / sums.hits as f32 } else { 0.0 };
            }
        }
        RenderedFrame { frame, nonfinite_samples }
    }
}

/// Sums over one pixel's samples.
struct PixelSums {
    /// In f64: thousands of samples of high dynamic range would lose digits in f32.
    radiance: DVec3,
    albedo: Vec3,
    normal: Vec3,
    depth: f32,
    hits: u32,
    nonfinite: u32,
}

fn render_pixel(
    integrator: &Integrator,
    camera: &Camera,
    frame: u32,
    settings: &RenderSettings,
    x: u32,
    y: u32,
) -> PixelSums {
    let pixel = y as u64 * settings.width as u64 + x as u64;
    let mut sums =
        PixelSums { radiance: DVec3::ZERO, albedo: Vec3::ZERO, normal: Vec3::ZERO, depth: 0.0, hits: 0, nonfinite: 0 };
    for sample_index in 0..settings.spp {
        let mut sampler = Sampler::new(settings.seed, frame, pixel, sample_index);
        // Box filter: a uniform position inside the pixel.
        let [jx, jy] = sampler.next_2d();
        let direction = camera.direction(x as f32 + jx, y as f32 + jy);
        let sample = integrator.sample(camera.position, direction, &mut sampler);
        if sample.radiance.is_finite() {
            sums.radiance += sample.radiance.as_dvec3();
        } else {
            sums.nonfinite += 1;
        }
        sums.albedo += sample.albedo;
        sums.normal += sample.normal;
        if let Some(depth) = sample.depth {
            sums.depth += depth;
            sums.hits += 1;
        }
    }
    sums
}

/// What to do with frame files already in the output folder.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExistingFrames {
    /// Keep frames made with the same settings, scene and camera; refuse to
    /// mix in others (the safe default, which resumes an interrupted render).
    Keep,
    /// Keep matching frames, re-render the others (what `make` wants when an
    /// input changed).
    Update,
    /// Re-render every frame.
    Replace,
}

/// A frame range and where its files go.
pub struct SequenceJob<'a> {
    pub scene: &'a Scene,
    pub camera_path: &'a CameraPath,
    /// What the headers record as the camera (the camera file, or how it was chosen).
    pub camera_name: String,
    pub settings: RenderSettings,
    pub frames: Range<u32>,
    pub out_dir: PathBuf,
    pub existing: ExistingFrames,
    pub show_progress: bool,
}

#[derive(Clone, Debug, Default)]
pub struct SequenceReport {
    pub rendered: Vec<u32>,
    pub skipped: Vec<u32>,
    pub nonfinite_samples: u64,
    pub bvh_build_time: Duration,
    pub render_time: Duration,
    pub paths: u64,
}

pub const RENDERER_NAME: &str = concat!("sppkit ", env!("CARGO_PKG_VERSION"));

/// Renders every frame of the range that is not already on disk with the same settings.
pub fn render_sequence(job: &SequenceJob) -> Result<SequenceReport, RenderError> {
    job.settings.validate()?;
    if job.frames.is_empty() {
        return Err(RenderError::Settings(format!(
            "--frames {}..{} is empty; it is half-open, so 0..10 is frames 0 to 9",
            job.frames.start, job.frames.end
        )));
    }
    job.camera_path
        .check_frames(job.frames.clone())
        .map_err(|problem| RenderError::Settings(format!("camera {}: {problem}", job.camera_name)))?;
    let _lock = files::lock(&job.out_dir)?;
    std::fs::create_dir_all(&job.out_dir).map_err(|err| RenderError::io(&job.out_dir, err))?;
    let scene_name = job.scene.source.display().to_string();
    let scene_digest = job.scene.digest()?;
    let camera_digest = job.camera_path.digest();
    // What every frame's header records; `frame` and the non-finite count vary.
    let header = FrameInfo {
        spp: job.settings.spp,
        seed: job.settings.seed,
        frame: 0,
        max_bounces: job.settings.max_bounces,
        scene: scene_name,
        scene_digest,
        camera: job.camera_name.clone(),
        camera_digest,
        nonfinite_samples: 0,
        renderer: RENDERER_NAME.to_string(),
    };
    let info_for = |frame| FrameInfo { frame, ..header.clone() };

    let mut report = SequenceReport::default();
    let mut pending = Vec::new();
    for frame in job.frames.clone() {
        let path = job.out_dir.join(frames::file_name(frame));
        let keep = match job.existing {
            _ if !path.exists() => false,
            ExistingFrames::Replace => false,
            ExistingFrames::Keep => {
                check_existing(&path, &info_for(frame), &job.settings)?;
                true
            }
            ExistingFrames::Update => check_existing(&path, &info_for(frame), &job.settings).is_ok(),
        };
        if keep { report.skipped.push(frame) } else { pending.push(frame) }
    }
    if pending.is_empty() {
        return Ok(report);
    }

    let renderer = Renderer::new(job.scene);
    report.bvh_build_time = renderer.bvh.build_time;
    let settings = &job.settings;
    let total_paths = pending.len() as u64 * settings.width as u64 * settings.height as u64 * settings.spp as u64;
    let progress = Progress {
        bar: progress_bar(total_paths, job.show_progress),
        paths_done: AtomicU64::new(0),
        start: Instant::now(),
    };
    let rendering = AtomicBool::new(true);
    let result = std::thread::scope(|scope| {
        // The bar follows paths as tiles finish, so a long frame shows progress and an ETA.
        scope.spawn(|| {
            while rendering.load(Ordering::Relaxed) {
                progress.bar.set_position(progress.paths_done.load(Ordering::Relaxed));
                std::thread::sleep(Duration::from_millis(200));
            }
        });
        let result = render_pending(job, &renderer, &pending, &info_for, &progress, &mut report);
        rendering.store(false, Ordering::Relaxed);
        result
    });
    result?;
    progress.bar.finish();
    report.render_time = progress.start.elapsed();
    report.paths = progress.paths_done.into_inner();
    Ok(report)
}

/// Paths traced so far, shown on a bar.
struct Progress {
    bar: ProgressBar,
    paths_done: AtomicU64,
    start: Instant,
}

fn render_pending(
    job: &SequenceJob,
    renderer: &Renderer,
    pending: &[u32],
    info_for: &dyn Fn(u32) -> FrameInfo,
    progress: &Progress,
    report: &mut SequenceReport,
) -> Result<(), RenderError> {
    for (index, &frame) in pending.iter().enumerate() {
        let rate =
            progress.paths_done.load(Ordering::Relaxed) as f64 / progress.start.elapsed().as_secs_f64().max(1e-9) / 1e6;
        progress.bar.set_message(format!("frame {}/{}, {rate:.2} M paths/s", index + 1, pending.len()));
        let camera = Camera::new(job.camera_path.at(frame), job.settings.width, job.settings.height);
        let rendered = renderer.render_frame(&camera, frame, &job.settings, &progress.paths_done);
        let info = FrameInfo { nonfinite_samples: rendered.nonfinite_samples, ..info_for(frame) };
        let path = job.out_dir.join(frames::file_name(frame));
        rendered.frame.write(&path, &info)?;
        if rendered.nonfinite_samples > 0 {
            progress.bar.println(format!(
                "warning: {}: {} NaN or infinite samples were left out of the pixel averages",
                path.display(),
                rendered.nonfinite_samples
            ));
        }
        report.nonfinite_samples += rendered.nonfinite_samples;
        report.rendered.push(frame);
        progress.bar.set_position(progress.paths_done.load(Ordering::Relaxed));
    }
    Ok(())
}

fn progress_bar(paths: u64, visible: bool) -> ProgressBar {
    if !visible {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(paths);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {percent}% of paths, {msg}, ETA {eta}")
            .expect("the template is valid")
            .progress_chars("=> "),
    );
    bar
}

/// A frame already on disk is kept only if it was made the way this job would make it.
fn check_existing(path: &Path, expected: &FrameInfo, settings: &RenderSettings) -> Result<(), RenderError> {
    let (found, [width, height]) = FrameInfo::read(path)?;
    let mut differences = found.differences(expected);
    if (width as u32, height as u32) != (settings.width, settings.height) {
        differences.push(format!("size {width}x{height} vs {}x{}", settings.width, settings.height));
    }
    if differences.is_empty() {
        Ok(())
    } else {
        Err(RenderError::Mismatch { path: path.to_path_buf(), difference: differences.join(", ") })
    }
}
