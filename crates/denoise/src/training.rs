//! `sppkit train`: the training loop, checkpointed into a model folder
//! ([`crate::model_dir`]) after every epoch. Every epoch's batches are drawn
//! from a generator seeded by (seed, epoch), and the weights are initialised
//! from the seed, so a resumed run computes what an uninterrupted one would
//! have.

use std::ops::ControlFlow;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, FloatDType, Tensor, TensorData};
use dataset::{Pair, TargetKind};

use crate::DenoiseError;
use crate::config::TrainConfig;
use crate::inference::SequenceDenoiser;
use crate::loss::Loss;
use crate::model::{Denoiser, Features, Hidden, OutputInit, prediction};
use crate::model_dir::{EpochRecord, ModelDir};
use dataset::batches::{Batch, BatchShape, BatchStream, Prefetcher, TrainingPair, epoch_seed, open_pair, target_mean};

/// The optimizer of the study: Adam with beta1 0.9, beta2 0.99, epsilon 1e-8.
fn adam() -> ModuleOptimizer {
    AdamConfig::new().with_beta_1(0.9).with_beta_2(0.99).with_epsilon(1e-8).init()
}

/// How a run went: the epochs it trained (none when it was already complete).
pub struct TrainSummary {
    pub resumed_from: Option<u32>,
    pub epochs: Vec<EpochRecord>,
}

fn frame_tensor(values: &[f32], shape: [usize; 4], device: &Device) -> Tensor<4> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape), device)
}

/// The batch's loss and the recurrent state after its last frame, detached
/// from the graph, for a batch that continues this one.
fn batch_loss(
    network: &Denoiser,
    features: Features,
    loss: Loss,
    batch: &Batch,
    hidden: Option<Hidden>,
    device: &Device,
    compute_dtype: FloatDType,
) -> (Tensor<1>, Option<Hidden>) {
    let BatchShape { crop, frames, size, .. } = batch.shape;
    let inputs: Vec<_> = (0..frames)
        .map(|t| frame_tensor(batch.input_frame(t), [size, batch.channels, crop, crop], device).cast(compute_dtype))
        .collect();
    let targets: Vec<_> =
        (0..frames).map(|t| frame_tensor(batch.target_frame(t), [size, 3, crop, crop], device)).collect();
    let (outputs, last) = network.forward_sequence(inputs.clone(), hidden);
    let outputs: Vec<_> = outputs
        .into_iter()
        .zip(&inputs)
        .map(|(output, input)| prediction(features, input, output).cast(FloatDType::F32))
        .collect();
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
    progress: &dyn progress::Progress,
    mut on_epoch: impl FnMut(&EpochRecord) -> ControlFlow<()>,
) -> Result<TrainSummary, DenoiseError> {
    config.validate().map_err(|message| DenoiseError::Invalid { path: out.to_path_buf(), message })?;
    let precision = config.network.precision;
    if !precision.runs_on(device) {
        return Err(DenoiseError::Invalid {
            path: out.to_path_buf(),
            message: format!(
                "network.precision {precision:?} runs on the GPU backends (--device cuda or wgpu); \
                 the CPU backend trains in f32"
            ),
        });
    }
    let compute_dtype = precision.compute_dtype(device);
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
    let resumed_from = dir.resume_point(config, device)?;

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
        progress.start(u64::from(config.batches_per_epoch), "batches");
        progress.status(&format!("epoch {}/{}", epoch + 1, config.epochs));
        let mut loss_sum = 0.0;
        let mut hidden: Option<Hidden> = None;
        let mut step = 0u32;
        while let Some(batch) = batches.next_batch() {
            let batch = batch?;
            let carried = if batch.continues { hidden.take() } else { None };
            let (loss, last) =
                batch_loss(&network, config.network.features, config.loss, &batch, carried, device, compute_dtype);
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
            progress.set_position(u64::from(step));
        }
        drop(batches);
        let validation_scores = match &validation {
            Some((pair, frames)) => Some(validation_scores(&network.valid(), config, pair, *frames, device)?),
            None => None,
        };
        let record = EpochRecord {
            epoch: epoch + 1,
            loss: loss_sum / f64::from(config.batches_per_epoch),
            learning_rate: first_learning_rate,
            validation: validation_scores,
            seconds: started.elapsed().as_secs_f64(),
        };
        dir.save_checkpoint(&network, &optimizer, epoch + 1, &record.csv_row(), device)?;
        let flow = on_epoch(&record);
        epochs.push(record);
        if flow.is_break() {
            break;
        }
    }
    progress.finish();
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

fn validation_scores(
    network: &Denoiser,
    config: &TrainConfig,
    pair: &Pair,
    frames: Option<usize>,
    device: &Device,
) -> Result<eval::ReportedScores, DenoiseError> {
    let count = frames.unwrap_or(usize::MAX).min(pair.input.manifest.frame_count());
    let plain = device.clone().without_autodiff();
    let mut sequence = SequenceDenoiser::new(network, &config.network, config.loss, &pair.input, 0..count, &plain);
    let evaluation = eval::score_against_reference(pair, count, "validation", &pair.input.path, |_| {
        sequence.next_frame().expect("asked for no more frames than the sequence has").map(|(_, image)| image)
    })?;
    Ok(evaluation.mean)
}
