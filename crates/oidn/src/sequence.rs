//! OIDN over a data set: a copy of the data set (its arrays hard-linked where
//! the file system allows) with OIDN's output of every frame as its
//! `prefiltered.npy` (float32 [frames, height, width, 3], radiance, which
//! `sppkit eval --outputs` scores as it scores a model, and a refining
//! network takes as input), and `oidn.json` (the library, its settings and
//! its time per frame).

use std::path::Path;
use std::time::Instant;

use dataset::npy::ArrayWriter;
use dataset::{Buffer, Crop, Dataset};
use serde::{Deserialize, Serialize};

use crate::{Frame, Oidn, OidnError, Settings};

pub const RECORD: &str = "oidn.json";

/// What `oidn.json` records.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DenoisedSequence {
    pub denoiser: String,
    pub library: String,
    pub quality: String,
    pub clean_guides: bool,
    pub frames: usize,
    pub width: usize,
    pub height: usize,
    /// Wall-clock seconds per frame after the first (which builds OIDN's
    /// filter), on every core the process may use.
    pub seconds_per_frame: f64,
    /// Radiance values below zero in OIDN's output, set to zero.
    pub negative_values_clamped: u64,
}

impl DenoisedSequence {
    pub fn read(folder: &Path) -> Result<Self, OidnError> {
        let path = folder.join(RECORD);
        let text = files::read_text(&path)?;
        serde_json::from_str(&text).map_err(|err| OidnError::Invalid(format!("{}: {err}", path.display())))
    }
}

/// Denoises every frame of `input` with OIDN into the data set `out`, which
/// is replaced whole once complete. OIDN sees what a user would give it: the
/// noisy radiance (not de-modulated) with the data set's albedo and normal,
/// marked clean where the data set takes them from a guide render.
/// `on_frame` is called after each frame with the number done.
pub fn prefilter_dataset(
    oidn: &Oidn,
    input: &Dataset,
    out: &Path,
    quality: crate::Quality,
    mut on_frame: impl FnMut(usize),
) -> Result<DenoisedSequence, OidnError> {
    let manifest = &input.manifest;
    let (width, height, frames) = (manifest.width, manifest.height, manifest.frame_count());
    let settings = Settings { quality, clean_guides: manifest.guides.is_some() };
    dataset::check_replaceable(&input.path, "the data set it denoises", out)?;
    let staged = files::StagedFolder::new(out)?;
    dataset::link_arrays(input, staged.path(), &[])?;
    let outputs_path = staged.path().join(dataset::PREFILTERED_ARRAY);
    let mut outputs = ArrayWriter::create(&outputs_path, [frames as u64, height as u64, width as u64, 3])?;
    let mut negative_values_clamped = 0u64;
    let mut started = Instant::now();
    for index in 0..frames {
        let crop = Crop { frames: index..index + 1, rows: 0..height, columns: 0..width };
        let color = input.read_crop(Buffer::Color, &crop)?;
        let albedo = input.read_crop(Buffer::Albedo, &crop)?;
        let normal = input.read_crop(Buffer::Normal, &crop)?;
        let frame = Frame { width, height, color: &color, albedo: &albedo, normal: &normal };
        let mut denoised = oidn.denoise(&frame, settings)?;
        if let Some(position) = denoised.iter().position(|value| !value.is_finite()) {
            return Err(OidnError::Failed {
                path: oidn.path().to_path_buf(),
                message: format!(
                    "its output for frame {} of {} holds a NaN or infinite value at pixel {}",
                    manifest.frames.start as usize + index,
                    input.path.display(),
                    position / 3
                ),
            });
        }
        // Radiance is never negative; OIDN's network can undershoot by a little.
        for value in &mut denoised {
            if *value < 0.0 {
                *value = 0.0;
                negative_values_clamped += 1;
            }
        }
        outputs.write_frame(&denoised)?;
        if index == 0 {
            started = Instant::now();
        }
        on_frame(index + 1);
    }
    outputs.finish()?;
    let timed_frames = frames.saturating_sub(1).max(1);
    let record = DenoisedSequence {
        denoiser: format!("OIDN {}", oidn.version()),
        library: oidn.path().display().to_string(),
        quality: quality.name().into(),
        clean_guides: settings.clean_guides,
        frames,
        width,
        height,
        seconds_per_frame: started.elapsed().as_secs_f64() / timed_frames as f64,
        negative_values_clamped,
    };
    let write = |name: &str, text: String| {
        let path = staged.path().join(name);
        std::fs::write(&path, text + "\n").map_err(|err| dataset::DatasetError::io(&path, err))
    };
    write(RECORD, serde_json::to_string_pretty(&record).expect("a record serialises"))?;
    let prefiltered = dataset::Prefiltered {
        denoiser: record.denoiser.clone(),
        settings: format!("RT filter, hdr, quality {}, cleanAux {}", record.quality, record.clean_guides),
    };
    let manifest = dataset::Manifest { prefiltered: Some(prefiltered), ..manifest.clone() };
    write(dataset::MANIFEST, serde_json::to_string_pretty(&manifest).expect("a manifest serialises"))?;
    staged.commit()?;
    Ok(record)
}
