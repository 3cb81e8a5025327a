//! Training batches read from data set memory maps: random square crops of
//! consecutive frames, augmented, laid out as the network wants them.
//!
//! A batch is `size` crops of `frames` consecutive frames of one (input,
//! target) pair, drawn at random among the pairs. The next batches continue the
//! same crops with the following frames until the sequence ends; then a new
//! pair, new positions and new augmentations are drawn. Each crop gets its own
//! rotation by a multiple of 90 degrees, applied alike to input, features and
//! target, and, for clean targets only, a per-channel gain in [0, 2] on input
//! and target colour (a noisy target's noise must stay that of a render).

use std::ops::Range;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use dataset::{Buffer, Crop, DatasetError, Pair, TargetKind};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::loss::NONLINEAR_EXPONENT;
use crate::model::Features;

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
}

impl Default for BatchShape {
    fn default() -> Self {
        Self { crop: 128, frames: 7, size: 4 }
    }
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

struct Run {
    pair: usize,
    next_frame: usize,
    crops: Vec<(usize, usize, Augmentation)>,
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
        let next_frame = self.rng.random_range(0..=manifest.frame_count() - self.shape.frames);
        let crops = (0..self.shape.size)
            .map(|_| {
                let row = self.rng.random_range(0..=manifest.height - self.shape.crop);
                let column = self.rng.random_range(0..=manifest.width - self.shape.crop);
                let quarter_turns = self.rng.random_range(0..4u8);
                let gain = match training.kind {
                    TargetKind::Clean => std::array::from_fn(|_| self.rng.random_range(0.0..=2.0f32)),
                    TargetKind::Noisy => [1.0; 3],
                };
                (row, column, Augmentation { quarter_turns, gain })
            })
            .collect();
        Run { pair, next_frame, crops }
    }

    pub fn next_batch(&mut self) -> Result<Batch, DatasetError> {
        let frames_in_pair = |run: &Run| self.pairs[run.pair].pair.input.manifest.frame_count();
        let run = match self.run.take() {
            Some(run) if run.next_frame + self.shape.frames <= frames_in_pair(&run) => run,
            _ => self.start_run(),
        };
        let frames = run.next_frame..run.next_frame + self.shape.frames;
        let batch = self.read(&run, frames.clone())?;
        self.run = Some(Run { next_frame: frames.end, ..run });
        Ok(batch)
    }

    fn read(&self, run: &Run, frames: Range<usize>) -> Result<Batch, DatasetError> {
        let BatchShape { crop: n, frames: t_count, size } = self.shape.clone();
        let channels = self.features.channels();
        let pair = &self.pairs[run.pair].pair;
        let mut input = vec![0f32; t_count * size * channels * n * n];
        let mut target = vec![0f32; t_count * size * 3 * n * n];
        let mut origins = Vec::with_capacity(size);
        for (item, &(row, column, augmentation)) in run.crops.iter().enumerate() {
            let crop = Crop { frames: frames.clone(), rows: row..row + n, columns: column..column + n };
            let color = pair.input.read_crop(Buffer::DemodulatedColor, &crop)?;
            let normal = pair.input.read_crop(Buffer::Normal, &crop)?;
            let albedo = match self.features {
                Features::ColorNormalAlbedo => Some(pair.input.read_crop(Buffer::Albedo, &crop)?),
                Features::ColorNormal => None,
            };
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
                            input[input_at(c)] = nonlinear(gain * color[source + c]);
                            input[input_at(3 + c)] = normal[source + c];
                            if let Some(albedo) = &albedo {
                                input[input_at(6 + c)] = albedo[source + c];
                            }
                            target[target_at(c)] = gain * reference[source + c];
                        }
                    }
                }
            }
            origins.push(CropOrigin { pair: run.pair, frames: frames.clone(), row, column, augmentation });
        }
        Ok(Batch { shape: self.shape.clone(), channels, input, target, origins })
    }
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
