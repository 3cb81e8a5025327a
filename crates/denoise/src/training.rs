//! `sppkit train`: the configuration, the model folder and the training loop.
//!
//! A model folder holds `config.toml` (the configuration, written before
//! training starts), `checkpoints/epoch-NNNN.bpk` (weights after each epoch),
//! `checkpoints/optimizer-epoch-NNNN.bpk` (the optimizer state of the latest
//! epoch only), `latest` (the name of the latest complete checkpoint) and
//! `curves.csv`; `checkpoints/SHA256SUMS` holds the checkpoints' digests, and a
//! checkpoint that does not match is refused. Each file is written atomically
//! and durably (the `files` crate), and `latest` is updated last, so an interrupted run resumes from the last
//! complete epoch. Every epoch's batches are drawn from a generator seeded by
//! (seed, epoch), and the weights are initialised from the seed, so a resumed
//! run computes what an uninterrupted one would have.

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device, Tensor, TensorData};
use dataset::{Dataset, Pair, TargetKind};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::DenoiseError;
use crate::data::{Batch, BatchShape, BatchStream, Prefetcher, TrainingPair, target_mean};
use crate::inference::SequenceDenoiser;
use crate::loss::Loss;
use crate::model::{Denoiser, Hidden, NetworkConfig, OutputInit};
use crate::schedule::Schedule;

/// Everything a training run depends on; `sppkit train --config FILE.toml`.
/// Paths are relative to the directory `sppkit train` runs in.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Seeds the weights and every epoch's batches.
    pub seed: u64,
    pub loss: Loss,
    pub epochs: u32,
    pub batches_per_epoch: u32,
    /// A model folder whose latest weights this run starts from (fine-tuning).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_from: Option<PathBuf>,
    pub schedule: Schedule,
    #[serde(default)]
    pub network: NetworkConfig,
    #[serde(default)]
    pub batch: BatchShape,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation: Option<ValidationConfig>,
    /// One is drawn at random for each run of batches.
    pub pairs: Vec<PairConfig>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairConfig {
    pub input: PathBuf,
    pub target: PathBuf,
    pub target_kind: TargetKind,
}

/// Scored after every epoch on the first `frames` frames (all if absent), at
/// full resolution, the way `sppkit eval` scores.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValidationConfig {
    pub input: PathBuf,
    pub target: PathBuf,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<usize>,
}

impl TrainConfig {
    pub fn load(path: &Path) -> Result<Self, DenoiseError> {
        let text = files::read_text(path)?;
        Self::parse(&text).map_err(|message| DenoiseError::Invalid { path: path.to_path_buf(), message })
    }

    /// A configuration from its TOML text, validated.
    pub fn parse(text: &str) -> Result<Self, String> {
        let config: Self = toml::from_str(text).map_err(|err| err.to_string())?;
        config.validate()?;
        Ok(config)
    }

    pub fn validate(&self) -> Result<(), String> {
        self.network.validate()?;
        if self.pairs.is_empty() {
            return Err("no [[pairs]] to train on".into());
        }
        if self.epochs == 0 || self.batches_per_epoch == 0 {
            return Err("epochs and batches_per_epoch must be at least 1".into());
        }
        let multiple = self.network.size_multiple();
        let BatchShape { crop, frames, size, .. } = self.batch;
        if crop == 0 || crop % multiple != 0 || frames == 0 || size == 0 {
            return Err(format!(
                "batch: crop {crop} must be a positive multiple of {multiple} (one halving per encoder level), \
                 frames {frames} and size {size} positive"
            ));
        }
        let pixels = size as f64 * frames as f64 * crop as f64 * crop as f64;
        // Adam keeps two moments beside each weight and its gradient.
        let parameter_bytes = 4.0 * 4.0 * self.network.parameter_count() as f64;
        let needed = pixels * self.network.training_bytes_per_pixel() + parameter_bytes;
        if let Some(available) = files::available_memory_bytes().filter(|&available| needed > available as f64) {
            return Err(format!(
                "batch: {size} crops x {frames} frames of {crop}x{crop}, with a network of {} parameters, \
                 need about {:.1} GiB to train, and this machine has {:.1} GiB available",
                self.network.parameter_count(),
                needed / files::GIB,
                available as f64 / files::GIB
            ));
        }
        if self.validation.as_ref().is_some_and(|v| v.frames == Some(0)) {
            return Err("validation.frames must be at least 1 (or absent, for every frame)".into());
        }
        self.schedule.validate()
    }

    fn to_toml(&self) -> String {
        toml::to_string(self).expect("a training configuration always serialises")
    }
}

/// The keys whose values differ between two configurations, one line each:
/// `key: saved VALUE, given VALUE` (dotted paths into tables; arrays of
/// tables by index).
fn config_differences(saved: &TrainConfig, given: &TrainConfig) -> Vec<String> {
    fn walk(path: &str, saved: Option<&toml::Value>, given: Option<&toml::Value>, out: &mut Vec<String>) {
        let show = |value: Option<&toml::Value>| value.map_or("absent".to_string(), |v| v.to_string());
        match (saved, given) {
            (Some(toml::Value::Table(a)), Some(toml::Value::Table(b))) => {
                let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
                for key in keys {
                    let child = if path.is_empty() { key.clone() } else { format!("{path}.{key}") };
                    walk(&child, a.get(key), b.get(key), out);
                }
            }
            (Some(toml::Value::Array(a)), Some(toml::Value::Array(b))) if a.len() == b.len() => {
                for (index, (x, y)) in a.iter().zip(b).enumerate() {
                    walk(&format!("{path}[{index}]"), Some(x), Some(y), out);
                }
            }
            (a, b) if a != b => out.push(format!("{path}: saved {}, given {}", show(a), show(b))),
            _ => {}
        }
    }
    let value = |config: &TrainConfig| toml::Value::try_from(config).expect("a training configuration serialises");
    let mut out = Vec::new();
    walk("", Some(&value(saved)), Some(&value(given)), &mut out);
    out
}

/// The files of a model folder.
pub struct ModelDir {
    root: PathBuf,
}

const CHECKSUMS: &str = "SHA256SUMS";
/// The largest checkpoint read: hundreds of times the study's network (a few MB).
const MAX_CHECKPOINT_BYTES: u64 = 1 << 30;
const CURVES_HEADER: &str = "epoch,loss,learning_rate,val_psnr,val_rmse,val_ssim,val_ssim_global,seconds";

impl ModelDir {
    pub fn new(root: &Path) -> Self {
        Self { root: root.to_path_buf() }
    }

    fn config_path(&self) -> PathBuf {
        self.root.join("config.toml")
    }

    pub fn curves_path(&self) -> PathBuf {
        self.root.join("curves.csv")
    }

    fn weights_path(&self, epoch: u32) -> PathBuf {
        self.root.join("checkpoints").join(format!("epoch-{epoch:04}.bpk"))
    }

    fn optimizer_path(&self, epoch: u32) -> PathBuf {
        self.root.join("checkpoints").join(format!("optimizer-epoch-{epoch:04}.bpk"))
    }

    pub fn read_config(&self) -> Result<Option<TrainConfig>, DenoiseError> {
        let path = self.config_path();
        if !path.exists() {
            return Ok(None);
        }
        TrainConfig::load(&path).map(Some)
    }

    /// Removes a model folder trained with a configuration other than
    /// `config`, under the folder's lock; says whether it did.
    pub fn remove_if_trained_otherwise(&self, config: &TrainConfig) -> Result<bool, DenoiseError> {
        let _lock = files::lock(&self.root)?;
        if !self.read_config().ok().flatten().is_some_and(|saved| saved != *config) {
            return Ok(false);
        }
        std::fs::remove_dir_all(&self.root).map_err(|err| DenoiseError::io(&self.root, err))?;
        Ok(true)
    }

    /// Epochs completed by the latest complete checkpoint.
    pub fn latest(&self) -> Result<Option<u32>, DenoiseError> {
        let path = self.root.join("latest");
        let Some(text) = files::read_text_if_exists(&path)? else { return Ok(None) };
        text.trim()
            .strip_prefix("epoch-")
            .and_then(|n| n.parse().ok())
            .map(Some)
            .ok_or_else(|| DenoiseError::Invalid { path, message: format!("{:?} is not `epoch-NNNN`", text.trim()) })
    }

    fn checksums_path(&self) -> PathBuf {
        self.root.join("checkpoints").join(CHECKSUMS)
    }

    /// `checkpoints/SHA256SUMS`, by file name (the format `sha256sum -c` reads);
    /// `None` for a folder trained before checkpoints had checksums.
    fn read_checksums(&self) -> Result<Option<BTreeMap<String, String>>, DenoiseError> {
        let path = self.checksums_path();
        let Some(text) = files::read_text_if_exists(&path)? else { return Ok(None) };
        let mut sums = BTreeMap::new();
        for line in text.lines() {
            let (digest, name) = line.split_once("  ").ok_or_else(|| DenoiseError::Invalid {
                path: path.clone(),
                message: format!("line {line:?} is not `DIGEST  NAME`"),
            })?;
            sums.insert(name.to_string(), digest.to_string());
        }
        Ok(Some(sums))
    }

    fn write_checksums(&self, sums: &BTreeMap<String, String>) -> Result<(), DenoiseError> {
        let listing: String = sums.iter().map(|(name, digest)| format!("{digest}  {name}\n")).collect();
        write_atomically(&self.checksums_path(), listing.as_bytes())
    }

    /// A checkpoint's bytes, refused where they do not match the checksum
    /// written with them.
    fn read_checkpoint(&self, path: &Path) -> Result<Vec<u8>, DenoiseError> {
        let bytes = files::read(path, MAX_CHECKPOINT_BYTES)?;
        let Some(sums) = self.read_checksums()? else { return Ok(bytes) };
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        let invalid = |message: String| DenoiseError::Invalid { path: path.to_path_buf(), message };
        match sums.get(name.as_ref()) {
            None => {
                Err(invalid(format!("has no checksum in {}; refusing to load it", self.checksums_path().display())))
            }
            Some(expected) if *expected != sha256_hex(&bytes) => Err(invalid(format!(
                "does not match its SHA-256 in {}: the file is damaged; refusing to load it",
                self.checksums_path().display()
            ))),
            Some(_) => Ok(bytes),
        }
    }

    pub fn load_weights(&self, network: Denoiser, epoch: u32) -> Result<Denoiser, DenoiseError> {
        let path = self.weights_path(epoch);
        let bytes = self.read_checkpoint(&path)?;
        let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes)).map_err(|err| record_error(&path, err))?;
        network.try_load_record(record).map_err(|err| record_error(&path, err))
    }

    fn load_optimizer(&self, optimizer: ModuleOptimizer, epoch: u32) -> Result<ModuleOptimizer, DenoiseError> {
        let path = self.optimizer_path(epoch);
        let bytes = self.read_checkpoint(&path)?;
        optimizer.from_bytes(Bytes::from_bytes_vec(bytes)).map_err(|err| record_error(&path, err))
    }

    fn save_checkpoint(
        &self,
        network: &Denoiser,
        optimizer: &ModuleOptimizer,
        epoch: u32,
        curves_row: &str,
    ) -> Result<(), DenoiseError> {
        let weights = network.clone().into_record().into_bytes().map_err(|err| record_error(&self.root, err))?;
        write_atomically(&self.weights_path(epoch), &weights)?;
        let state = optimizer.into_bytes().map_err(|err| record_error(&self.root, err))?;
        write_atomically(&self.optimizer_path(epoch), &state)?;
        // The previous optimizer state and its checksum stay until `latest`
        // points past them: a run killed before that resumes from them.
        let mut sums = self.read_checksums()?.unwrap_or_default();
        let file_name = |path: PathBuf| path.file_name().unwrap_or_default().to_string_lossy().into_owned();
        sums.insert(file_name(self.weights_path(epoch)), sha256_hex(&weights));
        sums.insert(file_name(self.optimizer_path(epoch)), sha256_hex(&state));
        self.write_checksums(&sums)?;
        let mut curves = self.curves_up_to(epoch - 1)?;
        curves.push_str(curves_row);
        curves.push('\n');
        write_atomically(&self.curves_path(), curves.as_bytes())?;
        write_atomically(&self.root.join("latest"), format!("epoch-{epoch:04}\n").as_bytes())?;
        if epoch > 1 {
            let previous = self.optimizer_path(epoch - 1);
            std::fs::remove_file(&previous)
                .or_else(|err| if err.kind() == std::io::ErrorKind::NotFound { Ok(()) } else { Err(err) })
                .map_err(|err| DenoiseError::io(&previous, err))?;
            sums.remove(&file_name(previous));
            self.write_checksums(&sums)?;
        }
        Ok(())
    }

    /// `curves.csv` with the rows of epochs after `epoch` dropped: those of a
    /// run interrupted after writing its curves but before its checkpoint.
    fn curves_up_to(&self, epoch: u32) -> Result<String, DenoiseError> {
        let path = self.curves_path();
        let text = files::read_text_if_exists(&path)?.unwrap_or_default();
        let mut kept = format!("{CURVES_HEADER}\n");
        for line in text.lines().skip(1) {
            let row_epoch: u32 =
                line.split(',').next().and_then(|e| e.parse().ok()).ok_or_else(|| DenoiseError::Invalid {
                    path: path.clone(),
                    message: format!("row {line:?} does not start with an epoch"),
                })?;
            if row_epoch <= epoch {
                kept.push_str(line);
                kept.push('\n');
            }
        }
        Ok(kept)
    }
}

fn record_error(path: &Path, err: burn::store::RecordError) -> DenoiseError {
    DenoiseError::Invalid { path: path.to_path_buf(), message: err.to_string() }
}

fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), DenoiseError> {
    let parent = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|err| DenoiseError::io(parent, err))?;
    Ok(files::write(path, bytes)?)
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|byte| format!("{byte:02x}")).collect()
}

/// The optimizer of the study: Adam with beta1 0.9, beta2 0.99, epsilon 1e-8.
fn adam() -> ModuleOptimizer {
    AdamConfig::new().with_beta_1(0.9).with_beta_2(0.99).with_epsilon(1e-8).init()
}

/// What one epoch measured; a row of `curves.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct EpochRecord {
    pub epoch: u32,
    pub loss: f64,
    /// The rate of the epoch's first step (it changes at every step).
    pub learning_rate: f64,
    pub validation: Option<eval::Scores>,
    pub seconds: f64,
}

impl EpochRecord {
    fn csv_row(&self) -> String {
        let (psnr, rmse, ssim, ssim_global) = match &self.validation {
            Some(s) => (
                format!("{}", s.psnr),
                format!("{}", s.rmse),
                s.ssim.map(|v| v.to_string()).unwrap_or_default(),
                format!("{}", s.ssim_global),
            ),
            None => Default::default(),
        };
        format!(
            "{},{},{},{psnr},{rmse},{ssim},{ssim_global},{:.3}",
            self.epoch, self.loss, self.learning_rate, self.seconds
        )
    }
}

/// How a run went: the epochs it trained (none when it was already complete).
pub struct TrainSummary {
    pub resumed_from: Option<u32>,
    pub epochs: Vec<EpochRecord>,
}

fn epoch_seed(seed: u64, epoch: u32) -> u64 {
    seed ^ u64::from(epoch + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

fn open_pair(input: &Path, target: &Path, kind: TargetKind) -> Result<Pair, DenoiseError> {
    Ok(Pair::new(Dataset::open(input)?, Dataset::open(target)?, kind)?)
}

fn frame_tensor(values: &[f32], shape: [usize; 4], device: &Device) -> Tensor<4> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape), device)
}

/// The batch's loss and the recurrent state after its last frame, detached
/// from the graph, for a batch that continues this one.
fn batch_loss(
    network: &Denoiser,
    loss: Loss,
    batch: &Batch,
    hidden: Option<Hidden>,
    device: &Device,
) -> (Tensor<1>, Option<Hidden>) {
    let BatchShape { crop, frames, size, .. } = batch.shape;
    let inputs = (0..frames).map(|t| frame_tensor(batch.input_frame(t), [size, batch.channels, crop, crop], device));
    let targets: Vec<_> =
        (0..frames).map(|t| frame_tensor(batch.target_frame(t), [size, 3, crop, crop], device)).collect();
    let (outputs, last) = network.forward_sequence(inputs.collect(), hidden);
    let detached = last.map(|state| state.into_iter().map(Tensor::detach).collect());
    (loss.sequence(&outputs, &targets), detached)
}

/// Trains (or resumes training) into `out`. `device` must have autodiff
/// enabled. `on_epoch` sees each finished epoch, after its checkpoint is
/// written, and may stop the run there.
pub fn train(
    config: &TrainConfig,
    out: &Path,
    device: &Device,
    progress: &indicatif::ProgressBar,
    mut on_epoch: impl FnMut(&EpochRecord) -> ControlFlow<()>,
) -> Result<TrainSummary, DenoiseError> {
    config.validate().map_err(|message| DenoiseError::Invalid { path: out.to_path_buf(), message })?;
    let pairs = config
        .pairs
        .iter()
        .map(|p| Ok(TrainingPair { pair: open_pair(&p.input, &p.target, p.target_kind)?, kind: p.target_kind }))
        .collect::<Result<Vec<_>, DenoiseError>>()?;
    let pairs = Arc::new(pairs);
    let validation = match &config.validation {
        Some(v) => {
            let pair = open_pair(&v.input, &v.target, TargetKind::Clean)?;
            let available = pair.input.manifest.frame_count();
            if let Some(frames) = v.frames.filter(|&frames| frames > available) {
                return Err(DenoiseError::Invalid {
                    path: v.input.clone(),
                    message: format!("validation.frames is {frames} but this data set has {available} frames"),
                });
            }
            Some((pair, v.frames))
        }
        None => None,
    };

    let dir = ModelDir::new(out);
    let _lock = files::lock(out)?;
    let resumed_from = match dir.read_config()? {
        Some(saved) if saved != *config => {
            return Err(DenoiseError::Invalid {
                path: dir.config_path(),
                message: format!(
                    "was trained with another configuration; refusing to resume with this one \
                     (train into a new folder, or delete this one to start over). What differs:\n{}",
                    config_differences(&saved, config).join("\n")
                ),
            });
        }
        Some(_) => dir.latest()?,
        None => {
            write_atomically(&dir.config_path(), config.to_toml().as_bytes())?;
            None
        }
    };

    let mut network = config.network.init(config.seed, device);
    let mut optimizer = adam();
    match (resumed_from, &config.init_from) {
        (Some(epoch), _) => {
            network = dir.load_weights(network, epoch)?;
            optimizer = dir.load_optimizer(optimizer, epoch)?;
        }
        (None, Some(source)) => network = load_initial_weights(source, config, network)?,
        (None, None) => {
            if config.network.output_init == OutputInit::TargetMean {
                network = network.with_output_bias(target_mean(&pairs, config.loss.predicts_nonlinear())?);
            }
        }
    }

    let first_epoch = resumed_from.unwrap_or(0);
    let mut epochs = Vec::new();
    for epoch in first_epoch..config.epochs {
        let started = Instant::now();
        let first_learning_rate = config.schedule.learning_rate(f64::from(epoch));
        let stream = BatchStream::new(
            pairs.clone(),
            config.batch.clone(),
            config.network.features,
            epoch_seed(config.seed, epoch),
        )?;
        let mut batches = Prefetcher::spawn(stream, config.batches_per_epoch as usize);
        progress.set_length(u64::from(config.batches_per_epoch));
        progress.set_position(0);
        progress.set_message(format!("epoch {}/{}", epoch + 1, config.epochs));
        let mut loss_sum = 0.0;
        let mut hidden: Option<Hidden> = None;
        let mut step = 0u32;
        while let Some(batch) = batches.next_batch() {
            let batch = batch?;
            let carried = if batch.continues { hidden.take() } else { None };
            let (loss, last) = batch_loss(&network, config.loss, &batch, carried, device);
            hidden = last;
            let value: f32 = loss.clone().into_scalar();
            if !value.is_finite() {
                return Err(DenoiseError::Invalid {
                    path: out.to_path_buf(),
                    message: format!("training diverged: the loss became {value} in epoch {}", epoch + 1),
                });
            }
            loss_sum += f64::from(value);
            let gradients = GradientsParams::from_grads(loss.backward(), &network);
            let progress_in_epochs = f64::from(epoch) + f64::from(step) / f64::from(config.batches_per_epoch);
            network = optimizer.step(config.schedule.learning_rate(progress_in_epochs), network, gradients);
            step += 1;
            progress.inc(1);
        }
        drop(batches);
        let validation_scores = match &validation {
            Some((pair, frames)) => Some(validate(&network.valid(), config, pair, *frames, device)?),
            None => None,
        };
        let record = EpochRecord {
            epoch: epoch + 1,
            loss: loss_sum / f64::from(config.batches_per_epoch),
            learning_rate: first_learning_rate,
            validation: validation_scores,
            seconds: started.elapsed().as_secs_f64(),
        };
        dir.save_checkpoint(&network, &optimizer, epoch + 1, &record.csv_row())?;
        let flow = on_epoch(&record);
        epochs.push(record);
        if flow.is_break() {
            break;
        }
    }
    Ok(TrainSummary { resumed_from, epochs })
}

fn load_initial_weights(source: &Path, config: &TrainConfig, network: Denoiser) -> Result<Denoiser, DenoiseError> {
    let source_dir = ModelDir::new(source);
    let source_config = source_dir.read_config()?.ok_or_else(|| DenoiseError::Invalid {
        path: source.to_path_buf(),
        message: "init_from names no model folder (it has no config.toml)".into(),
    })?;
    if source_config.network != config.network {
        return Err(DenoiseError::Invalid {
            path: source.to_path_buf(),
            message: format!(
                "init_from's network {:?} differs from this configuration's {:?}",
                source_config.network, config.network
            ),
        });
    }
    let epoch = source_dir.latest()?.ok_or_else(|| DenoiseError::Invalid {
        path: source.to_path_buf(),
        message: "init_from names a model with no finished epoch".into(),
    })?;
    source_dir.load_weights(network, epoch)
}

fn validate(
    network: &Denoiser,
    config: &TrainConfig,
    pair: &Pair,
    frames: Option<usize>,
    device: &Device,
) -> Result<eval::Scores, DenoiseError> {
    let count = frames.unwrap_or(usize::MAX).min(pair.input.manifest.frame_count());
    let plain = device.clone().without_autodiff();
    let mut sequence = SequenceDenoiser::new(network, &config.network, config.loss, &pair.input, 0..count, &plain);
    let evaluation = eval::evaluate_outputs(pair, count, "validation", &pair.input.path, |_| {
        sequence.next_frame().expect("asked for no more frames than the sequence has").map(|(_, image)| image)
    })?;
    Ok(evaluation.mean_scores)
}
