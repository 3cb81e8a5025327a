//! `sppkit export`: a trained model's weights in safetensors, under the names
//! and shapes of the PyTorch reference network (`sppkit.torch.Denoiser` of the Python package),
//! with what a user of another framework needs to run it in the metadata.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};

use crate::DenoiseError;
use crate::inference::TrainedModel;
use crate::loss::NONLINEAR_EXPONENT;
use crate::model::MAX_LOG_REFINEMENT;

/// Writes the model's latest checkpoint to `out` (atomically); returns the
/// number of tensors written.
pub fn export_safetensors(model: &TrainedModel, out: &Path) -> Result<usize, DenoiseError> {
    let tensors = model.network.pytorch_state();
    let bytes: Vec<Vec<u8>> = tensors.iter().map(|t| t.values.iter().flat_map(|v| v.to_le_bytes()).collect()).collect();
    let views = tensors
        .iter()
        .zip(&bytes)
        .map(|(tensor, data)| {
            let view = TensorView::new(Dtype::F32, tensor.shape.clone(), data).map_err(|err| {
                DenoiseError::Invalid { path: model.dir.clone(), message: format!("tensor {}: {err}", tensor.name) }
            })?;
            Ok((tensor.name.clone(), view))
        })
        .collect::<Result<Vec<_>, DenoiseError>>()?;
    let network = &model.config.network;
    let metadata = HashMap::from([
        ("format".to_string(), "sppkit denoiser".to_string()),
        ("source".to_string(), format!("{} (epoch {})", model.dir.display(), model.epoch)),
        ("network".to_string(), serde_json::to_string(network).expect("a network configuration serialises")),
        ("input_channels".to_string(), network.features.channels().to_string()),
        // What the network sees and predicts: sppkit.torch applies it.
        ("input_color_exponent".to_string(), NONLINEAR_EXPONENT.to_string()),
        ("max_log_refinement".to_string(), MAX_LOG_REFINEMENT.to_string()),
        ("predicts_nonlinear".to_string(), model.config.loss.predicts_nonlinear().to_string()),
        ("size_multiple".to_string(), network.size_multiple().to_string()),
    ]);
    let serialized = safetensors::serialize(views, Some(metadata))
        .map_err(|err| DenoiseError::Invalid { path: out.to_path_buf(), message: err.to_string() })?;
    files::write(out, &serialized)?;
    Ok(tensors.len())
}
