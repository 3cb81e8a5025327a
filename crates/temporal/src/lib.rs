//! A noisy sequence accumulated along the camera's motion. Each pixel's
//! first hit (its depth along its ray) is reprojected into the frames up to
//! `window` before and after; where the pixel it lands on saw the same
//! surface (its depth within a tolerance of the distance to the point, its
//! normal within an angle), that pixel's de-modulated colour joins the
//! mean. The mean is re-modulated by the pixel's own albedo, so texture
//! stays sharp while the lighting gets up to `2 window + 1` times the
//! samples. Scenes are static, so only the camera moves; view-dependent
//! shading (glossy highlights) is averaged over the window's viewpoints,
//! the bias this trades for less noise.
//!
//! The output is a data set like its input whose `color.npy` holds the
//! accumulated colour; its manifest records how ([`dataset::Accumulation`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use dataset::npy::ArrayWriter;
use dataset::{Accumulation, Buffer, Crop, Dataset, DatasetError, modulation};
use glam::Vec3;
use progress::Progress;
use rayon::prelude::*;
use render::camera::Camera;
use scene::CameraPath;

#[derive(Debug, thiserror::Error)]
pub enum TemporalError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Frame(#[from] frames::FrameError),
    #[error(transparent)]
    Files(#[from] files::Error),
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
}

/// How far a pixel looks and what counts as the same surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Settings {
    /// Frames either side.
    pub window: u32,
    /// The largest difference between a reprojected pixel's depth and the
    /// distance to the point, as a fraction of that distance.
    pub depth_tolerance: f32,
    /// The least cosine between the two pixels' normals.
    pub normal_cosine: f32,
}

impl Default for Settings {
    fn default() -> Self {
        Self { window: 8, depth_tolerance: 0.02, normal_cosine: 0.9 }
    }
}

/// The buffers of one frame that reprojection reads.
struct View {
    camera: Camera,
    demodulated: Vec<[f32; 3]>,
    normal: Vec<[f32; 3]>,
    depth: Vec<f32>,
}

/// Where the depth of a data set's frames is read: its guide render's
/// frames, which are less noisy, else its own.
pub fn depth_source(input: &Dataset) -> PathBuf {
    PathBuf::from(input.manifest.guides.as_ref().map_or(&input.manifest.source, |guides| &guides.source))
}

fn load_view(input: &Dataset, camera_path: &CameraPath, index: usize) -> Result<View, TemporalError> {
    let manifest = &input.manifest;
    let (width, height) = (manifest.width, manifest.height);
    let frame = manifest.frames.start + index as u32;
    let crop = Crop { frames: index..index + 1, rows: 0..height, columns: 0..width };
    let triples = |values: Vec<f32>| values.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect::<Vec<_>>();
    let path = depth_source(input).join(frames::file_name(frame));
    let (depth_frame, _) = frames::Frame::read(&path)?;
    if (depth_frame.width, depth_frame.height) != (width, height) {
        return Err(TemporalError::Invalid {
            path,
            message: format!(
                "is {}x{}, and the data set {} is {width}x{height}",
                depth_frame.width,
                depth_frame.height,
                input.path.display()
            ),
        });
    }
    Ok(View {
        camera: Camera::new(camera_path.at(frame), width as u32, height as u32),
        demodulated: triples(input.read_crop(Buffer::DemodulatedColor, &crop)?),
        normal: triples(input.read_crop(Buffer::Normal, &crop)?),
        depth: depth_frame.depth,
    })
}

/// The accumulated colour of frame `target` from the `views` around it
/// (`views[target]` among them), re-modulated by `albedo`.
fn accumulate_frame(
    views: &BTreeMap<usize, View>,
    target: usize,
    albedo: &[f32],
    epsilon: f32,
    settings: &Settings,
    (width, height): (usize, usize),
) -> (Vec<f32>, u64) {
    let own = &views[&target];
    let rows: Vec<(Vec<f32>, u64)> = (0..height)
        .into_par_iter()
        .map(|y| {
            let mut row = Vec::with_capacity(width * 3);
            let mut samples = 0u64;
            for x in 0..width {
                let pixel = y * width + x;
                let mut sum = own.demodulated[pixel].map(f64::from);
                let mut count = 1u32;
                let depth = own.depth[pixel];
                // A pixel that hit nothing (depth 0) sees the sky: its own.
                if depth > 0.0 {
                    let point = own.camera.position + depth * own.camera.direction(x as f32 + 0.5, y as f32 + 0.5);
                    let normal = Vec3::from(own.normal[pixel]);
                    for (_, view) in views.iter().filter(|&(&index, _)| index != target) {
                        let Some(found) = same_surface(view, point, normal, settings, (width, height)) else {
                            continue;
                        };
                        let value = view.demodulated[found];
                        if value.iter().all(|v| v.is_finite()) {
                            for (total, v) in sum.iter_mut().zip(value) {
                                *total += f64::from(v);
                            }
                            count += 1;
                        }
                    }
                }
                samples += u64::from(count);
                for (c, total) in sum.iter().enumerate() {
                    let mean = (*total / f64::from(count)) as f32;
                    row.push(modulation::remodulate(mean, albedo[pixel * 3 + c], epsilon));
                }
            }
            (row, samples)
        })
        .collect();
    let samples = rows.iter().map(|(_, samples)| samples).sum();
    (rows.into_iter().flat_map(|(row, _)| row).collect(), samples)
}

/// The pixel of `view` whose first hit is `point` on a surface facing
/// `normal`, if there is one.
fn same_surface(
    view: &View,
    point: Vec3,
    normal: Vec3,
    settings: &Settings,
    (width, height): (usize, usize),
) -> Option<usize> {
    let (fx, fy) = view.camera.project(point)?;
    if !(fx >= 0.0 && fy >= 0.0 && fx < width as f32 && fy < height as f32) {
        return None;
    }
    let pixel = fy as usize * width + fx as usize;
    let distance = (point - view.camera.position).length();
    let same_depth = (view.depth[pixel] - distance).abs() <= settings.depth_tolerance * distance;
    let same_facing = Vec3::from(view.normal[pixel]).dot(normal) >= settings.normal_cosine;
    (same_depth && same_facing).then_some(pixel)
}

/// The float32 values a loaded view holds per pixel (colour, normal,
/// depth), and those of the frame file its depth is read from.
const VIEW_VALUES_PER_PIXEL: u64 = 7;
const FRAME_FILE_VALUES_PER_PIXEL: u64 = 10;

/// Refuses a window whose views, held at once, would not fit in the memory
/// `available`.
fn check_views_fit(input: &Dataset, window: u32, available: Option<u64>) -> Result<(), TemporalError> {
    let manifest = &input.manifest;
    let pixels = (manifest.width * manifest.height) as u64;
    let views = (2 * u64::from(window) + 1).min(manifest.frame_count() as u64);
    let needed = (views * VIEW_VALUES_PER_PIXEL + FRAME_FILE_VALUES_PER_PIXEL).saturating_mul(pixels * 4);
    match available {
        Some(available) if needed > available => Err(TemporalError::Invalid {
            path: input.path.clone(),
            message: format!(
                "a window of {window} frames either side at {}x{} holds {views} frames at once, about {:.1} GiB, \
                 and this machine has {:.1} GiB available; give a smaller window",
                manifest.width,
                manifest.height,
                needed as f64 / files::GIB,
                available as f64 / files::GIB
            ),
        }),
        _ => Ok(()),
    }
}

/// Writes at `out` a copy of the data set `input` whose colour is
/// accumulated along `camera_path` (the path it was rendered along), its
/// other arrays linked; the depth comes from [`depth_source`]'s frames.
/// Returns what the manifest records.
pub fn accumulate(
    input: &Dataset,
    camera_path: &CameraPath,
    out: &Path,
    settings: Settings,
    progress: &dyn Progress,
) -> Result<Accumulation, TemporalError> {
    let manifest = &input.manifest;
    if camera_path.digest() != manifest.camera_digest {
        return Err(TemporalError::Invalid {
            path: input.path.join(dataset::MANIFEST),
            message: format!(
                "was rendered along camera {} (digest {}), not along the camera path given",
                manifest.camera, manifest.camera_digest
            ),
        });
    }
    if manifest.accumulation.is_some() {
        return Err(TemporalError::Invalid {
            path: input.path.clone(),
            message: "is accumulated already; accumulate the data set it was made from".into(),
        });
    }
    dataset::check_replaceable(&input.path, "the data set it accumulates", out)?;
    let (width, height, frames) = (manifest.width, manifest.height, manifest.frame_count());
    check_views_fit(input, settings.window, files::available_memory_bytes())?;
    let staged = files::StagedFolder::new(out)?;
    dataset::link_arrays(input, staged.path(), &[dataset::COLOR_ARRAY])?;
    let mut color = ArrayWriter::create(
        &staged.path().join(dataset::COLOR_ARRAY),
        [frames as u64, height as u64, width as u64, 3],
    )?;
    let window = settings.window as usize;
    let mut views = BTreeMap::new();
    let mut samples = 0u64;
    let counter = progress::Counter::start(progress, frames as u64, "frames");
    for target in 0..frames {
        let around = target.saturating_sub(window)..(target + window + 1).min(frames);
        views.retain(|&index, _| around.contains(&index));
        for index in around {
            if let std::collections::btree_map::Entry::Vacant(slot) = views.entry(index) {
                slot.insert(load_view(input, camera_path, index)?);
            }
        }
        let crop = Crop { frames: target..target + 1, rows: 0..height, columns: 0..width };
        let albedo = input.read_crop(Buffer::Albedo, &crop)?;
        let (values, frame_samples) =
            accumulate_frame(&views, target, &albedo, manifest.demodulation_epsilon, &settings, (width, height));
        color.write_frame(&values)?;
        samples += frame_samples;
        counter.advance();
    }
    color.finish()?;
    let accumulation = Accumulation {
        window: settings.window,
        depth_source: depth_source(input).display().to_string(),
        depth_tolerance: settings.depth_tolerance,
        normal_cosine: settings.normal_cosine,
        mean_samples: samples as f64 / (frames * width * height) as f64,
    };
    // Another denoiser's output of the frames is of their colour before accumulation: left out.
    let manifest =
        dataset::Manifest { accumulation: Some(accumulation.clone()), prefiltered: None, ..manifest.clone() };
    let path = staged.path().join(dataset::MANIFEST);
    let text = serde_json::to_string_pretty(&manifest).expect("a manifest serialises") + "\n";
    std::fs::write(&path, text).map_err(|err| DatasetError::io(&path, err))?;
    staged.commit()?;
    Ok(accumulation)
}
