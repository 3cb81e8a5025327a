//! The recurrent denoising autoencoder of Chaitanya et al. (2017), as the study
//! describes it.
//!
//! Level `i` of the U-net works at 1/2^i of the input resolution. Encoder level 0
//! has two 3x3 convolutions, the others one; each is followed by a recurrent
//! block whose output is both the level's skip connection and what is pooled
//! for the next level. The decoder upsamples (nearest, x2), concatenates the
//! skip of its level and applies two 3x3 convolutions; a linear 3x3
//! convolution maps level 0 to RGB. Leaky ReLU (0.01) follows every other
//! convolution.
//!
//! Frames come in and go out channels-first ([batch, channels, height,
//! width]); inside, the activations and the recurrent state are channels-last
//! ([batch, height, width, channels]), the layout of sppkit's CPU convolution
//! ([`crate::conv`]).

use burn::module::{Module, Param};
use burn::tensor::{Device, FloatDType, Tensor, TensorData};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

pub use dataset::batches::Features;
use dataset::batches::NONLINEAR_EXPONENT;

use crate::conv::{Activation, conv3x3};
use crate::resample::{max_pool_2x2, upsample_2x};

/// The largest factor a refining network may scale the prefiltered radiance
/// by, up or down: 2. L_HDR weighs relative errors, so a wider range let a
/// refinement scale a few bright pixels far off while its tonemapped scores
/// rose (docs/DESIGN.md, "Refining OIDN, measured").
pub const MAX_LOG_REFINEMENT: f32 = std::f32::consts::LN_2;

/// The prediction from the network's `output` for a frame whose network
/// input is `input` (both [batch, channels, height, width]): the output
/// itself, or for a refining network the prefiltered radiance (the first
/// three input channels, undone from radiance^0.2) times exp(output).
pub fn prediction(features: Features, input: &Tensor<4>, output: Tensor<4>) -> Tensor<4> {
    if !features.refines() {
        return output;
    }
    let prefiltered = input.clone().narrow(1, 0, 3).cast(output.dtype()).powf_scalar(1.0 / NONLINEAR_EXPONENT);
    prefiltered * output.clamp(-MAX_LOG_REFINEMENT, MAX_LOG_REFINEMENT).exp()
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    pub features: Features,
    /// Channels of encoder levels 0..n; the decoder mirrors them.
    pub encoder_widths: Vec<usize>,
    pub bottleneck_width: usize,
    /// Convolutions of a recurrent block after the concatenation with its
    /// state: 2 in Chaitanya et al.'s Figure 3, 1 in a literal reading of the
    /// study's Figure 8 caption.
    pub recurrent_convs: usize,
    /// How the linear output layer starts.
    pub output_init: OutputInit,
    /// What the network computes in on the GPU backends.
    #[serde(skip_serializing_if = "Precision::is_f32")]
    pub precision: Precision,
}

/// The floating-point type of the network's computation. The weights and
/// Adam's moments stay f32 either way (master weights): with f16, each
/// convolution casts its weights to f16 as it uses them, activations and the
/// recurrent state are f16, and the output is cast back to f32 for the loss;
/// the gradients flow back through the casts into the f32 weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Precision {
    #[default]
    F32,
    /// The GPU backends only: the CPU backend's convolution is f32.
    F16,
}

impl Precision {
    fn is_f32(&self) -> bool {
        *self == Precision::F32
    }

    /// Whether this precision runs on `device`: f16 needs burn's own
    /// kernels (a GPU backend), not the CPU's convolution.
    pub fn runs_on(self, device: &Device) -> bool {
        self == Precision::F32 || !crate::is_flex(device)
    }

    /// The type frames are cast to on `device`: this precision where it runs
    /// there, else f32 (a model trained in f16 denoises on the CPU in f32,
    /// from the same f32 weights).
    pub fn compute_dtype(self, device: &Device) -> FloatDType {
        match self {
            Precision::F16 if self.runs_on(device) => FloatDType::F16,
            _ => FloatDType::F32,
        }
    }
}

/// The linear output layer's initial weights and bias.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum OutputInit {
    /// He-initialised like every other layer, zero bias (the study's): the
    /// initial outputs spread about 5 around zero, against targets of mean
    /// 0.36 on the quick data.
    He,
    /// Weights at a tenth of He's standard deviation and the bias at the mean
    /// of the training targets (in the domain the network predicts), so that
    /// the first outputs are of the data's scale (measured in docs/DESIGN.md,
    /// "L_HDR below zero").
    #[default]
    TargetMean,
    /// Zero weights and bias: a refining network starts as the identity on
    /// the prefiltered radiance.
    Zero,
}

impl OutputInit {
    fn weight_scale(self) -> f32 {
        match self {
            OutputInit::He => 1.0,
            OutputInit::TargetMean => 0.1,
            OutputInit::Zero => 0.0,
        }
    }
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            features: Features::ColorNormal,
            encoder_widths: vec![32, 43, 57, 76, 101],
            bottleneck_width: 101,
            recurrent_convs: 2,
            output_init: OutputInit::default(),
            precision: Precision::default(),
        }
    }
}

/// Levels past this would halve any image a user has to nothing.
const MAX_ENCODER_LEVELS: usize = 16;
/// Channels per layer past this are far beyond any denoiser (the study's widest
/// is 101), and would overflow the sizes computed from them.
const MAX_WIDTH: usize = 1 << 16;

impl NetworkConfig {
    /// Input sizes must be multiples of this: one 2x2 pooling per level.
    pub fn size_multiple(&self) -> usize {
        1 << self.encoder_widths.len()
    }

    /// Bytes training holds per pixel of each frame of a batch: the floats of
    /// every activation kept for the backward pass (per encoder level, the
    /// block's first convolution, its state, the concatenation and its
    /// convolutions; per decoder level, the upsampled input, the skip
    /// concatenation and two convolutions), at each level's resolution, with
    /// their gradients and burn's workspace. The factor 2.5 bounds the
    /// measured peak: 1.4 GiB for the study's network on 4 x 7 x 128x128 is
    /// 2.1 copies of those floats (`cargo bench -p denoise --bench step`).
    pub fn training_bytes_per_pixel(&self) -> f64 {
        let per_level = (3 + self.recurrent_convs + 3) as f64;
        let levels: f64 =
            self.encoder_widths.iter().enumerate().map(|(l, &w)| per_level * w as f64 / 4f64.powi(l as i32)).sum();
        let bottleneck = 4.0 * self.bottleneck_width as f64 / 4f64.powi(self.encoder_widths.len() as i32);
        4.0 * 2.5 * (levels + bottleneck)
    }

    /// The network's weights and biases, counted layer by layer as
    /// [`Self::init`] builds them (of a validated configuration, whose widths
    /// are bounded).
    pub fn parameter_count(&self) -> u64 {
        let conv =
            |input: usize, output: usize, bias: bool| (9 * input * output + if bias { output } else { 0 }) as u64;
        let widths = &self.encoder_widths;
        let mut count = 0;
        for (level, &width) in widths.iter().enumerate() {
            let input = if level == 0 { self.features.channels() } else { widths[level - 1] };
            // The first convolution, then the recurrent block's input, mix with the input
            // and mix with the state.
            count += conv(input, width, true) + 2 * conv(width, width, true) + conv(width, width, false);
            if level == 0 {
                count += conv(width, width, true);
            }
            if self.recurrent_convs == 2 {
                count += conv(width, width, true);
            }
        }
        count += conv(*widths.last().unwrap_or(&0), self.bottleneck_width, true);
        for (level, &width) in widths.iter().enumerate() {
            let below = widths.get(level + 1).copied().unwrap_or(self.bottleneck_width);
            count += conv(below, width, true) + conv(width, width, false) + conv(width, width, true);
        }
        count + conv(widths.first().copied().unwrap_or(0), 3, true)
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.features.refines() != (self.output_init == OutputInit::Zero) {
            return Err(
                "network.features = \"prefiltered-color-normal-albedo\" and network.output_init = \"zero\" go \
                 together: a refining network starts as the identity on the prefiltered radiance, and only it"
                    .into(),
            );
        }
        if self.encoder_widths.len() > MAX_ENCODER_LEVELS {
            return Err(format!(
                "network.encoder_widths has {} levels; at most {MAX_ENCODER_LEVELS} (each halves the image)",
                self.encoder_widths.len()
            ));
        }
        let mut widths = self.encoder_widths.iter().chain([&self.bottleneck_width]);
        if let Some(width) = widths.find(|&&width| width > MAX_WIDTH) {
            return Err(format!("network width {width} is more than the {MAX_WIDTH} channels sppkit builds"));
        }
        if self.encoder_widths.is_empty() || self.encoder_widths.contains(&0) || self.bottleneck_width == 0 {
            return Err(format!(
                "network widths must be non-empty and positive: encoder {:?}, bottleneck {}",
                self.encoder_widths, self.bottleneck_width
            ));
        }
        if !(1..=2).contains(&self.recurrent_convs) {
            return Err(format!("network.recurrent_convs must be 1 or 2, got {}", self.recurrent_convs));
        }
        Ok(())
    }

    /// A network with He-initialised weights drawn from `seed` (zero biases;
    /// the output layer's weights as `output_init` says, its bias set by
    /// [`Denoiser::with_output_bias`]), independent of the backend's own
    /// random generator.
    pub fn init(&self, seed: u64, device: &Device) -> Denoiser {
        let mut init = HeInit { rng: StdRng::seed_from_u64(seed), device: device.clone() };
        let widths = &self.encoder_widths;
        let mut encoder = Vec::with_capacity(widths.len());
        for (level, &width) in widths.iter().enumerate() {
            let input = if level == 0 { self.features.channels() } else { widths[level - 1] };
            let mut convs = vec![init.conv(input, width, true)];
            if level == 0 {
                convs.push(init.conv(width, width, true));
            }
            let recurrent = RecurrentBlock {
                input: init.conv(width, width, true),
                mix_input: init.conv_split(width, 2 * width, width, true),
                mix_hidden: init.conv_split(width, 2 * width, width, false),
                after_mix: (self.recurrent_convs == 2).then(|| init.conv(width, width, true)),
            };
            encoder.push(EncoderLevel { convs, recurrent });
        }
        let deepest = *widths.last().expect("validated non-empty");
        let bottleneck = init.conv(deepest, self.bottleneck_width, true);
        let mut decoder = Vec::with_capacity(widths.len());
        for level in (0..widths.len()).rev() {
            let below = if level + 1 == widths.len() { self.bottleneck_width } else { widths[level + 1] };
            let width = widths[level];
            decoder.push(DecoderLevel {
                mix_upsampled: init.conv_split(below, below + width, width, true),
                mix_skip: init.conv_split(width, below + width, width, false),
                conv: init.conv(width, width, true),
            });
        }
        let output = init.conv_scaled(widths[0], widths[0], 3, true, self.output_init.weight_scale());
        Denoiser { encoder, bottleneck, decoder, output }
    }
}

struct HeInit {
    rng: StdRng,
    device: Device,
}

impl HeInit {
    fn conv(&mut self, input: usize, output: usize, bias: bool) -> Conv3x3 {
        self.conv_split(input, input, output, bias)
    }

    /// A convolution over `input` channels that is one part of a convolution
    /// over `fan_in_channels` (a concatenation computed as a sum of
    /// convolutions): its weights are scaled for the whole fan-in.
    fn conv_split(&mut self, input: usize, fan_in_channels: usize, output: usize, bias: bool) -> Conv3x3 {
        self.conv_scaled(input, fan_in_channels, output, bias, 1.0)
    }

    /// [`Self::conv_split`] with the standard deviation multiplied by `scale`.
    fn conv_scaled(&mut self, input: usize, fan_in_channels: usize, output: usize, bias: bool, scale: f32) -> Conv3x3 {
        let std = (2.0 / (fan_in_channels * 9) as f64).sqrt() as f32 * scale;
        let normal = Normal::new(0.0f32, std).expect("positive standard deviation");
        let shape = [output, input, 3, 3];
        let values: Vec<f32> = (0..shape.iter().product()).map(|_| normal.sample(&mut self.rng)).collect();
        Conv3x3 {
            weight: Param::from_tensor(Tensor::from_data(TensorData::new(values, shape), &self.device)),
            bias: bias.then(|| Param::from_tensor(Tensor::zeros([output], &self.device))),
        }
    }
}

/// A 3x3 convolution with zero padding 1, through [`conv3x3`].
#[derive(Module, Debug)]
pub struct Conv3x3 {
    /// [output channels, input channels, 3, 3]
    weight: Param<Tensor<4>>,
    bias: Option<Param<Tensor<1>>>,
}

impl Conv3x3 {
    /// activation(this convolution of x + the convolution `other` of its
    /// input, if any), channels-last, in the input's floating-point type (see
    /// [`Precision`]): `other` is the part of a convolution over a
    /// concatenation that sees the concatenation's other part, without a bias
    /// of its own.
    fn forward(&self, x: Tensor<4>, other: Option<(&Conv3x3, Tensor<4>)>, activation: Activation) -> Tensor<4> {
        let dtype = x.dtype();
        let bias = self.bias.as_ref().expect("the first part of a convolution holds its bias").val().cast(dtype);
        let mut parts = vec![(x, self.weight.val().cast(dtype))];
        parts.extend(other.map(|(conv, input)| (input, conv.weight.val().cast(dtype))));
        conv3x3(parts, bias, activation)
    }
}

/// a1 = conv(x); a2 = conv(concat(a1, h)); h' = conv(a2) (Chaitanya et al.,
/// Figure 3; without the last convolution h' = a2); the output is h'. The
/// convolution over the concatenation is computed in two parts, mix_input over
/// a1 and mix_hidden over h, which skips the hidden half entirely at a
/// sequence's first frame, where h = 0.
#[derive(Module, Debug)]
pub struct RecurrentBlock {
    input: Conv3x3,
    mix_input: Conv3x3,
    mix_hidden: Conv3x3,
    after_mix: Option<Conv3x3>,
}

impl RecurrentBlock {
    fn forward(&self, x: Tensor<4>, hidden: Option<Tensor<4>>) -> Tensor<4> {
        let a1 = self.input.forward(x, None, Activation::LeakyRelu);
        let mixed = self.mix_input.forward(a1, hidden.map(|h| (&self.mix_hidden, h)), Activation::LeakyRelu);
        match &self.after_mix {
            Some(conv) => conv.forward(mixed, None, Activation::LeakyRelu),
            None => mixed,
        }
    }
}

#[derive(Module, Debug)]
pub struct EncoderLevel {
    convs: Vec<Conv3x3>,
    recurrent: RecurrentBlock,
}

/// conv(concat(upsampled, skip)) computed in two parts, then a second
/// convolution.
#[derive(Module, Debug)]
pub struct DecoderLevel {
    mix_upsampled: Conv3x3,
    mix_skip: Conv3x3,
    conv: Conv3x3,
}

#[derive(Module, Debug)]
pub struct Denoiser {
    encoder: Vec<EncoderLevel>,
    bottleneck: Conv3x3,
    /// Deepest level first.
    decoder: Vec<DecoderLevel>,
    output: Conv3x3,
}

/// One tensor of the network's weights: its name, shape and values (row-major).
pub struct NamedTensor {
    pub name: String,
    pub shape: Vec<usize>,
    pub values: Vec<f32>,
}

impl Conv3x3 {
    /// `{prefix}.weight` and `{prefix}.bias`; a convolution computed here as a
    /// sum of convolutions over the parts of a concatenation is one there,
    /// its parts' weights joined along the input channels (the first part
    /// holds the bias).
    fn named(prefix: &str, parts: &[&Conv3x3]) -> Vec<NamedTensor> {
        let weight = Tensor::cat(parts.iter().map(|conv| conv.weight.val()).collect(), 1);
        let mut tensors = vec![named_tensor(format!("{prefix}.weight"), weight)];
        if let Some(bias) = &parts[0].bias {
            tensors.push(named_tensor(format!("{prefix}.bias"), bias.val()));
        }
        tensors
    }
}

fn named_tensor<const D: usize>(name: String, tensor: Tensor<D>) -> NamedTensor {
    let shape = tensor.dims().to_vec();
    let values = tensor.into_data().convert::<f32>().try_to_vec::<f32>().expect("weights are f32 once converted");
    NamedTensor { name, shape, values }
}

impl Denoiser {
    /// The weights under the names and shapes of the PyTorch reference
    /// network, `sppkit.torch.Denoiser` (`nn.Conv2d` layers in
    /// `enc.L.I`, `rec.L.{input,mix,after}`, `bottleneck`, `dec.K.{0,1}` with
    /// K = 0 the deepest level, and `out`).
    pub fn pytorch_state(&self) -> Vec<NamedTensor> {
        let mut tensors = Vec::new();
        for (level, encoder) in self.encoder.iter().enumerate() {
            for (index, conv) in encoder.convs.iter().enumerate() {
                tensors.extend(Conv3x3::named(&format!("enc.{level}.{index}"), &[conv]));
            }
            let recurrent = &encoder.recurrent;
            tensors.extend(Conv3x3::named(&format!("rec.{level}.input"), &[&recurrent.input]));
            tensors.extend(Conv3x3::named(&format!("rec.{level}.mix"), &[&recurrent.mix_input, &recurrent.mix_hidden]));
            if let Some(after) = &recurrent.after_mix {
                tensors.extend(Conv3x3::named(&format!("rec.{level}.after"), &[after]));
            }
        }
        tensors.extend(Conv3x3::named("bottleneck", &[&self.bottleneck]));
        for (index, decoder) in self.decoder.iter().enumerate() {
            tensors.extend(Conv3x3::named(&format!("dec.{index}.0"), &[&decoder.mix_upsampled, &decoder.mix_skip]));
            tensors.extend(Conv3x3::named(&format!("dec.{index}.1"), &[&decoder.conv]));
        }
        tensors.extend(Conv3x3::named("out", &[&self.output]));
        tensors
    }
}

/// The recurrent blocks' outputs of the previous frame, one per level
/// (channels-last).
pub type Hidden = Vec<Tensor<4>>;

impl Denoiser {
    /// The same network with the output layer's bias set to `bias` (RGB).
    pub fn with_output_bias(mut self, bias: [f32; 3]) -> Self {
        let device = self.output.weight.val().device();
        self.output.bias = Some(Param::from_tensor(Tensor::from_data(TensorData::new(bias.to_vec(), [3]), &device)));
        self
    }

    /// One frame, [batch, channels, height, width] with height and width
    /// multiples of [`NetworkConfig::size_multiple`]; returns the RGB output
    /// and the hidden state for the next frame.
    pub fn forward_frame(&self, input: Tensor<4>, hidden: Option<Hidden>) -> (Tensor<4>, Hidden) {
        let mut previous = hidden.map(|h| h.into_iter());
        let mut skips = Vec::with_capacity(self.encoder.len());
        let mut x = input.permute([0, 2, 3, 1]);
        for level in &self.encoder {
            for conv in &level.convs {
                x = conv.forward(x, None, Activation::LeakyRelu);
            }
            let state = previous.as_mut().and_then(|h| h.next());
            let skip = level.recurrent.forward(x, state);
            x = max_pool_2x2(skip.clone());
            skips.push(skip);
        }
        x = self.bottleneck.forward(x, None, Activation::LeakyRelu);
        for (level, skip) in self.decoder.iter().zip(skips.iter().rev()) {
            let mixed = level.mix_upsampled.forward(
                upsample_2x(x),
                Some((&level.mix_skip, skip.clone())),
                Activation::LeakyRelu,
            );
            x = level.conv.forward(mixed, None, Activation::LeakyRelu);
        }
        (self.output.forward(x, None, Activation::Linear).permute([0, 3, 1, 2]), skips)
    }

    /// A sequence of frames from the hidden state `hidden` (zero if `None`);
    /// returns the outputs and the hidden state after the last frame.
    pub fn forward_sequence(&self, frames: Vec<Tensor<4>>, hidden: Option<Hidden>) -> (Vec<Tensor<4>>, Option<Hidden>) {
        let mut hidden = hidden;
        let outputs = frames
            .into_iter()
            .map(|frame| {
                let (output, next) = self.forward_frame(frame, hidden.take());
                hidden = Some(next);
                output
            })
            .collect();
        (outputs, hidden)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_parameter_count_is_that_of_the_network_built() {
        let device = Device::flex();
        let study = NetworkConfig::default();
        let variants = [
            study.clone(),
            NetworkConfig { recurrent_convs: 1, features: Features::ColorNormalAlbedo, ..study.clone() },
            NetworkConfig { encoder_widths: vec![5, 7], bottleneck_width: 3, ..study },
        ];
        for config in variants {
            let built = config.init(1, &device).num_params() as u64;
            assert_eq!(config.parameter_count(), built, "{config:?}");
        }
    }
}
