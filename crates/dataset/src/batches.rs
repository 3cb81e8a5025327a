//! Training batches read from data set memory maps: random square crops of
//! consecutive frames, augmented, laid out as the network wants them. The
//! draws ([`CropPlan`]) are apart from the reading ([`read_crop`]), so that
//! the Python package's data set reads, one crop at a time, exactly the crops
//! `sppkit train` reads for the same seed.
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
use std::path::Path;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::{Buffer, Crop, Dataset, DatasetError, Pair, TargetKind};

/// The exponent of the "non-linear" domain: network inputs, and the targets
/// and outputs of a loss in that domain, are radiance^0.2.
pub const NONLINEAR_EXPONENT: f32 = 0.2;

/// Which per-pixel buffers the network sees, besides de-modulated colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Features {
    /// De-modulated colour and normal: 6 channels (the study's input).
    #[default]
    ColorNormal,
    /// De-modulated colour, normal and albedo: 9 channels.
    ColorNormalAlbedo,
    /// Another denoiser's de-modulated output (a data set's
    /// `prefiltered.npy`), then de-modulated colour, normal and albedo: 12
    /// channels. The network refines that output: its prediction is the
    /// prefiltered radiance times exp(the network's output), so a network
    /// whose output layer starts at zero returns it as it is.
    PrefilteredColorNormalAlbedo,
}

/// How a buffer's values become network input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputTransform {
    /// Radiance^0.2 ([`nonlinear`]), after any gain.
    Nonlinear,
    Identity,
}

impl InputTransform {
    pub fn apply(self, value: f32) -> f32 {
        match self {
            InputTransform::Nonlinear => nonlinear(value),
            InputTransform::Identity => value,
        }
    }
}

impl Features {
    /// The buffers the network sees, three channels each, in order.
    pub fn planes(self) -> &'static [(Buffer, InputTransform)] {
        use Buffer::{Albedo, DemodulatedColor, DemodulatedPrefiltered, Normal};
        use InputTransform::{Identity, Nonlinear};
        match self {
            Features::ColorNormal => &[(DemodulatedColor, Nonlinear), (Normal, Identity)],
            Features::ColorNormalAlbedo => &[(DemodulatedColor, Nonlinear), (Normal, Identity), (Albedo, Identity)],
            Features::PrefilteredColorNormalAlbedo => &[
                (DemodulatedPrefiltered, Nonlinear),
                (DemodulatedColor, Nonlinear),
                (Normal, Identity),
                (Albedo, Identity),
            ],
        }
    }

    pub fn channels(self) -> usize {
        3 * self.planes().len()
    }

    /// Whether the network's output scales another denoiser's (see
    /// [`Features::PrefilteredColorNormalAlbedo`]).
    pub fn refines(self) -> bool {
        self == Features::PrefilteredColorNormalAlbedo
    }
}

pub struct TrainingPair {
    pub pair: Pair,
    pub kind: TargetKind,
}

/// A pair to train or validate on. A data set packed with NaN or infinite
/// colour values (`dataset build --allow-nonfinite`) is refused, named: one
/// such value in a crop makes the loss NaN and training diverge.
pub fn open_pair(input: &Path, target: &Path, kind: TargetKind) -> Result<Pair, DatasetError> {
    let open = |path: &Path| -> Result<Dataset, DatasetError> {
        let data = Dataset::open(path)?;
        let count = data.manifest.nonfinite_values;
        if count > 0 {
            return Err(DatasetError::invalid(
                path,
                format!(
                    "holds {count} NaN or infinite colour values (packed with --allow-nonfinite); training on it \
                     would diverge: re-render those frames, or pack the data set without them"
                ),
            ));
        }
        Ok(data)
    };
    Pair::new(open(input)?, open(target)?, kind)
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

/// The seed of epoch `epoch`'s batches in a run seeded by `seed`: every
/// epoch draws its own batches, and a resumed run draws the ones an
/// uninterrupted run would.
pub fn epoch_seed(seed: u64, epoch: u32) -> u64 {
    seed ^ u64::from(epoch + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15)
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

/// Where the crops of the next batches are: the seeded draws of a
/// [`BatchStream`], without reading anything. A batch's crops are read by
/// [`read_crop`], one at a time, by the stream or by anyone else.
pub struct CropPlan {
    /// (frame count, height, width) of each pair.
    sizes: Vec<(usize, usize, usize)>,
    kinds: Vec<TargetKind>,
    shape: BatchShape,
    rng: StdRng,
    run: Option<Run>,
}

/// The crops of one batch, and whether they continue the previous batch's.
pub struct PlannedBatch {
    /// The crops are those of the previous batch, at the frames that follow
    /// its frames: its last recurrent state is this batch's first.
    pub continues: bool,
    pub origins: Vec<CropOrigin>,
}

impl CropPlan {
    /// Refuses pairs too small for the batch shape.
    pub fn new(pairs: &[TrainingPair], shape: BatchShape, seed: u64) -> Result<Self, DatasetError> {
        if pairs.is_empty() {
            return Err(DatasetError::invalid(std::path::Path::new("."), "no training pairs given"));
        }
        for training in pairs {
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
        let sizes = pairs
            .iter()
            .map(|training| {
                let manifest = &training.pair.input.manifest;
                (manifest.frame_count(), manifest.height, manifest.width)
            })
            .collect();
        let kinds = pairs.iter().map(|training| training.kind).collect();
        Ok(Self { sizes, kinds, shape, rng: StdRng::seed_from_u64(seed), run: None })
    }

    pub fn shape(&self) -> &BatchShape {
        &self.shape
    }

    fn start_run(&mut self) -> Run {
        let pair = self.rng.random_range(0..self.sizes.len());
        let (frame_count, height, width) = self.sizes[pair];
        let last_start = frame_count - self.shape.frames;
        let shared_start = self.rng.random_range(0..=last_start);
        let crops = (0..self.shape.size)
            .map(|_| {
                let next_frame = match self.shape.order {
                    BatchOrder::Independent => self.rng.random_range(0..=last_start),
                    BatchOrder::Sequential => shared_start,
                };
                let row = self.rng.random_range(0..=height - self.shape.crop);
                let column = self.rng.random_range(0..=width - self.shape.crop);
                let quarter_turns = self.rng.random_range(0..4u8);
                let gain = match self.kinds[pair] {
                    TargetKind::Clean => std::array::from_fn(|_| self.rng.random_range(0.0..=2.0f32)),
                    TargetKind::Noisy => [1.0; 3],
                };
                RunCrop { next_frame, row, column, augmentation: Augmentation { quarter_turns, gain } }
            })
            .collect();
        Run { pair, crops }
    }

    /// The crops of the next batch.
    pub fn next_batch(&mut self) -> PlannedBatch {
        let frames = self.shape.frames;
        let continued = match (self.run.take(), self.shape.order) {
            (Some(run), BatchOrder::Sequential) => {
                let count = self.sizes[run.pair].0;
                run.crops.iter().all(|crop| crop.next_frame + frames <= count).then_some(run)
            }
            _ => None,
        };
        let continues = continued.is_some();
        let run = continued.unwrap_or_else(|| self.start_run());
        let origins = run
            .crops
            .iter()
            .map(|&RunCrop { next_frame, row, column, augmentation }| CropOrigin {
                pair: run.pair,
                frames: next_frame..next_frame + frames,
                row,
                column,
                augmentation,
            })
            .collect();
        let crops = run.crops.iter().map(|crop| RunCrop { next_frame: crop.next_frame + frames, ..*crop }).collect();
        self.run = Some(Run { crops, ..run });
        PlannedBatch { continues, origins }
    }
}

/// One crop of a pair as the network sees it: input [frames, channels, crop,
/// crop] and target [frames, 3, crop, crop], C order, rotated and with the
/// gain applied as `origin` says.
pub struct CropValues {
    pub input: Vec<f32>,
    pub target: Vec<f32>,
}

/// Reads the `crop` x `crop` crop at `origin` of `pair` (`origin.pair` is
/// not looked at).
pub fn read_crop(
    pair: &Pair,
    features: Features,
    crop: usize,
    origin: &CropOrigin,
) -> Result<CropValues, DatasetError> {
    let n = crop;
    let t_count = origin.frames.len();
    let channels = features.channels();
    let Augmentation { quarter_turns, gain } = origin.augmentation;
    let area = Crop {
        frames: origin.frames.clone(),
        rows: origin.row..origin.row + n,
        columns: origin.column..origin.column + n,
    };
    let planes = features
        .planes()
        .iter()
        .map(|&(buffer, transform)| Ok((pair.input.read_crop(buffer, &area)?, transform)))
        .collect::<Result<Vec<_>, DatasetError>>()?;
    let reference = pair.target.read_crop(Buffer::DemodulatedColor, &area)?;
    let mut input = vec![0f32; t_count * channels * n * n];
    let mut target = vec![0f32; t_count * 3 * n * n];
    for t in 0..t_count {
        for y in 0..n {
            for x in 0..n {
                let (sy, sx) = rotated_source(quarter_turns, n, y, x);
                let source = ((t * n + sy) * n + sx) * 3;
                for c in 0..3 {
                    for (plane, (values, transform)) in planes.iter().enumerate() {
                        // The gain scales radiance, not normals or albedo.
                        input[((t * channels + 3 * plane + c) * n + y) * n + x] = match transform {
                            InputTransform::Nonlinear => transform.apply(gain[c] * values[source + c]),
                            InputTransform::Identity => values[source + c],
                        };
                    }
                    target[((t * 3 + c) * n + y) * n + x] = gain[c] * reference[source + c];
                }
            }
        }
    }
    Ok(CropValues { input, target })
}

/// An endless, seeded stream of batches.
pub struct BatchStream {
    pairs: Arc<Vec<TrainingPair>>,
    features: Features,
    plan: CropPlan,
}

impl BatchStream {
    /// Refuses pairs too small for the batch shape.
    pub fn new(
        pairs: Arc<Vec<TrainingPair>>,
        shape: BatchShape,
        features: Features,
        seed: u64,
    ) -> Result<Self, DatasetError> {
        let plan = CropPlan::new(&pairs, shape, seed)?;
        Ok(Self { pairs, features, plan })
    }

    pub fn next_batch(&mut self) -> Result<Batch, DatasetError> {
        let PlannedBatch { continues, origins } = self.plan.next_batch();
        let shape = self.plan.shape().clone();
        let channels = self.features.channels();
        let (n, t_count, size) = (shape.crop, shape.frames, shape.size);
        let (input_len, target_len) = (channels * n * n, 3 * n * n);
        let mut input = vec![0f32; t_count * size * input_len];
        let mut target = vec![0f32; t_count * size * target_len];
        for (item, origin) in origins.iter().enumerate() {
            let values = read_crop(&self.pairs[origin.pair].pair, self.features, n, origin)?;
            // Frame-major: frame t of every crop, then frame t + 1.
            for t in 0..t_count {
                let at = (t * size + item) * input_len;
                input[at..at + input_len].copy_from_slice(&values.input[t * input_len..(t + 1) * input_len]);
                let at = (t * size + item) * target_len;
                target[at..at + target_len].copy_from_slice(&values.target[t * target_len..(t + 1) * target_len]);
            }
        }
        Ok(Batch { shape, continues, channels, input, target, origins })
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
