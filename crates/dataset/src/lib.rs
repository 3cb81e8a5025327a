//! sppkit data sets: a folder with `manifest.json` and `color.npy`,
//! `albedo.npy`, `normal.npy`, each float32 [frames, height, width, 3],
//! little-endian, C order, readable with `numpy.load(path, mmap_mode="r")`.
//!
//! `color.npy` holds the rendered radiance exactly as the EXR frames do;
//! de-modulation by albedo ([`modulation`]) is applied when reading, with the
//! epsilon the manifest records, so that the data set stays a bit-exact copy
//! of the renders and the same pair of functions serves training and evaluation.

pub mod batches;
mod build;
pub mod modulation;
pub mod npy;
pub mod plot;
pub mod stats;

use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use build::{BuildOptions, BuildReport, build, check_replaceable};

use crate::npy::MappedArray;

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
    #[error(transparent)]
    Frame(#[from] frames::FrameError),
    #[error(transparent)]
    Files(#[from] files::Error),
}

impl DatasetError {
    pub fn io(path: &Path, error: std::io::Error) -> Self {
        Self::Io { path: path.to_path_buf(), error }
    }

    pub fn invalid(path: &Path, message: impl Into<String>) -> Self {
        Self::Invalid { path: path.to_path_buf(), message: message.into() }
    }
}

/// What a data set holds and how it was made; `manifest.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format_version: u32,
    pub scene: String,
    pub scene_digest: String,
    pub camera: String,
    pub camera_digest: String,
    pub spp: u32,
    pub seed: u64,
    pub max_bounces: u32,
    pub width: usize,
    pub height: usize,
    /// Half-open range of the frame numbers packed, in order.
    pub frames: Range<u32>,
    pub renderer: String,
    /// Epsilon of the de-modulation colour / (albedo + epsilon).
    pub demodulation_epsilon: f32,
    /// NaN or infinite colour values packed (only with `--allow-nonfinite`).
    pub nonfinite_values: u64,
    /// The frame folder the data set was built from.
    pub source: String,
    /// Where `albedo.npy` and `normal.npy` come from, when not from the
    /// frames themselves.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guides: Option<Guides>,
    /// Another denoiser's output of each frame, `prefiltered.npy`, which a
    /// refining network takes as input beside the noisy colour.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prefiltered: Option<Prefiltered>,
    /// How `color.npy` was accumulated over neighbouring frames along the
    /// camera's motion, when it was (`sppkit dataset accumulate`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accumulation: Option<Accumulation>,
}

/// The settings of an accumulated data set's colour: each pixel is the
/// mean of its own de-modulated colour and that of the pixels its first
/// hit reprojects to in up to `window` frames either side, where their
/// depth and normal agree, re-modulated by its own albedo.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Accumulation {
    pub window: u32,
    /// The frame folder whose depth placed the pixels.
    pub depth_source: String,
    /// A reprojected pixel's depth may differ from the distance to the
    /// point by this fraction of it.
    pub depth_tolerance: f32,
    /// The least cosine between the two pixels' normals.
    pub normal_cosine: f32,
    /// The mean number of frames a pixel's value comes from.
    pub mean_samples: f64,
}

/// What made a data set's `prefiltered.npy`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Prefiltered {
    /// The denoiser and its version, "OIDN 2.5.1".
    pub denoiser: String,
    /// Its settings, in its own words.
    pub settings: String,
}

/// A render of the same camera path whose albedo and normal buffers a data set
/// uses instead of its frames' own. The study de-modulated with separate,
/// clean albedo renders; a 1 spp render's own albedo is a one-sample average,
/// and de-modulating and re-modulating with it caps every score (see
/// docs/DESIGN.md, "Clean guide buffers").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Guides {
    /// The guide render's frame folder.
    pub source: String,
    pub spp: u32,
    pub seed: u64,
}

pub const FORMAT_VERSION: u32 = 1;
pub const MANIFEST: &str = "manifest.json";
/// The arrays of every data set, and the one of a prefiltered data set.
pub const ARRAYS: [&str; 3] = [COLOR_ARRAY, "albedo.npy", "normal.npy"];
pub const COLOR_ARRAY: &str = "color.npy";
pub const PREFILTERED_ARRAY: &str = "prefiltered.npy";

/// The three arrays of a data set.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Buffer {
    Color,
    /// Colour / (albedo + epsilon), computed as it is read.
    DemodulatedColor,
    Albedo,
    Normal,
    /// Another denoiser's output ([`Manifest::prefiltered`]).
    Prefiltered,
    /// Prefiltered / (albedo + epsilon).
    DemodulatedPrefiltered,
}

/// A box of frames and pixels: frames t0..t1, rows y0..y1, columns x0..x1.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Crop {
    pub frames: Range<usize>,
    pub rows: Range<usize>,
    pub columns: Range<usize>,
}

/// An open data set: its manifest and its arrays, memory-mapped.
pub struct Dataset {
    pub path: PathBuf,
    pub manifest: Manifest,
    color: MappedArray,
    albedo: MappedArray,
    normal: MappedArray,
    prefiltered: Option<MappedArray>,
}

impl Manifest {
    pub fn load(path: &Path) -> Result<Self, DatasetError> {
        let text = files::read_text(path)?;
        let manifest: Self = serde_json::from_str(&text).map_err(|err| DatasetError::invalid(path, err.to_string()))?;
        if manifest.format_version != FORMAT_VERSION {
            return Err(DatasetError::invalid(
                path,
                format!("format_version {} is not the supported {FORMAT_VERSION}", manifest.format_version),
            ));
        }
        Ok(manifest)
    }

    pub fn frame_count(&self) -> usize {
        self.frames.len()
    }
}

impl Dataset {
    /// Opens a data set, refusing arrays that disagree with the manifest.
    pub fn open(path: &Path) -> Result<Self, DatasetError> {
        let manifest = Manifest::load(&path.join(MANIFEST))?;
        let expected = [manifest.frame_count(), manifest.height, manifest.width, 3];
        let open = |name: &str| -> Result<MappedArray, DatasetError> {
            let array = MappedArray::open(&path.join(name))?;
            if array.shape != expected {
                return Err(DatasetError::invalid(
                    &array.path,
                    format!("shape {:?} disagrees with the manifest's {expected:?}", array.shape),
                ));
            }
            Ok(array)
        };
        let [color, albedo, normal] = ARRAYS;
        Ok(Self {
            path: path.to_path_buf(),
            color: open(color)?,
            albedo: open(albedo)?,
            normal: open(normal)?,
            prefiltered: manifest.prefiltered.as_ref().map(|_| open(PREFILTERED_ARRAY)).transpose()?,
            manifest,
        })
    }

    /// Reads a crop of one buffer, [frames, rows, columns, 3] in C order,
    /// touching only the pages that hold it.
    pub fn read_crop(&self, buffer: Buffer, crop: &Crop) -> Result<Vec<f32>, DatasetError> {
        let [frames, height, width, _] = self.color.shape;
        if crop.frames.end > frames
            || crop.rows.end > height
            || crop.columns.end > width
            || crop.frames.is_empty()
            || crop.rows.is_empty()
            || crop.columns.is_empty()
        {
            return Err(DatasetError::invalid(
                &self.path,
                format!("crop {crop:?} is empty or outside the data set's {frames} x {height} x {width}"),
            ));
        }
        let prefiltered = match (buffer, &self.prefiltered) {
            (Buffer::Prefiltered | Buffer::DemodulatedPrefiltered, None) => {
                return Err(DatasetError::invalid(
                    &self.path,
                    "has no prefiltered.npy (another denoiser's output), which a refining network needs: \
                     make it with `sppkit specialize`, whose OIDN step writes such data sets",
                ));
            }
            (_, prefiltered) => prefiltered.as_ref(),
        };
        let mut values = Vec::with_capacity(crop.frames.len() * crop.rows.len() * crop.columns.len() * 3);
        let epsilon = self.manifest.demodulation_epsilon;
        for t in crop.frames.clone() {
            for y in crop.rows.clone() {
                let (x, len) = (crop.columns.start, crop.columns.len());
                match buffer {
                    Buffer::Color => values.extend(self.color.row(t, y, x, len)),
                    Buffer::Albedo => values.extend(self.albedo.row(t, y, x, len)),
                    Buffer::Normal => values.extend(self.normal.row(t, y, x, len)),
                    Buffer::DemodulatedColor => values.extend(
                        self.color
                            .row(t, y, x, len)
                            .zip(self.albedo.row(t, y, x, len))
                            .map(|(color, albedo)| modulation::demodulate(color, albedo, epsilon)),
                    ),
                    Buffer::Prefiltered => values.extend(prefiltered.expect("checked above").row(t, y, x, len)),
                    Buffer::DemodulatedPrefiltered => values.extend(
                        prefiltered
                            .expect("checked above")
                            .row(t, y, x, len)
                            .zip(self.albedo.row(t, y, x, len))
                            .map(|(color, albedo)| modulation::demodulate(color, albedo, epsilon)),
                    ),
                }
            }
        }
        Ok(values)
    }

    pub fn color(&self) -> &MappedArray {
        &self.color
    }

    /// Refuses a data set whose colour holds NaN or infinite values (packed
    /// with --allow-nonfinite, or written by another tool), listing the frames.
    pub fn check_finite_color(&self) -> Result<(), DatasetError> {
        let bad: Vec<(u32, usize)> = (0..self.manifest.frame_count())
            .map(|index| {
                let count = self.color.frame(index).iter().filter(|v| !v.is_finite()).count();
                (self.manifest.frames.start + index as u32, count)
            })
            .filter(|&(_, count)| count > 0)
            .collect();
        if bad.is_empty() {
            return Ok(());
        }
        Err(DatasetError::invalid(&self.path, describe_nonfinite_frames(&bad, self.manifest.frame_count())))
    }
}

/// Puts `input`'s arrays of [`ARRAYS`] but those named in `except` into
/// `folder`, for a data set made from it: hard links where the file system
/// allows (the arrays are never written in place, a data set is replaced
/// whole, so a link shares them safely), copies elsewhere.
pub fn link_arrays(input: &Dataset, folder: &Path, except: &[&str]) -> Result<(), DatasetError> {
    for name in ARRAYS.into_iter().filter(|name| !except.contains(name)) {
        let (source, copy) = (input.path.join(name), folder.join(name));
        if std::fs::hard_link(&source, &copy).is_err() {
            std::fs::copy(&source, &copy).map_err(|err| DatasetError::io(&source, err))?;
        }
    }
    Ok(())
}

/// "NaN or infinite colour values in 2 of 8 frames: frame 3 (12 values), ..."
/// for (frame number, count) pairs; the first twenty frames are listed.
pub fn describe_nonfinite_frames(bad: &[(u32, usize)], frames: usize) -> String {
    const LISTED: usize = 20;
    let listed: Vec<String> = bad
        .iter()
        .take(LISTED)
        .map(|&(frame, count)| format!("frame {frame} ({count} value{})", if count == 1 { "" } else { "s" }))
        .collect();
    let more = if bad.len() > LISTED { format!(" and {} more", bad.len() - LISTED) } else { String::new() };
    format!("NaN or infinite colour values in {} of {frames} frames: {}{more}", bad.len(), listed.join(", "))
}

/// What the target of a training pair is meant to be.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TargetKind {
    /// A converged reference (e.g. 4000 spp): its seed may be anything.
    Clean,
    /// Another noisy render of the same frames (Noise2Noise): its seed must differ.
    Noisy,
}

/// An (input, target) pair of data sets for training.
pub struct Pair {
    pub input: Dataset,
    pub target: Dataset,
}

impl Pair {
    /// Refuses pairs that do not show the same frames of the same scene, and
    /// noisy pairs that share a seed: their noise would be correlated, which
    /// breaks the Noise2Noise assumption.
    pub fn new(input: Dataset, target: Dataset, kind: TargetKind) -> Result<Self, DatasetError> {
        let (a, b) = (&input.manifest, &target.manifest);
        let mut problems = Vec::new();
        if (a.width, a.height) != (b.width, b.height) {
            problems.push(format!("resolution {}x{} vs {}x{}", a.width, a.height, b.width, b.height));
        }
        if a.frames != b.frames {
            problems.push(format!("frames {:?} vs {:?}", a.frames, b.frames));
        }
        if a.scene_digest != b.scene_digest {
            problems.push(format!("scene {} vs {} (or its files changed)", a.scene, b.scene));
        }
        if a.camera_digest != b.camera_digest {
            problems.push(format!("camera {} vs {}", a.camera, b.camera));
        }
        if kind == TargetKind::Noisy && a.seed == b.seed {
            problems
                .push(format!("both are noisy and share seed {}: their noise is identical, not independent", a.seed));
        }
        if problems.is_empty() {
            Ok(Self { input, target })
        } else {
            Err(DatasetError::invalid(
                &target.path,
                format!("cannot pair with {}: {}", input.path.display(), problems.join("; ")),
            ))
        }
    }
}
