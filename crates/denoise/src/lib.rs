//! sppkit's denoiser: the recurrent denoising autoencoder of Chaitanya et al.
//! (2017), the study's losses, data loading and augmentation, training and
//! inference, in burn. The CPU backend is burn's pure-Rust `flex`; the `cuda`
//! and `wgpu` features run the same code on a GPU.

pub mod config;
pub mod conv;
pub mod export;
pub mod inference;
pub mod loss;
pub mod model;
pub mod model_dir;
pub mod resample;
pub mod schedule;
pub mod training;

use std::path::{Path, PathBuf};

pub use burn::tensor::Device;

pub use config::TrainConfig;
pub use inference::{SequenceDenoiser, TrainedModel, denoise_dataset, evaluate_model};
pub use loss::Loss;
pub use model::{Denoiser, Features, NetworkConfig, OutputInit, Precision};
pub use model_dir::ModelDir;
pub use training::{TrainSummary, train};

#[derive(Debug, thiserror::Error)]
pub enum DenoiseError {
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
    #[error("{}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    #[error(transparent)]
    Dataset(#[from] dataset::DatasetError),
    #[error(transparent)]
    Eval(#[from] eval::EvalError),
    #[error(transparent)]
    Frame(#[from] frames::FrameError),
    #[error(transparent)]
    Files(#[from] files::Error),
}

impl DenoiseError {
    pub fn io(path: &Path, error: std::io::Error) -> Self {
        Self::Io { path: path.to_path_buf(), error }
    }
}

/// Whether `device` is burn's CPU backend, flex (where sppkit runs its own
/// convolution, in f32).
pub(crate) fn is_flex(device: &Device) -> bool {
    matches!(device.clone().inner().as_dispatch(), burn::backend::DispatchDevice::Flex(_))
}

/// The backends this build can run on, by the name `--device` takes, with
/// `auto` first.
pub fn available_devices() -> Vec<&'static str> {
    let mut names = vec!["auto", "cpu"];
    if cfg!(feature = "cuda") {
        names.push("cuda");
    }
    if cfg!(feature = "wgpu") {
        names.push("wgpu");
    }
    if cfg!(feature = "ndarray") {
        names.push("ndarray");
    }
    names
}

/// A device by name: `cpu` (burn's flex backend), and where built with their
/// features `cuda` (the first CUDA GPU), `wgpu` (the default GPU adapter) and
/// `ndarray`; `auto` is the first of cuda, wgpu and the CPU that this build
/// has and that finds a device. Returns the backend's name with it.
pub fn device(name: &str) -> Result<(&'static str, Device), String> {
    match name {
        "auto" => Ok(auto_device()),
        "cpu" => Ok(("cpu", Device::flex())),
        #[cfg(feature = "cuda")]
        "cuda" => Ok(("cuda", Device::cuda(0))),
        #[cfg(feature = "wgpu")]
        "wgpu" => Ok(("wgpu", Device::wgpu(burn::tensor::DeviceKind::default()))),
        #[cfg(feature = "ndarray")]
        #[allow(deprecated)] // kept for comparison; flex is the CPU default
        "ndarray" => Ok(("ndarray", Device::ndarray())),
        other => Err(format!(
            "unknown device {other:?}; this build has {} (GPU backends need `--features cuda` or `wgpu`)",
            available_devices().join(", ")
        )),
    }
}

/// Makes a device of one backend.
type MakeDevice = fn() -> Device;

/// The GPU backends of this build, in the order `auto` tries them.
const GPU_BACKENDS: &[(&str, MakeDevice)] = &[
    #[cfg(feature = "cuda")]
    ("cuda", || Device::cuda(0)),
    #[cfg(feature = "wgpu")]
    ("wgpu", || Device::wgpu(burn::tensor::DeviceKind::default())),
];

fn auto_device() -> (&'static str, Device) {
    GPU_BACKENDS
        .iter()
        .find_map(|&(name, make)| device_that_runs(make).map(|device| (name, device)))
        .unwrap_or(("cpu", Device::flex()))
}

/// The name of the thread on which `auto` tries each GPU backend. burn's GPU
/// backends panic where no adapter or driver is found; the probe's thread
/// ends there and the next backend is tried. A program that keeps such
/// panics off its terminal recognises them by this name (the command line's
/// panic hook does), so that this crate never touches the process's hook.
pub const DEVICE_PROBE_THREAD: &str = "sppkit-device-probe";

/// The device, if a first operation on it runs.
fn device_that_runs(make: MakeDevice) -> Option<Device> {
    let probe = std::thread::Builder::new().name(DEVICE_PROBE_THREAD.into()).spawn(move || {
        let device = make();
        let probe = burn::tensor::Tensor::<1>::from_data([1.0f32, 2.0], &device);
        (probe.sum().into_scalar::<f32>() == 3.0).then_some(device)
    });
    probe.ok()?.join().ok().flatten()
}

#[cfg(test)]
mod tests {
    #[test]
    fn auto_finds_a_device_and_an_unknown_name_lists_the_known_ones() {
        let (name, _) = super::device("auto").unwrap();
        eprintln!("auto chose {name}");
        if !cfg!(any(feature = "cuda", feature = "wgpu")) {
            assert_eq!(name, "cpu", "a build without GPU backends has only the CPU");
        }
        let message = super::device("tpu").unwrap_err();
        assert!(message.contains("auto, cpu"), "{message}");
    }

    /// A backend that panics where it finds no device is passed over, and the
    /// panic stays on the probe's thread.
    #[test]
    fn a_backend_that_panics_is_passed_over() {
        assert!(super::device_that_runs(|| panic!("no adapter found")).is_none());
        assert!(super::device_that_runs(super::Device::flex).is_some());
    }
}
