//! `sppkit render`: a frame range into a folder of frame files, resumable:
//! frames already on disk that were made the same way are kept.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use frames::FrameInfo;
use progress::Progress;
use scene::{CameraPath, Scene};

use crate::RenderError;
use crate::camera::Camera;
use crate::lanes::Lockstep;
use crate::renderer::{RenderSettings, Renderer};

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
    /// How the paths are traced side by side; `None` takes
    /// [`Lockstep::preferred`]. Every choice renders the same bits.
    pub lockstep: Option<Lockstep>,
}

#[derive(Clone, Debug, Default)]
pub struct SequenceReport {
    pub rendered: Vec<u32>,
    pub skipped: Vec<u32>,
    pub nonfinite_samples: u64,
    pub bvh_build_time: Duration,
    /// How the paths were traced side by side; `None` where no frame was rendered.
    pub lockstep: Option<Lockstep>,
    pub render_time: Duration,
    pub paths: u64,
    pub rays: u64,
}

pub const RENDERER_NAME: &str = concat!("sppkit ", env!("CARGO_PKG_VERSION"));

/// Renders every frame of the range that is not already on disk with the same settings.
/// `progress` follows the paths traced, and is told of frames with NaN or
/// infinite samples.
pub fn render_sequence(job: &SequenceJob, progress: &dyn Progress) -> Result<SequenceReport, RenderError> {
    job.settings.validate()?;
    if job.frames.is_empty() {
        return Err(RenderError::Settings(format!(
            "frames {}..{} is empty; the range is half-open, so 0..10 is frames 0 to 9",
            job.frames.start, job.frames.end
        )));
    }
    if let Some(lockstep) = job.lockstep.filter(|lockstep| !lockstep.is_supported()) {
        return Err(RenderError::Settings(format!(
            "lockstep {}: this processor lacks its instructions; it runs {}",
            lockstep.name(),
            Lockstep::supported().iter().map(|supported| supported.name()).collect::<Vec<_>>().join(", ")
        )));
    }
    job.camera_path
        .check_frames(job.frames.clone())
        .map_err(|problem| RenderError::Settings(format!("camera {}: {problem}", job.camera_name)))?;
    // Other frame ranges of the same render may be rendered into the folder at
    // the same time (a cluster job's shards).
    let _locks = files::lock_frames(&job.out_dir, job.frames.clone())?;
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
        aovs_only: job.settings.aovs_only,
        materials: job.settings.materials,
        masking: job.settings.masking,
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

    let renderer = Renderer::new(job.scene).with_lockstep(job.lockstep.unwrap_or_else(Lockstep::preferred));
    report.bvh_build_time = renderer.bvh.build_time;
    report.lockstep = Some(renderer.lockstep());
    let settings = &job.settings;
    let total_paths = pending.len() as u64 * settings.width as u64 * settings.height as u64 * settings.spp as u64;
    progress.start(total_paths, "paths");
    let progress = PathsDone { progress, paths_done: AtomicU64::new(0), start: Instant::now() };
    let rendering = AtomicBool::new(true);
    let result = std::thread::scope(|scope| {
        // The bar follows paths as tiles finish, so a long frame shows progress and an ETA.
        let ticker = scope.spawn(|| {
            while rendering.load(Ordering::Relaxed) {
                progress.progress.set_position(progress.paths_done.load(Ordering::Relaxed));
                std::thread::park_timeout(Duration::from_millis(200));
            }
        });
        let result = render_pending(job, &renderer, &pending, &info_for, &progress, &mut report);
        // Timed before the ticker is joined, and the ticker woken rather
        // than left to sleep out its 200 ms: either would add up to 0.2 s to
        // every render and quantise its paths/s.
        report.render_time = progress.start.elapsed();
        rendering.store(false, Ordering::Relaxed);
        ticker.thread().unpark();
        result
    });
    result?;
    progress.progress.finish();
    report.paths = progress.paths_done.into_inner();
    Ok(report)
}

/// Paths traced so far, reported to the caller's progress.
struct PathsDone<'a> {
    progress: &'a dyn Progress,
    paths_done: AtomicU64,
    start: Instant,
}

fn render_pending(
    job: &SequenceJob,
    renderer: &Renderer,
    pending: &[u32],
    info_for: &dyn Fn(u32) -> FrameInfo,
    progress: &PathsDone,
    report: &mut SequenceReport,
) -> Result<(), RenderError> {
    for (index, &frame) in pending.iter().enumerate() {
        let rate =
            progress.paths_done.load(Ordering::Relaxed) as f64 / progress.start.elapsed().as_secs_f64().max(1e-9) / 1e6;
        progress.progress.status(&format!("frame {}/{}, {rate:.2} M paths/s", index + 1, pending.len()));
        let camera = Camera::new(job.camera_path.at(frame), job.settings.width, job.settings.height);
        let rendered = renderer.render_frame(&camera, frame, &job.settings, &progress.paths_done);
        let info = FrameInfo { nonfinite_samples: rendered.nonfinite_samples, ..info_for(frame) };
        let path = job.out_dir.join(frames::file_name(frame));
        rendered.frame.write(&path, &info)?;
        if rendered.nonfinite_samples > 0 {
            progress.progress.say(&format!(
                "warning: {}: {} NaN or infinite samples were left out of the pixel averages",
                path.display(),
                rendered.nonfinite_samples
            ));
        }
        report.nonfinite_samples += rendered.nonfinite_samples;
        report.rays += rendered.rays;
        report.rendered.push(frame);
        progress.progress.set_position(progress.paths_done.load(Ordering::Relaxed));
    }
    Ok(())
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
