//! EXR frame folder -> data set, checked as it is packed.

use std::path::{Path, PathBuf};

use frames::{Frame, FrameInfo};

use crate::npy::ArrayWriter;
use crate::{Dataset, DatasetError, FORMAT_VERSION, Guides, MANIFEST, Manifest};

#[derive(Clone, Debug)]
pub struct BuildOptions {
    pub demodulation_epsilon: f32,
    /// Pack frames with NaN or infinite values instead of refusing them.
    pub allow_nonfinite: bool,
    /// Pack only these frame numbers (all of them must be present); by
    /// default every frame in the folder.
    pub frame_range: Option<std::ops::Range<u32>>,
    /// A frame folder of the same scene, camera path and resolution whose
    /// albedo and normal buffers replace the frames' own (see
    /// [`crate::Guides`]).
    pub guides: Option<PathBuf>,
}

#[derive(Clone, Debug)]
pub struct BuildReport {
    pub manifest: Manifest,
    pub bytes_written: u64,
    /// Positions (frame, x, y, channel) of the first NaN or infinite colour values.
    pub nonfinite_examples: Vec<(u32, usize, usize, usize)>,
    /// The data set already there had this manifest, so it was kept untouched.
    pub unchanged: bool,
}

/// How many non-finite positions an error or report lists.
const EXAMPLES: usize = 5;

/// Packs every `frame_NNNNN.exr` of `frames_dir` into the data set `out`.
///
/// The frames must be contiguous, of one resolution, and made with one scene,
/// camera, spp, seed and bounce count. The data set is written to a temporary
/// folder beside `out` and renamed when complete; an existing `out` is
/// replaced only then. `progress` follows the frames packed.
pub fn build(
    frames_dir: &Path,
    out: &Path,
    options: &BuildOptions,
    progress: &dyn progress::Progress,
) -> Result<BuildReport, DatasetError> {
    if !(options.demodulation_epsilon > 0.0 && options.demodulation_epsilon.is_finite()) {
        return Err(DatasetError::invalid(
            out,
            format!("the de-modulation epsilon must be positive, got {}", options.demodulation_epsilon),
        ));
    }
    check_replaceable(frames_dir, "the frame folder", out)?;
    let mut files = frames::list(frames_dir)?;
    if let Some(range) = &options.frame_range {
        files.retain(|(number, _)| range.contains(number));
        if let Some(missing) = range.clone().find(|n| files.iter().all(|(number, _)| number != n)) {
            return Err(DatasetError::invalid(
                frames_dir,
                format!("has no frame {missing} of the requested range {}..{}", range.start, range.end),
            ));
        }
    }
    let (first_number, first_path) =
        files.first().cloned().ok_or_else(|| DatasetError::invalid(frames_dir, "holds no frame_NNNNN.exr files"))?;
    for (index, (number, path)) in files.iter().enumerate() {
        let expected = first_number + index as u32;
        if *number != expected {
            return Err(DatasetError::invalid(
                path,
                format!("frames are not contiguous: frame {expected} is missing before it"),
            ));
        }
    }
    let (first_info, [width, height]) = FrameInfo::read(&first_path)?;
    if first_info.aovs_only {
        return Err(DatasetError::invalid(
            frames_dir,
            "was rendered with --aovs-only: its frames have albedo and normal but no colour; \
             pass it as --guides of a data set packed from a render with colour",
        ));
    }

    let staged = files::StagedFolder::new(out)?;
    let mut report = pack(&files, &first_info, (width, height), frames_dir, staged.path(), options, progress)?;
    // Frames with the same headers are the same renders (rendering is
    // deterministic), so a data set whose manifest would not change is left as
    // it is, files and modification times: make then sees nothing new
    // downstream of a render that changed nothing.
    let existing = Manifest::load(&out.join(MANIFEST)).ok();
    if existing.as_ref() == Some(&report.manifest) && Dataset::open(out).is_ok() {
        report.unchanged = true;
        return Ok(report);
    }
    staged.commit()?;
    Ok(report)
}

fn pack(
    files: &[(u32, PathBuf)],
    first: &FrameInfo,
    (width, height): (usize, usize),
    frames_dir: &Path,
    folder: &Path,
    options: &BuildOptions,
    progress: &dyn progress::Progress,
) -> Result<BuildReport, DatasetError> {
    let shape = [files.len() as u64, height as u64, width as u64, 3];
    let mut guides = None;
    let mut color = ArrayWriter::create(&folder.join("color.npy"), shape)?;
    let mut albedo = ArrayWriter::create(&folder.join("albedo.npy"), shape)?;
    let mut normal = ArrayWriter::create(&folder.join("normal.npy"), shape)?;
    let mut nonfinite_values = 0u64;
    let mut nonfinite_examples = Vec::new();
    let packed = progress::Counter::start(progress, files.len() as u64, "frames");
    for (number, path) in files {
        let (mut frame, info) = Frame::read(path)?;
        check_same_origin(path, first, &info, (width, height), (frame.width, frame.height))?;
        if let Some(guide_dir) = &options.guides {
            let guide_path = guide_dir.join(frames::file_name(*number));
            let (guide, guide_info) = Frame::read(&guide_path)?;
            check_same_path(&guide_path, &info, &guide_info, (width, height), (guide.width, guide.height))?;
            guides.get_or_insert(Guides {
                source: guide_dir.display().to_string(),
                spp: guide_info.spp,
                seed: guide_info.seed,
            });
            frame.albedo = guide.albedo;
            frame.normal = guide.normal;
        }
        for (pixel, value) in frame.color.iter().enumerate() {
            for (channel, v) in value.iter().enumerate() {
                if !v.is_finite() {
                    nonfinite_values += 1;
                    if nonfinite_examples.len() < EXAMPLES {
                        nonfinite_examples.push((*number, pixel % width, pixel / width, channel));
                    }
                }
            }
        }
        if nonfinite_values > 0 && !options.allow_nonfinite {
            let positions: Vec<String> = nonfinite_examples
                .iter()
                .map(|(f, x, y, c)| format!("frame {f} pixel ({x}, {y}) channel {c}"))
                .collect();
            return Err(DatasetError::invalid(
                path,
                format!(
                    "{nonfinite_values} NaN or infinite colour values, first at {}; pass --allow-nonfinite to pack them anyway",
                    positions.join(", ")
                ),
            ));
        }
        color.write_frame(frame.color.as_flattened())?;
        albedo.write_frame(frame.albedo.as_flattened())?;
        normal.write_frame(frame.normal.as_flattened())?;
        packed.advance();
    }
    drop(packed);
    color.finish()?;
    albedo.finish()?;
    normal.finish()?;

    let first_number = files[0].0;
    let manifest = Manifest {
        format_version: FORMAT_VERSION,
        scene: first.scene.clone(),
        scene_digest: first.scene_digest.clone(),
        camera: first.camera.clone(),
        camera_digest: first.camera_digest.clone(),
        spp: first.spp,
        seed: first.seed,
        max_bounces: first.max_bounces,
        width,
        height,
        frames: first_number..first_number + files.len() as u32,
        renderer: first.renderer.clone(),
        demodulation_epsilon: options.demodulation_epsilon,
        nonfinite_values,
        source: frames_dir.display().to_string(),
        guides,
        prefiltered: None,
        accumulation: None,
    };
    let manifest_path = folder.join(MANIFEST);
    let text = serde_json::to_string_pretty(&manifest).expect("a manifest serialises");
    std::fs::write(&manifest_path, text + "\n").map_err(|err| DatasetError::io(&manifest_path, err))?;
    let bytes_written = 3 * (files.len() * height * width * 3 * 4) as u64;
    Ok(BuildReport { manifest, bytes_written, nonfinite_examples, unchanged: false })
}

fn check_same_origin(
    path: &Path,
    first: &FrameInfo,
    info: &FrameInfo,
    first_size: (usize, usize),
    size: (usize, usize),
) -> Result<(), DatasetError> {
    let mut differences = info.differences(first);
    if size != first_size {
        differences.push(format!("resolution {}x{} vs {}x{}", size.0, size.1, first_size.0, first_size.1));
    }
    if differences.is_empty() {
        Ok(())
    } else {
        Err(DatasetError::invalid(path, format!("differs from the first frame: {}", differences.join(", "))))
    }
}

/// A guide frame must show the same frame of the same scene along the same
/// camera path, at the same resolution; its spp, seed and bounces are its own.
fn check_same_path(
    path: &Path,
    frame: &FrameInfo,
    guide: &FrameInfo,
    size: (usize, usize),
    guide_size: (usize, usize),
) -> Result<(), DatasetError> {
    let mut differences = Vec::new();
    if guide.frame != frame.frame {
        differences.push(format!("frame {} vs {}", guide.frame, frame.frame));
    }
    if guide.scene_digest != frame.scene_digest {
        differences.push(format!("scene {} vs {} (or its files changed)", guide.scene, frame.scene));
    }
    if guide.camera_digest != frame.camera_digest {
        differences.push(format!("camera path {} vs {}", guide.camera, frame.camera));
    }
    if guide_size != size {
        differences.push(format!("resolution {}x{} vs {}x{}", guide_size.0, guide_size.1, size.0, size.1));
    }
    if differences.is_empty() {
        Ok(())
    } else {
        Err(DatasetError::invalid(
            path,
            format!("cannot guide frame {} of this data set: {}", frame.frame, differences.join(", ")),
        ))
    }
}

/// `build` replaces `out` only when it is a data set sppkit made (its
/// `manifest.json` reads as one) and it neither is, holds nor lies inside the
/// frame folder: any other folder is a user's, and is never deleted.
/// Refuses `out` as the folder of a data set made from `source` (`what`
/// names it) where it is, holds or lies inside `source`, or where it exists
/// and is not a data set sppkit made: the data set replaces it whole.
pub fn check_replaceable(source: &Path, what: &str, out: &Path) -> Result<(), DatasetError> {
    let absolute = |path: &Path| std::path::absolute(path).map_err(|err| DatasetError::io(path, err));
    let (source_path, target) = (absolute(source)?, absolute(out)?);
    let (source_path, target) =
        (source_path.canonicalize().unwrap_or(source_path), target.canonicalize().unwrap_or(target));
    if source_path.starts_with(&target) || target.starts_with(&source_path) {
        return Err(DatasetError::invalid(
            out,
            format!("is, holds or lies inside {what} {}; write the data set to a folder of its own", source.display()),
        ));
    }
    if out.exists() && Manifest::load(&out.join(MANIFEST)).is_err() {
        return Err(DatasetError::invalid(
            out,
            "exists and is not a data set made by sppkit (it has no manifest.json of ours); \
             refusing to replace it: choose another --out or remove it yourself",
        ));
    }
    Ok(())
}
