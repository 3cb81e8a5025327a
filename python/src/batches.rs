//! The reader behind `sppkit.Dataset`: the crops `sppkit train` draws for a
//! seed ([`dataset::batches::CropPlan`]), read one at a time by the function
//! the training batches are read with ([`dataset::batches::read_crop`]).

use std::path::PathBuf;
use std::sync::Arc;

use dataset::TargetKind;
use dataset::batches::{
    Augmentation, BatchOrder, BatchShape, BatchStream, CropOrigin, CropPlan, Features, TrainingPair, open_pair,
    read_crop,
};
use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::prelude::*;
use serde::Deserialize;
use serde::de::value::{Error as NameError, StrDeserializer};

use crate::error;

/// A crop's origin as Python holds it: (pair, first frame, row, column,
/// quarter turns, per-channel gain).
type Origin = (usize, usize, usize, usize, u8, [f32; 3]);

/// An input and a target array, and for a batch whether it continues the
/// previous one.
type Batch<'py> = (Bound<'py, PyAny>, Bound<'py, PyAny>, bool);

/// Crops planned at most by one `plan` call: ten million origins are about
/// half a GiB in Python.
const MOST_PLANNED_CROPS: usize = 10_000_000;

/// One of sppkit's kebab-case names (`clean`, `color-normal`,
/// `sequential`), as its configuration files spell it.
fn from_name<'de, T: Deserialize<'de>>(what: &str, name: &'de str, names: &str) -> PyResult<T> {
    T::deserialize(StrDeserializer::<NameError>::new(name))
        .map_err(|_| error(format!("{what} {name:?} is not one of {names}")))
}

/// Training pairs opened as `sppkit train` opens them, and how their crops
/// are read.
#[pyclass(frozen, module = "sppkit._sppkit")]
pub struct Pairs {
    pairs: Arc<Vec<TrainingPair>>,
    features: Features,
    crop: usize,
    frames: usize,
}

impl Pairs {
    fn shape(&self, size: usize, order: &str) -> PyResult<BatchShape> {
        let order: BatchOrder = from_name("order", order, "independent, sequential")?;
        if size == 0 {
            return Err(error("batch_size must be at least 1"));
        }
        Ok(BatchShape { crop: self.crop, frames: self.frames, size, order })
    }

    /// Refuses crops whose values, with the reading's temporaries, would not
    /// fit in the memory available.
    fn check_fits(&self, crops: usize) -> PyResult<()> {
        let values = (self.features.channels() + 3) * self.frames * self.crop * self.crop;
        // The values returned, and the planes read on the way.
        let needed = (crops as f64) * (values as f64) * 4.0 * 2.0;
        match files::available_memory_bytes() {
            Some(available) if needed > available as f64 => Err(error(format!(
                "{crops} crop(s) of {} frames of {}x{} need about {:.1} GiB, and this machine has {:.1} GiB available",
                self.frames,
                self.crop,
                self.crop,
                needed / files::GIB,
                available as f64 / files::GIB
            ))),
            _ => Ok(()),
        }
    }
}

#[pymethods]
impl Pairs {
    #[new]
    #[pyo3(signature = (pairs, *, target, features, crop, frames))]
    fn new(
        py: Python<'_>,
        pairs: Vec<(PathBuf, PathBuf)>,
        target: &str,
        features: &str,
        crop: usize,
        frames: usize,
    ) -> PyResult<Self> {
        let kind: TargetKind = from_name("target", target, "clean, noisy")?;
        let features: Features =
            from_name("features", features, "color-normal, color-normal-albedo, prefiltered-color-normal-albedo")?;
        if pairs.is_empty() {
            return Err(error("no (input, target) data set pairs given"));
        }
        if crop == 0 || frames == 0 {
            return Err(error(format!("crop {crop} and frames {frames} must be at least 1")));
        }
        let opened = py.detach(|| {
            pairs
                .iter()
                .map(|(input, target)| Ok(TrainingPair { pair: open_pair(input, target, kind)?, kind }))
                .collect::<Result<Vec<_>, dataset::DatasetError>>()
        });
        let pairs = Arc::new(opened.map_err(error)?);
        let opened = Self { pairs, features, crop, frames };
        // Refuses data sets too small for the crops, naming them.
        CropPlan::new(&opened.pairs, opened.shape(1, "independent")?, 0).map_err(error)?;
        opened.check_fits(1)?;
        Ok(opened)
    }

    /// The crops of `batches` batches of `batch_size` as `sppkit train` draws
    /// them from `seed`, and whether each batch continues the one before.
    fn plan(&self, batch_size: usize, order: &str, seed: u64, batches: usize) -> PyResult<(Vec<bool>, Vec<Origin>)> {
        let shape = self.shape(batch_size, order)?;
        if batches.saturating_mul(batch_size) > MOST_PLANNED_CROPS {
            return Err(error(format!(
                "{batches} batches of {batch_size} are more than the {MOST_PLANNED_CROPS} crops one data set plans; \
                 use fewer batches per epoch"
            )));
        }
        let mut plan = CropPlan::new(&self.pairs, shape, seed).map_err(error)?;
        let (mut continues, mut origins) = (Vec::with_capacity(batches), Vec::with_capacity(batches * batch_size));
        for _ in 0..batches {
            let batch = plan.next_batch();
            continues.push(batch.continues);
            origins.extend(batch.origins.iter().map(|origin| {
                let Augmentation { quarter_turns, gain } = origin.augmentation;
                (origin.pair, origin.frames.start, origin.row, origin.column, quarter_turns, gain)
            }));
        }
        Ok((continues, origins))
    }

    /// One crop: input `[frames, channels, crop, crop]` and target
    /// `[frames, 3, crop, crop]`, float32.
    fn read<'py>(&self, py: Python<'py>, origin: Origin) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let (pair, first, row, column, quarter_turns, gain) = origin;
        let training = self
            .pairs
            .get(pair)
            .ok_or_else(|| error(format!("pair {pair} of an origin is not one of the {} pairs", self.pairs.len())))?;
        let origin = CropOrigin {
            pair,
            frames: first..first + self.frames,
            row,
            column,
            augmentation: Augmentation { quarter_turns, gain },
        };
        let values = py.detach(|| read_crop(&training.pair, self.features, self.crop, &origin)).map_err(error)?;
        let (n, t) = (self.crop, self.frames);
        let input = values.input.into_pyarray(py).reshape(vec![t, self.features.channels(), n, n])?;
        let target = values.target.into_pyarray(py).reshape(vec![t, 3, n, n])?;
        Ok((input.into_any(), target.into_any()))
    }

    /// The first `count` batches of the stream `sppkit train` trains on for
    /// `seed`, as it lays them out: (input `[frames, batch_size, channels,
    /// crop, crop]`, target `[frames, batch_size, 3, crop, crop]`, whether it
    /// continues the batch before).
    fn batches<'py>(
        &self,
        py: Python<'py>,
        batch_size: usize,
        order: &str,
        seed: u64,
        count: usize,
    ) -> PyResult<Vec<Batch<'py>>> {
        let shape = self.shape(batch_size, order)?;
        self.check_fits(count.saturating_mul(batch_size))?;
        let mut stream = BatchStream::new(self.pairs.clone(), shape, self.features, seed).map_err(error)?;
        let read = py.detach(|| (0..count).map(|_| stream.next_batch()).collect::<Result<Vec<_>, _>>());
        let (n, t) = (self.crop, self.frames);
        read.map_err(error)?
            .into_iter()
            .map(|batch| {
                let input = batch.input.into_pyarray(py).reshape(vec![t, batch_size, batch.channels, n, n])?;
                let target = batch.target.into_pyarray(py).reshape(vec![t, batch_size, 3, n, n])?;
                Ok((input.into_any(), target.into_any(), batch.continues))
            })
            .collect()
    }

    /// Channels of an input crop.
    #[getter]
    fn channels(&self) -> usize {
        self.features.channels()
    }
}

/// The seed of one epoch's batches in a training run seeded by `seed`.
#[pyfunction]
pub fn epoch_seed(seed: u64, epoch: u32) -> u64 {
    dataset::batches::epoch_seed(seed, epoch)
}
