//! sppkit evaluation: the study's metrics (PSNR, RMSE and SSIM after Reinhard
//! tonemapping, and a temporal PSNR), on EXR images and on data sets.

pub mod metrics;
pub mod noisy_target;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use metrics::{Image, Scores};
pub use noisy_target::{ErrorDifference, NoisyTargetEvaluation};

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
    #[error(transparent)]
    Dataset(#[from] dataset::DatasetError),
    #[error(transparent)]
    Exr(#[from] frames::FrameError),
    #[error(transparent)]
    Files(#[from] files::Error),
}

pub(crate) fn invalid(path: &Path, message: impl Into<String>) -> EvalError {
    EvalError::Invalid { path: path.to_path_buf(), message: message.into() }
}

/// Reads the R, G, B channels of an OpenEXR file (any other channels are ignored).
pub fn read_exr_rgb(path: &Path) -> Result<Image, EvalError> {
    let exr = frames::ExrChannels::read(path)?;
    Ok(Image { width: exr.width, height: exr.height, rgb: exr.triples(frames::COLOR)? })
}

/// Refuses images with NaN or infinite values: they would otherwise tonemap
/// to a number and could score well.
pub fn check_finite(image: &Image, path: &Path) -> Result<(), EvalError> {
    let bad = nonfinite_count(image);
    if bad > 0 {
        return Err(invalid(path, format!("{bad} NaN or infinite values")));
    }
    Ok(())
}

fn nonfinite_count(image: &Image) -> usize {
    image.rgb.iter().flatten().filter(|v| !v.is_finite()).count()
}

pub fn check_same_size(image: &Image, reference: &Image, path: &Path, reference_path: &Path) -> Result<(), EvalError> {
    if (image.width, image.height) != (reference.width, reference.height) {
        return Err(invalid(
            path,
            format!(
                "is {}x{} but the reference {} is {}x{}",
                image.width,
                image.height,
                reference_path.display(),
                reference.width,
                reference.height
            ),
        ));
    }
    Ok(())
}

/// The scores `sppkit eval` reports for a frame, or as means over frames.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReportedScores {
    #[serde(with = "infinity_as_text")]
    pub psnr: f64,
    pub rmse: f64,
    pub ssim: Option<f64>,
    pub ssim_global: f64,
}

impl From<Scores> for ReportedScores {
    fn from(scores: Scores) -> Self {
        Self { psnr: scores.psnr, rmse: scores.rmse, ssim: scores.ssim, ssim_global: scores.ssim_global }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameScores {
    pub frame: u32,
    #[serde(flatten)]
    pub scores: ReportedScores,
}

/// What `sppkit eval` writes (and the report reads): per-frame and mean
/// scores of a sequence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    pub input: String,
    pub target: String,
    /// What was scored: the input itself ("no denoising") or a model's output.
    pub scored: String,
    pub frames: Vec<FrameScores>,
    /// Means over frames; PSNR is the mean of per-frame PSNRs, as the study averaged.
    pub mean: ReportedScores,
    #[serde(with = "infinity_as_text::optional")]
    pub tpsnr: Option<f64>,
}

impl Evaluation {
    pub fn read(path: &Path) -> Result<Self, EvalError> {
        let text = files::read_text(path)?;
        serde_json::from_str(&text).map_err(|err| invalid(path, format!("is not what `sppkit eval` writes: {err}")))
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("an evaluation always serialises") + "\n"
    }
}

/// PSNR in JSON: the string "inf" for identical images, since JSON numbers
/// cannot be infinite.
mod infinity_as_text {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Serialize, Deserialize)]
    #[serde(untagged)]
    enum NumberOrText {
        Number(f64),
        Text(String),
    }

    fn to_json(value: f64) -> NumberOrText {
        if value == f64::INFINITY { NumberOrText::Text("inf".into()) } else { NumberOrText::Number(value) }
    }

    fn from_json<E: serde::de::Error>(value: NumberOrText) -> Result<f64, E> {
        match value {
            NumberOrText::Number(number) => Ok(number),
            NumberOrText::Text(text) if text == "inf" => Ok(f64::INFINITY),
            NumberOrText::Text(text) => Err(E::custom(format!("{text:?} is neither a number nor \"inf\""))),
        }
    }

    pub fn serialize<S: Serializer>(value: &f64, serializer: S) -> Result<S::Ok, S::Error> {
        to_json(*value).serialize(serializer)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(deserializer: D) -> Result<f64, D::Error> {
        from_json(NumberOrText::deserialize(deserializer)?)
    }

    pub mod optional {
        use super::*;

        pub fn serialize<S: Serializer>(value: &Option<f64>, serializer: S) -> Result<S::Ok, S::Error> {
            value.map(to_json).serialize(serializer)
        }

        pub fn deserialize<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Option<f64>, D::Error> {
            Option::<NumberOrText>::deserialize(deserializer)?.map(from_json).transpose()
        }
    }
}

/// An image from RGB values interleaved row by row, as data sets and `.npy`
/// frames hold them.
fn interleaved_image(width: usize, height: usize, values: &[f32]) -> Image {
    Image { width, height, rgb: values.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect() }
}

/// Frame `index` of a data set's colour, as an image.
pub fn dataset_frame(data: &dataset::Dataset, index: usize) -> Result<Image, EvalError> {
    let manifest = &data.manifest;
    let crop = dataset::Crop { frames: index..index + 1, rows: 0..manifest.height, columns: 0..manifest.width };
    let values = data.read_crop(dataset::Buffer::Color, &crop)?;
    Ok(interleaved_image(manifest.width, manifest.height, &values))
}

/// The validation pair `eval` scores: a noisy input and its clean reference,
/// or (`target_kind` noisy) a second noisy render with an independent seed.
pub fn open_validation_pair(
    input: &Path,
    target: &Path,
    target_kind: dataset::TargetKind,
) -> Result<dataset::Pair, EvalError> {
    let (input_set, target_set) = (dataset::Dataset::open(input)?, dataset::Dataset::open(target)?);
    Ok(dataset::Pair::new(input_set, target_set, target_kind)?)
}

/// What a sequence of outputs is scored against, and how.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scoring {
    /// A clean reference: the study's PSNR, RMSE, SSIM and temporal PSNR.
    Reference,
    /// An independent noisy copy: the noisy-target error ([`noisy_target`]).
    NoisyCopy,
}

impl Scoring {
    pub fn target_kind(self) -> dataset::TargetKind {
        match self {
            Scoring::Reference => dataset::TargetKind::Clean,
            Scoring::NoisyCopy => dataset::TargetKind::Noisy,
        }
    }
}

/// What `sppkit eval` writes, by [`Scoring`].
#[derive(Clone, Debug, PartialEq)]
pub enum Scored {
    Reference(Evaluation),
    NoisyCopy(NoisyTargetEvaluation),
}

impl Scored {
    pub fn to_json(&self) -> String {
        match self {
            Scored::Reference(evaluation) => evaluation.to_json(),
            Scored::NoisyCopy(evaluation) => evaluation.to_json(),
        }
    }

    /// One line for the terminal.
    pub fn summary(&self) -> String {
        match self {
            Scored::Reference(evaluation) => {
                let mean = &evaluation.mean;
                // Rust writes an infinite PSNR (identical images) as "inf".
                let ssim = mean.ssim.map_or("n/a".to_string(), |ssim| format!("{ssim:.4}"));
                format!(
                    "{} frames: mean PSNR {:.2} dB, RMSE {:.5}, SSIM {ssim}, global SSIM {:.4}",
                    evaluation.frames.len(),
                    mean.psnr,
                    mean.rmse,
                    mean.ssim_global
                )
            }
            Scored::NoisyCopy(evaluation) => {
                let estimate = match (evaluation.target_variance, evaluation.clean_error_estimate) {
                    (Some(variance), Some(clean)) => {
                        format!(
                            " (the target's noise variance {variance:.6}; estimated error against the clean image {clean:.6})"
                        )
                    }
                    _ => " (the copies' sample counts differ: the target's variance is unknown)".into(),
                };
                format!(
                    "{} frames: noisy-target error {:.6}, mean squared, linear radiance{estimate}",
                    evaluation.frames.len(),
                    evaluation.error
                )
            }
        }
    }
}

/// Scores the input data set's colour against the target's, frame by frame:
/// the "no denoising" row.
pub fn evaluate_input(input: &Path, target: &Path, scoring: Scoring) -> Result<Scored, EvalError> {
    let pair = open_validation_pair(input, target, scoring.target_kind())?;
    let count = pair.input.manifest.frame_count();
    evaluate_outputs(&pair, count, scoring, "input (no denoising)", input, |index| dataset_frame(&pair.input, index))
}

/// Scores another denoiser's output, radiance in a float32 [frames, height,
/// width, 3] `.npy` array holding one frame per input frame, against the target.
pub fn evaluate_array(input: &Path, target: &Path, outputs: &Path, scoring: Scoring) -> Result<Scored, EvalError> {
    let pair = open_validation_pair(input, target, scoring.target_kind())?;
    let array = dataset::npy::MappedArray::open(outputs)?;
    let manifest = &pair.input.manifest;
    let expected = [manifest.frame_count(), manifest.height, manifest.width, 3];
    if array.shape != expected {
        return Err(invalid(
            outputs,
            format!("shape {:?} is not the input's {expected:?} ({})", array.shape, input.display()),
        ));
    }
    let scored = format!("outputs {}", outputs.display());
    evaluate_outputs(&pair, manifest.frame_count(), scoring, &scored, outputs, |index| -> Result<Image, EvalError> {
        Ok(interleaved_image(manifest.width, manifest.height, &array.frame(index)))
    })
}

/// Scores the first `count` frames of some output of the pair's input (the
/// input itself, or a denoiser's re-modulated output), asked for in order,
/// against the pair's target. NaN or infinite values are refused after every
/// frame is seen, listing the frames that hold them and naming `outputs_source`
/// (what made the outputs) or the target.
pub fn evaluate_outputs<E: From<EvalError>>(
    pair: &dataset::Pair,
    count: usize,
    scoring: Scoring,
    scored: &str,
    outputs_source: &Path,
    output: impl FnMut(usize) -> Result<Image, E>,
) -> Result<Scored, E> {
    Ok(match scoring {
        Scoring::Reference => Scored::Reference(score_against_reference(pair, count, scored, outputs_source, output)?),
        Scoring::NoisyCopy => Scored::NoisyCopy(score_against_noisy_copy(pair, count, scored, outputs_source, output)?),
    })
}

/// [`evaluate_outputs`] against a clean reference.
pub fn score_against_reference<E: From<EvalError>>(
    pair: &dataset::Pair,
    count: usize,
    scored: &str,
    outputs_source: &Path,
    output: impl FnMut(usize) -> Result<Image, E>,
) -> Result<Evaluation, E> {
    let mut temporal = metrics::TemporalError::default();
    let frames = score_frames(pair, count, outputs_source, output, |_, image, reference| {
        temporal.add(image, reference);
        Ok(metrics::score(image, reference))
    })?;
    let n = frames.len() as f64;
    let mean_of = |f: &dyn Fn(&Scores) -> f64| frames.iter().map(|(_, s)| f(s)).sum::<f64>() / n;
    let ssim = frames.iter().map(|(_, s)| s.ssim).collect::<Option<Vec<f64>>>().map(|v| v.iter().sum::<f64>() / n);
    let mean = Scores {
        mse: mean_of(&|s| s.mse),
        psnr: mean_of(&|s| s.psnr),
        rmse: mean_of(&|s| s.rmse),
        ssim,
        ssim_global: mean_of(&|s| s.ssim_global),
    };
    Ok(Evaluation {
        input: pair.input.path.display().to_string(),
        target: pair.target.path.display().to_string(),
        scored: scored.to_string(),
        frames: frames.into_iter().map(|(frame, scores)| FrameScores { frame, scores: scores.into() }).collect(),
        mean: mean.into(),
        tpsnr: temporal.psnr(),
    })
}

/// [`evaluate_outputs`] against an independent noisy copy.
pub fn score_against_noisy_copy<E: From<EvalError>>(
    pair: &dataset::Pair,
    count: usize,
    scored: &str,
    outputs_source: &Path,
    output: impl FnMut(usize) -> Result<Image, E>,
) -> Result<NoisyTargetEvaluation, E> {
    let mut error = noisy_target::NoisyTargetError::default();
    score_frames(pair, count, outputs_source, output, |index, image, noisy_target| {
        let frame = pair.input.manifest.frames.start + index as u32;
        error.add(frame, image, &dataset_frame(&pair.input, index)?, noisy_target);
        Ok(())
    })?;
    // Two copies estimate the target's noise only where the input is a render
    // of its own at the target's spp: an accumulated input is far less noisy.
    let same_sample_count =
        pair.input.manifest.spp == pair.target.manifest.spp && pair.input.manifest.accumulation.is_none();
    let (input, target) = (pair.input.path.display().to_string(), pair.target.path.display().to_string());
    Ok(error.finish(&input, &target, scored, same_sample_count))
}

/// `score` of each of the first `count` outputs with the target's frame, by
/// frame number, where both are finite (see [`evaluate_outputs`]).
fn score_frames<T, E: From<EvalError>>(
    pair: &dataset::Pair,
    count: usize,
    outputs_source: &Path,
    mut output: impl FnMut(usize) -> Result<Image, E>,
    mut score: impl FnMut(usize, &Image, &Image) -> Result<T, EvalError>,
) -> Result<Vec<(u32, T)>, E> {
    let (input, target) = (&pair.input.path, &pair.target.path);
    let mut frames = Vec::with_capacity(count);
    let (mut bad_outputs, mut bad_targets) = (Vec::new(), Vec::new());
    for index in 0..count {
        let (image, reference) = (output(index)?, dataset_frame(&pair.target, index)?);
        check_same_size(&image, &reference, input, target)?;
        let frame = pair.input.manifest.frames.start + index as u32;
        let (bad_output, bad_target) = (nonfinite_count(&image), nonfinite_count(&reference));
        if bad_output > 0 {
            bad_outputs.push((frame, bad_output));
        }
        if bad_target > 0 {
            bad_targets.push((pair.target.manifest.frames.start + index as u32, bad_target));
        }
        if bad_output + bad_target > 0 {
            continue;
        }
        frames.push((frame, score(index, &image, &reference)?));
    }
    for (bad, path) in [(&bad_targets, target), (&bad_outputs, &outputs_source.to_path_buf())] {
        if !bad.is_empty() {
            return Err(invalid(path, dataset::describe_nonfinite_frames(bad, count)).into());
        }
    }
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_evaluation_reads_back_as_written_with_infinite_psnr_as_text() {
        let identical = ReportedScores { psnr: f64::INFINITY, rmse: 0.0, ssim: Some(1.0), ssim_global: 1.0 };
        let noisy = ReportedScores { psnr: 14.551234567891, rmse: 0.25, ssim: None, ssim_global: 0.5 };
        let evaluation = Evaluation {
            input: "in".into(),
            target: "ref".into(),
            scored: "model m (epoch 3)".into(),
            frames: vec![FrameScores { frame: 4, scores: identical }, FrameScores { frame: 5, scores: noisy }],
            mean: noisy,
            tpsnr: Some(f64::INFINITY),
        };
        let json = evaluation.to_json();
        let value: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(value["frames"][0]["psnr"], "inf");
        assert_eq!(value["tpsnr"], "inf");
        assert_eq!(value["mean"]["psnr"], 14.551234567891);
        assert!(value["frames"][1]["ssim"].is_null());
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.json");
        std::fs::write(&path, &json).unwrap();
        assert_eq!(Evaluation::read(&path).unwrap(), evaluation);
        std::fs::write(&path, json.replace("\"inf\"", "\"infinite\"")).unwrap();
        let err = Evaluation::read(&path).unwrap_err().to_string();
        assert!(err.contains("m.json") && err.contains("neither a number nor \"inf\""), "{err}");
    }
}
