//! Training losses over a sequence of network outputs and targets, each frame
//! [batch, 3, height, width].

use burn::tensor::Tensor;
use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;
use serde::{Deserialize, Serialize};

pub use dataset::batches::NONLINEAR_EXPONENT;

/// Denominator offset of L_HDR.
pub const HDR_EPSILON: f32 = 0.01;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Loss {
    L1,
    L2,
    /// L_HDR, (x - y)^2 / (|x| + 0.01)^2, no gradient through the
    /// denominator: the study's formula wherever the output is a radiance
    /// (x >= 0), and bounded below by 0.01^2 where it is not. The default.
    Hdr,
    /// L_HDR with the denominator (max(x, 0) + 0.01)^2: every negative output
    /// divides by 1e-4 (sppkit's reading before it measured the effect; see
    /// docs/DESIGN.md, "L_HDR below zero").
    HdrClamped,
    /// The study's formula taken literally, (x + 0.01)^2: the denominator
    /// vanishes at x = -0.01 and grows again below it.
    HdrLiteral,
    /// L1 against targets raised to 0.2: the network predicts radiance^0.2.
    L1Nonlinear,
    /// Chaitanya et al.'s loss: 0.8 spatial L1 + 0.1 HFEN (L1 of
    /// Laplacian-of-Gaussian filtered images) + 0.1 temporal L1 of frame
    /// differences, frames weighted toward the end of the sequence.
    Chaitanya,
}

impl Loss {
    /// Whether the network's output is radiance^0.2 rather than radiance.
    pub fn predicts_nonlinear(self) -> bool {
        self == Loss::L1Nonlinear
    }

    /// The loss of a whole sequence, a scalar tensor. Per-frame losses are
    /// averaged over frames with equal weight, except for [`Loss::Chaitanya`].
    pub fn sequence(self, outputs: &[Tensor<4>], targets: &[Tensor<4>]) -> Tensor<1> {
        assert_eq!(outputs.len(), targets.len(), "one target per output frame");
        assert!(!outputs.is_empty(), "a sequence has at least one frame");
        match self {
            Loss::Chaitanya => chaitanya(outputs, targets),
            _ => {
                let frames = outputs.len() as f32;
                let per_frame = outputs.iter().zip(targets).map(|(x, y)| self.frame(x.clone(), y.clone()));
                per_frame.reduce(|a, b| a + b).expect("non-empty").div_scalar(frames)
            }
        }
    }

    fn frame(self, x: Tensor<4>, y: Tensor<4>) -> Tensor<1> {
        match self {
            Loss::L1 => l1(x, y),
            Loss::L2 => (x - y).powi_scalar(2).mean(),
            Loss::Hdr => hdr(x, y, HdrDenominator::Absolute),
            Loss::HdrClamped => hdr(x, y, HdrDenominator::ClampedAtZero),
            Loss::HdrLiteral => hdr(x, y, HdrDenominator::Literal),
            Loss::L1Nonlinear => l1(x, y.clamp_min(0.0).powf_scalar(NONLINEAR_EXPONENT)),
            Loss::Chaitanya => unreachable!("handled over the whole sequence"),
        }
    }
}

fn l1(x: Tensor<4>, y: Tensor<4>) -> Tensor<1> {
    (x - y).abs().mean()
}

/// How L_HDR's denominator treats the output x, which the study's formula
/// (x + 0.01)^2 assumes is a radiance, for outputs below zero.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HdrDenominator {
    /// |x| + 0.01.
    Absolute,
    /// max(x, 0) + 0.01.
    ClampedAtZero,
    /// x + 0.01.
    Literal,
}

/// L_HDR with the denominator detached (the study: "the gradient of the
/// denominator is considered to be zero", which is what makes its minimiser
/// the expected target).
pub fn hdr(x: Tensor<4>, y: Tensor<4>, denominator: HdrDenominator) -> Tensor<1> {
    let detached = x.clone().detach();
    let base = match denominator {
        HdrDenominator::Absolute => detached.abs(),
        HdrDenominator::ClampedAtZero => detached.clamp_min(0.0),
        HdrDenominator::Literal => detached,
    };
    let denominator = (base + HDR_EPSILON).powi_scalar(2);
    ((x - y).powi_scalar(2) / denominator).mean()
}

/// Chaitanya et al.'s temporal weights for 7 frames: a Gaussian rising toward
/// the last frame; other lengths sample the same curve.
fn temporal_weight(frame: usize, frames: usize) -> f32 {
    let distance = (frames - 1 - frame) as f32;
    (-(distance * distance) / (2.0 * 2.0 * 2.0)).exp()
}

fn chaitanya(outputs: &[Tensor<4>], targets: &[Tensor<4>]) -> Tensor<1> {
    const SPATIAL: f32 = 0.8;
    const GRADIENT: f32 = 0.1;
    const TEMPORAL: f32 = 0.1;
    let frames = outputs.len();
    let total_weight: f32 = (0..frames).map(|t| temporal_weight(t, frames)).sum();
    let mut loss: Option<Tensor<1>> = None;
    for t in 0..frames {
        let (x, y) = (outputs[t].clone(), targets[t].clone());
        let mut frame_loss = l1(x.clone(), y.clone()).mul_scalar(SPATIAL)
            + l1(laplacian_of_gaussian(x.clone()), laplacian_of_gaussian(y.clone())).mul_scalar(GRADIENT);
        if t > 0 {
            let dx = x - outputs[t - 1].clone();
            let dy = y - targets[t - 1].clone();
            frame_loss = frame_loss + l1(dx, dy).mul_scalar(TEMPORAL);
        }
        let weighted = frame_loss.mul_scalar(temporal_weight(t, frames) / total_weight);
        loss = Some(match loss {
            Some(sum) => sum + weighted,
            None => weighted,
        });
    }
    loss.expect("non-empty")
}

/// The 5x5 Laplacian-of-Gaussian kernel of HFEN (sigma 1.5), zero-sum,
/// applied to each channel separately, without padding (a padded border would
/// see edges that are not in the image).
fn laplacian_of_gaussian(image: Tensor<4>) -> Tensor<4> {
    const SIGMA: f32 = 1.5;
    let [_, channels, _, _] = image.dims();
    let mut kernel = [0f32; 25];
    for (i, value) in kernel.iter_mut().enumerate() {
        let (dx, dy) = ((i % 5) as f32 - 2.0, (i / 5) as f32 - 2.0);
        let r2 = dx * dx + dy * dy;
        *value = (r2 - 2.0 * SIGMA * SIGMA) / SIGMA.powi(4) * (-r2 / (2.0 * SIGMA * SIGMA)).exp();
    }
    let mean = kernel.iter().sum::<f32>() / 25.0;
    let weights: Vec<f32> = (0..channels).flat_map(|_| kernel.map(|v| v - mean)).collect();
    let device = image.device();
    let weight = Tensor::<4>::from_data(burn::tensor::TensorData::new(weights, [channels, 1, 5, 5]), &device);
    conv2d(image, weight, None, ConvOptions::new([1, 1], [0, 0], [1, 1], channels))
}
