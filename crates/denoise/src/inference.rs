//! Running a trained network over a whole sequence at full resolution.

use std::ops::Range;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use dataset::{Buffer, Crop, Dataset, modulation};
use eval::Image;

use crate::DenoiseError;
use crate::config::TrainConfig;
use crate::loss::{Loss, NONLINEAR_EXPONENT};
use crate::model::{Denoiser, Hidden, NetworkConfig, prediction};
use crate::model_dir::ModelDir;

/// A trained model loaded from its folder: the network of its latest
/// checkpoint and the configuration it was trained with.
pub struct TrainedModel {
    pub dir: PathBuf,
    pub config: TrainConfig,
    /// Epochs completed by the checkpoint loaded.
    pub epoch: u32,
    pub network: Denoiser,
}

impl TrainedModel {
    pub fn load(dir: &Path, device: &Device) -> Result<Self, DenoiseError> {
        let model_dir = ModelDir::new(dir);
        let config = model_dir.read_config()?.ok_or_else(|| DenoiseError::Invalid {
            path: dir.to_path_buf(),
            message: if dir.join("specialize.toml").is_file() {
                format!(
                    "is a `sppkit specialize` folder, not a model folder: its model is {}",
                    dir.join("model").display()
                )
            } else {
                "is not a model folder: it has no config.toml (train one with `sppkit train`)".into()
            },
        })?;
        let epoch = model_dir.latest()?.ok_or_else(|| DenoiseError::Invalid {
            path: dir.to_path_buf(),
            message: "has no checkpoint yet: no epoch of its training has finished".into(),
        })?;
        let network = model_dir.load_weights(config.network.init(config.seed, device), epoch)?;
        Ok(Self { dir: dir.to_path_buf(), config, epoch, network: network.valid() })
    }

    pub fn sequence<'a>(&'a self, input: &'a Dataset, frames: Range<usize>, device: &Device) -> SequenceDenoiser<'a> {
        SequenceDenoiser::new(&self.network, &self.config.network, self.config.loss, input, frames, device)
    }
}

/// Denoises a data set's frames in order, carrying the recurrent state from
/// one frame to the next; yields re-modulated radiance.
pub struct SequenceDenoiser<'a> {
    network: &'a Denoiser,
    config: &'a NetworkConfig,
    loss: Loss,
    input: &'a Dataset,
    frames: Range<usize>,
    device: Device,
    hidden: Option<Hidden>,
}

impl<'a> SequenceDenoiser<'a> {
    pub fn new(
        network: &'a Denoiser,
        config: &'a NetworkConfig,
        loss: Loss,
        input: &'a Dataset,
        frames: Range<usize>,
        device: &Device,
    ) -> Self {
        Self { network, config, loss, input, frames, device: device.clone(), hidden: None }
    }

    /// The next frame's index and output; `None` after the last.
    pub fn next_frame(&mut self) -> Option<Result<(usize, Image), DenoiseError>> {
        let index = self.frames.next()?;
        Some(self.denoise(index).map(|image| (index, image)))
    }

    fn denoise(&mut self, index: usize) -> Result<Image, DenoiseError> {
        let manifest = &self.input.manifest;
        let (width, height) = (manifest.width, manifest.height);
        let multiple = self.config.size_multiple();
        let (padded_width, padded_height) = (width.div_ceil(multiple) * multiple, height.div_ceil(multiple) * multiple);
        let crop = Crop { frames: index..index + 1, rows: 0..height, columns: 0..width };
        let planes = self
            .config
            .features
            .planes()
            .iter()
            .map(|&(buffer, transform)| Ok((self.input.read_crop(buffer, &crop)?, transform)))
            .collect::<Result<Vec<_>, DenoiseError>>()?;
        let albedo = self.input.read_crop(Buffer::Albedo, &crop)?;
        let channels = self.config.features.channels();
        let mut values = vec![0f32; channels * padded_height * padded_width];
        for (plane, (buffer, transform)) in planes.iter().enumerate() {
            for c in 0..3 {
                let channel =
                    &mut values[(plane * 3 + c) * padded_height * padded_width..][..padded_height * padded_width];
                // Pixels beyond the frame repeat its last row and column.
                for y in 0..padded_height {
                    let sy = y.min(height - 1);
                    for x in 0..padded_width {
                        let sx = x.min(width - 1);
                        channel[y * padded_width + x] = transform.apply(buffer[(sy * width + sx) * 3 + c]);
                    }
                }
            }
        }
        let tensor =
            Tensor::<4>::from_data(TensorData::new(values, [1, channels, padded_height, padded_width]), &self.device)
                .cast(self.config.precision.compute_dtype(&self.device));
        let (output, hidden) = self.network.forward_frame(tensor.clone(), self.hidden.take());
        let output = prediction(self.config.features, &tensor, output).cast(burn::tensor::FloatDType::F32);
        self.hidden = Some(hidden);
        let output: Vec<f32> = output.into_data().try_to_vec::<f32>().map_err(|err| DenoiseError::Invalid {
            path: self.input.path.clone(),
            message: format!("reading the network's output back: {err:?}"),
        })?;

        let epsilon = manifest.demodulation_epsilon;
        let predicts_nonlinear = self.loss.predicts_nonlinear();
        let plane = padded_height * padded_width;
        let rgb = (0..height * width)
            .map(|pixel| {
                let (y, x) = (pixel / width, pixel % width);
                std::array::from_fn(|c| {
                    let value = output[c * plane + y * padded_width + x];
                    let radiance =
                        if predicts_nonlinear { value.max(0.0).powf(1.0 / NONLINEAR_EXPONENT) } else { value };
                    modulation::remodulate(radiance, albedo[pixel * 3 + c], epsilon)
                })
            })
            .collect();
        Ok(Image { width, height, rgb })
    }
}

/// A data set's frames through a model, in order, by frame number.
pub struct DenoisedFrames<'a> {
    sequence: SequenceDenoiser<'a>,
    first_frame: u32,
}

impl<'a> DenoisedFrames<'a> {
    /// Refuses an input with NaN or infinite colour before any frame is run.
    pub fn new(model: &'a TrainedModel, input: &'a Dataset, device: &Device) -> Result<Self, DenoiseError> {
        input.check_finite_color()?;
        let count = input.manifest.frame_count();
        Ok(Self { sequence: model.sequence(input, 0..count, device), first_frame: input.manifest.frames.start })
    }

    /// The next frame's number and output, negative radiance (which a
    /// network's linear output layer can give) raised to zero and NaN kept
    /// for the caller to refuse; `None` after the last.
    pub fn next_frame(&mut self) -> Option<Result<(u32, Image), DenoiseError>> {
        let frame = self.sequence.next_frame()?;
        Some(frame.map(|(index, mut image)| {
            for value in image.rgb.iter_mut().flatten() {
                if *value < 0.0 {
                    *value = 0.0;
                }
            }
            (self.first_frame + index as u32, image)
        }))
    }
}

/// A folder of denoised `frame_NNNNN.exr` files, locked while it is open.
pub struct OutputFolder {
    dir: PathBuf,
    _lock: files::FolderLock,
}

/// The file that says a folder holds sppkit's denoised frames, so that a
/// rerun may replace them and nothing else.
const DENOISED_MARK: &str = ".sppkit-denoised";

impl OutputFolder {
    /// A new or empty folder, or one this type made before; a folder holding
    /// anything else (a render's frames, a user's files) is refused.
    pub fn create(dir: &Path) -> Result<Self, DenoiseError> {
        let lock = files::lock(dir)?;
        let mark = dir.join(DENOISED_MARK);
        let holds_other_files = std::fs::read_dir(dir).is_ok_and(|mut entries| entries.next().is_some());
        if holds_other_files && !mark.is_file() {
            return Err(DenoiseError::Invalid {
                path: dir.to_path_buf(),
                message: "exists, is not empty and was not written by `sppkit denoise` or `eval --frames-out`; \
                          its files are left alone (choose another folder)"
                    .into(),
            });
        }
        std::fs::create_dir_all(dir).map_err(|err| DenoiseError::io(dir, err))?;
        if !mark.is_file() {
            files::write(&mark, "frames denoised by sppkit\n")?;
        }
        Ok(Self { dir: dir.to_path_buf(), _lock: lock })
    }

    pub fn write(&self, frame: u32, image: &Image) -> Result<(), DenoiseError> {
        Ok(frames::write_rgb(&self.dir.join(frames::file_name(frame)), image.width, image.height, &image.rgb)?)
    }
}

/// `sppkit denoise`: every frame of `input` through the model into `out`.
/// A frame the network turns non-finite is an error naming the model, and is
/// not written.
pub fn denoise_dataset(
    model: &TrainedModel,
    input: &Path,
    out: &Path,
    device: &Device,
    progress: &dyn progress::Progress,
) -> Result<usize, DenoiseError> {
    let data = Dataset::open(input)?;
    let mut outputs = DenoisedFrames::new(model, &data, device)?;
    let folder = OutputFolder::create(out)?;
    let count = data.manifest.frame_count();
    let denoised = progress::Counter::start(progress, count as u64, "frames");
    while let Some(frame) = outputs.next_frame() {
        let (number, image) = frame?;
        if let Some(bad) = image.rgb.iter().flatten().find(|v| !v.is_finite()) {
            return Err(DenoiseError::Invalid {
                path: model.dir.clone(),
                message: format!("the network produced {bad} in frame {number}"),
            });
        }
        folder.write(number, &image)?;
        denoised.advance();
    }
    Ok(count)
}

/// `sppkit eval --model`: the model's output on the pair's input scored
/// against its target frame by frame, as `scoring` says, each output frame
/// also written into `frames_out` where given. Non-finite outputs are listed
/// by frame, as for any denoiser's outputs.
pub fn evaluate_model(
    model: &TrainedModel,
    pair: &dataset::Pair,
    scoring: eval::Scoring,
    frames_out: Option<&Path>,
    device: &Device,
    progress: &dyn progress::Progress,
) -> Result<eval::Scored, DenoiseError> {
    let mut outputs = DenoisedFrames::new(model, &pair.input, device)?;
    let folder = frames_out.map(OutputFolder::create).transpose()?;
    let count = pair.input.manifest.frame_count();
    let scored_frames = progress::Counter::start(progress, count as u64, "frames");
    let scored = format!("model {} (epoch {})", model.dir.display(), model.epoch);
    eval::evaluate_outputs(pair, count, scoring, &scored, &model.dir, |_| -> Result<Image, DenoiseError> {
        scored_frames.advance();
        let (number, image) = outputs.next_frame().expect("one output per frame asked for")?;
        if let Some(folder) = &folder {
            folder.write(number, &image)?;
        }
        Ok(image)
    })
}
