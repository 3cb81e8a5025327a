//! Training batches read from data set memory maps: random square crops of
//! consecutive frames, augmented, laid out as the network wants them.
//!
//! A batch is `size` crops of `frames` consecutive frames of one (input,
//! target) pair, drawn at random among the pairs. In [`BatchOrder::Independent`]
//! order every batch draws new crops, each with its own start frame, drawn
//! uniformly; in [`BatchOrder::Sequential`] order (the study's) the next
//! batches continue the same crops with the following frames until the
//! sequence ends, and only then are a new pair, new positions and new
//! augmentations drawn. Each crop gets its own rotation by a multiple of 90
//! degrees, applied alike to input, features and target, and, for clean
//! targets only, a per-channel gain in [0, 2] on input and target colour (a
//! noisy target's noise must stay that of a render).

use std::ops::Range;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use dataset::{Buffer, Crop, DatasetError, Pair, TargetKind};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::loss::NONLINEAR_EXPONENT;
use crate::model::{Features, InputTransform};

pub struct TrainingPair {
    pub pair: Pair,
    pub kind: TargetKind,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BatchShape {
    /// Side of the square crops, in pixels.
    pub crop: usize,
    /// Consecutive frames per crop.
    pub frames: usize,
    /// Crops per batch.
    pub size: usize,
    pub order: BatchOrder,
}

impl Default for BatchShape {
    fn default() -> Self {
        Self { crop: 128, frames: 7, size: 4, order: BatchOrder::default() }
    }
}

/// How consecutive batches relate (see docs/DESIGN.md, "Batches").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum BatchOrder {
    /// Every batch draws new crops, each starting at a frame drawn uniformly,
    /// and the recurrent state starts at zero for each.
    #[default]
    Independent,
    /// The study's "batches after each other were using the same sequence
    /// until it ends": the following batches continue the crops with the next
    /// frames, and training carries the recurrent state, detached, from one
    /// batch to the next.
    Sequential,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Augmentation {
    /// Counter-clockwise quarter turns, 0..4.
    pub quarter_turns: u8,
    /// Per-channel gain on input and target colour; 1 for noisy targets.
    pub gain: [f32; 3],
}

/// Where one crop of a batch came from.
#[derive(Clone, Debug, PartialEq)]
pub struct CropOrigin {
    pub pair: usize,
    pub frames: Range<usize>,
    pub row: usize,
    pub column: usize,
    pub augmentation: Augmentation,
}

/// Network input and target, frame-major: `input` is [frames, size, channels,
/// crop, crop] and `target` [frames, size, 3, crop, crop], C order.
pub struct Batch {
    pub shape: BatchShape,
    /// The crops are those of the previous batch, at the frames that follow
    /// its frames: its last recurrent state is this batch's first.
    pub continues: bool,
    pub channels: usize,
    pub input: Vec<f32>,
    pub target: Vec<f32>,
    pub origins: Vec<CropOrigin>,
}

impl Batch {
    pub fn input_frame(&self, t: usize) -> &[f32] {
        let len = self.shape.size * self.channels * self.shape.crop * self.shape.crop;
        &self.input[t * len..(t + 1) * len]
    }

    pub fn target_frame(&self, t: usize) -> &[f32] {
        let len = self.shape.size * 3 * self.shape.crop * self.shape.crop;
        &self.target[t * len..(t + 1) * len]
    }
}

/// The network's input transform of de-modulated colour.
pub fn nonlinear(value: f32) -> f32 {
    value.max(0.0).powf(NONLINEAR_EXPONENT)
}

/// The source pixel of pixel (row, column) of an n x n crop turned
/// counter-clockwise by `quarter_turns` quarter turns.
pub fn rotated_source(quarter_turns: u8, n: usize, row: usize, column: usize) -> (usize, usize) {
    match quarter_turns % 4 {
        0 => (row, column),
        1 => (column, n - 1 - row),
        2 => (n - 1 - row, n - 1 - column),
        _ => (n - 1 - column, row),
    }
}

/// Crops of one pair being read: where each is and the frame it reads next.
struct Run {
    pair: usize,
    crops: Vec<RunCrop>,
}

#[derive(Clone, Copy)]
struct RunCrop {
    next_frame: usize,
    row: usize,
    column: usize,
    augmentation: Augmentation,
}

/// An endless, seeded stream of batches.
pub struct BatchStream {
    pairs: Arc<Vec<TrainingPair>>,
    shape: BatchShape,
    features: Features,
    rng: StdRng,
    run: Option<Run>,
}

impl BatchStream {
    /// Refuses pairs too small for the batch shape.
    pub fn new(
        pairs: Arc<Vec<TrainingPair>>,
        shape: BatchShape,
        features: Features,
        seed: u64,
    ) -> Result<Self, DatasetError> {
        if pairs.is_empty() {
            return Err(DatasetError::invalid(std::path::Path::new("."), "no training pairs given"));
        }
        for training in pairs.iter() {
            let manifest = &training.pair.input.manifest;
            if manifest.width < shape.crop || manifest.height < shape.crop || manifest.frame_count() < shape.frames {
                return Err(DatasetError::invalid(
                    &training.pair.input.path,
                    format!(
                        "{}x{}, {} frames: too small for {}x{} crops of {} frames",
                        manifest.width,
                        manifest.height,
                        manifest.frame_count(),
                        shape.crop,
                        shape.crop,
                        shape.frames
                    ),
                ));
            }
        }
        Ok(Self { pairs, shape, features, rng: StdRng::seed_from_u64(seed), run: None })
    }

    fn start_run(&mut self) -> Run {
        let pair = self.rng.random_range(0..self.pairs.len());
        let training = &self.pairs[pair];
        let manifest = &training.pair.input.manifest;
        let last_start = manifest.frame_count() - self.shape.frames;
        let shared_start = self.rng.random_range(0..=last_start);
        let crops = (0..self.shape.size)
            .map(|_| {
                let next_frame = match self.shape.order {
                    BatchOrder::Independent => self.rng.random_range(0..=last_start),
                    BatchOrder::Sequential => shared_start,
                };
                let row = self.rng.random_range(0..=manifest.height - self.shape.crop);
                let column = self.rng.random_range(0..=manifest.width - self.shape.crop);
                let quarter_turns = self.rng.random_range(0..4u8);
                let gain = match training.kind {
                    TargetKind::Clean => std::array::from_fn(|_| self.rng.random_range(0.0..=2.0f32)),
                    TargetKind::Noisy => [1.0; 3],
                };
                RunCrop { next_frame, row, column, augmentation: Augmentation { quarter_turns, gain } }
            })
            .collect();
        Run { pair, crops }
    }

    pub fn next_batch(&mut self) -> Result<Batch, DatasetError> {
        let frames = self.shape.frames;
        let continued = match (self.run.take(), self.shape.order) {
            (Some(run), BatchOrder::Sequential) => {
                let count = self.pairs[run.pair].pair.input.manifest.frame_count();
                run.crops.iter().all(|crop| crop.next_frame + frames <= count).then_some(run)
            }
            _ => None,
        };
        let continues = continued.is_some();
        let run = continued.unwrap_or_else(|| self.start_run());
        let mut batch = self.read(&run)?;
        batch.continues = continues;
        let crops = run.crops.iter().map(|crop| RunCrop { next_frame: crop.next_frame + frames, ..*crop }).collect();
        self.run = Some(Run { crops, ..run });
        Ok(batch)
    }

    fn read(&self, run: &Run) -> Result<Batch, DatasetError> {
        let BatchShape { crop: n, frames: t_count, size, .. } = self.shape.clone();
        let channels = self.features.channels();
        let pair = &self.pairs[run.pair].pair;
        let mut input = vec![0f32; t_count * size * channels * n * n];
        let mut target = vec![0f32; t_count * size * 3 * n * n];
        let mut origins = Vec::with_capacity(size);
        for (item, &RunCrop { next_frame, row, column, augmentation }) in run.crops.iter().enumerate() {
            let frames = next_frame..next_frame + t_count;
            let crop = Crop { frames: frames.clone(), rows: row..row + n, columns: column..column + n };
            let planes = self
                .features
                .planes()
                .iter()
                .map(|&(buffer, transform)| Ok((pair.input.read_crop(buffer, &crop)?, transform)))
                .collect::<Result<Vec<_>, DatasetError>>()?;
            let reference = pair.target.read_crop(Buffer::DemodulatedColor, &crop)?;
            for t in 0..t_count {
                for y in 0..n {
                    for x in 0..n {
                        let (sy, sx) = rotated_source(augmentation.quarter_turns, n, y, x);
                        let source = ((t * n + sy) * n + sx) * 3;
                        let input_at = |c: usize| (((t * size + item) * channels + c) * n + y) * n + x;
                        let target_at = |c: usize| (((t * size + item) * 3 + c) * n + y) * n + x;
                        for c in 0..3 {
                            let gain = augmentation.gain[c];
                            for (plane, (values, transform)) in planes.iter().enumerate() {
                                // The gain scales radiance, not normals or albedo.
                                input[input_at(3 * plane + c)] = match transform {
                                    InputTransform::Nonlinear => transform.apply(gain * values[source + c]),
                                    InputTransform::Identity => values[source + c],
                                };
                            }
                            target[target_at(c)] = gain * reference[source + c];
                        }
                    }
                }
            }
            origins.push(CropOrigin { pair: run.pair, frames, row, column, augmentation });
        }
        Ok(Batch { shape: self.shape.clone(), continues: false, channels, input, target, origins })
    }
}

/// Frames read per pair by [`target_mean`]: evenly spaced, enough for a mean.
const MEAN_FRAMES: usize = 16;

/// The mean of the pairs' de-modulated targets per channel, in the domain the
/// network predicts (radiance, or radiance^0.2 when `nonlinear`), over up to
/// [`MEAN_FRAMES`] evenly spaced frames of each pair.
pub fn target_mean(pairs: &[TrainingPair], nonlinear_domain: bool) -> Result<[f32; 3], DatasetError> {
    let mut sums = [0f64; 3];
    let mut count = 0u64;
    for training in pairs {
        let manifest = &training.pair.target.manifest;
        let frames = manifest.frame_count();
        for index in 0..frames.min(MEAN_FRAMES) {
            let frame = index * frames / frames.min(MEAN_FRAMES);
            let crop = Crop { frames: frame..frame + 1, rows: 0..manifest.height, columns: 0..manifest.width };
            let values = training.pair.target.read_crop(Buffer::DemodulatedColor, &crop)?;
            for pixel in values.chunks_exact(3) {
                for (sum, &value) in sums.iter_mut().zip(pixel) {
                    *sum += f64::from(if nonlinear_domain { nonlinear(value) } else { value });
                }
            }
            count += (values.len() / 3) as u64;
        }
    }
    Ok(sums.map(|sum| (sum / count.max(1) as f64) as f32))
}

/// Reads batches on another thread, a few ahead, so that loading never stalls
/// a training step.
pub struct Prefetcher {
    /// Taken on drop, before the worker is joined.
    receiver: Option<Receiver<Result<Batch, DatasetError>>>,
    worker: Option<JoinHandle<()>>,
}

const PREFETCH_DEPTH: usize = 2;

impl Prefetcher {
    /// Produces `count` batches of `stream`.
    pub fn spawn(mut stream: BatchStream, count: usize) -> Self {
        let (sender, receiver): (SyncSender<_>, _) = sync_channel(PREFETCH_DEPTH);
        let worker = std::thread::spawn(move || {
            for _ in 0..count {
                let batch = stream.next_batch();
                let failed = batch.is_err();
                if sender.send(batch).is_err() || failed {
                    return;
                }
            }
        });
        Self { receiver: Some(receiver), worker: Some(worker) }
    }

    /// The next batch; `None` once all `count` have been taken.
    pub fn next_batch(&mut self) -> Option<Result<Batch, DatasetError>> {
        self.receiver.as_ref()?.recv().ok()
    }
}

impl Drop for Prefetcher {
    fn drop(&mut self) {
        // The worker stops at its next send once the receiver is gone; join it
        // so its memory maps are released before the caller goes on.
        drop(self.receiver.take());
        if let Some(worker) = self.worker.take() {
            let _ = worker.join();
        }
    }
}
