//! sppkit's denoiser: the recurrent denoising autoencoder of Chaitanya et al.
//! (2017), the study's losses, data loading and augmentation, training and
//! inference, in burn. The CPU backend is burn's pure-Rust `flex`; the `cuda`
//! and `wgpu` features run the same code on a GPU.

pub mod config;
pub mod conv;
pub mod data;
pub mod inference;
pub mod loss;
pub mod model;
pub mod model_dir;
pub mod schedule;
pub mod training;

use std::path::{Path, PathBuf};

pub use burn::tensor::Device;

pub use config::TrainConfig;
pub use inference::{SequenceDenoiser, TrainedModel, denoise_dataset, evaluate_model};
pub use loss::Loss;
pub use model::{Denoiser, Features, NetworkConfig, OutputInit};
pub use model_dir::ModelDir;
pub use training::train;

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

/// The backends this build can run on, by the name `--device` takes.
pub fn available_devices() -> Vec<&'static str> {
    let mut names = vec!["cpu"];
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
/// `ndarray`.
pub fn device(name: &str) -> Result<Device, String> {
    match name {
        "cpu" => Ok(Device::flex()),
        #[cfg(feature = "cuda")]
        "cuda" => Ok(Device::cuda(0)),
        #[cfg(feature = "wgpu")]
        "wgpu" => Ok(Device::wgpu(burn::tensor::DeviceKind::default())),
        #[cfg(feature = "ndarray")]
        #[allow(deprecated)] // kept for comparison; flex is the CPU default
        "ndarray" => Ok(Device::ndarray()),
        other => Err(format!(
            "unknown device {other:?}; this build has {} (GPU backends need `--features cuda` or `wgpu`)",
            available_devices().join(", ")
        )),
    }
}
