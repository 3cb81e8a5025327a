//! The network's 3x3 convolutions (stride 1, zero padding 1) over
//! channels-last activations ([batch, height, width, channels]), each fused
//! with its bias, its activation and, for a convolution over a concatenation,
//! the sum over the concatenation's parts; on the flex CPU backend through
//! sppkit's own kernels ([`kernels`]), by burn's backend-extension API with a
//! hand-written backward.
//!
//! burn 0.22's flex convolution copies its input into an im2col matrix with
//! scalar loops and computes the weight gradient as a convolution with the
//! output gradient as its kernel; an earlier sppkit convolution used three
//! `gemm` products per convolution over a padded copy of its input, and spent
//! a fifth of a training step packing matrices and another fifth converting
//! layouts, zeroing buffers and applying biases and activations as separate
//! tensor operations (bench/README.md). Here the activations stay
//! channels-last from layer to layer, and one pass computes a layer's output.
//!
//! Other backends (cuda, wgpu) use burn's `conv2d`, between permutations to
//! and from its channels-first layout.

pub mod kernels;

use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{DType, Tensor, TensorData};
use burn_flex::FlexTensor;
use rayon::prelude::*;

use kernels::{Image, PackedWeights, Part};

/// What follows a convolution.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Activation {
    /// max(v, 0.01 v), the study's.
    LeakyRelu,
    /// None (the network's output layer).
    Linear,
}

impl Activation {
    /// The activation's slope below zero: it is v for v > 0 and this times v
    /// otherwise.
    fn negative_slope(self) -> f32 {
        match self {
            Activation::LeakyRelu => 0.01,
            Activation::Linear => 1.0,
        }
    }
}

/// activation(sum over parts of conv3x3(x, weight) + bias): each part an
/// input x [B, H, W, C_k] (channels last) and its weights [C_out, C_k, 3, 3];
/// the output is [B, H, W, C_out]. Two parts are a convolution over the
/// concatenation of their inputs along the channels, without the
/// concatenation.
pub fn conv3x3(parts: Vec<(Tensor<4>, Tensor<4>)>, bias: Tensor<1>, activation: Activation) -> Tensor<4> {
    let slope = activation.negative_slope();
    if crate::is_flex(&bias.device()) {
        let mut parts = parts.into_iter().map(|(x, weight)| (x.into_dispatch(), weight.into_dispatch()));
        let bias = bias.into_dispatch();
        let output = match (parts.next(), parts.next(), parts.next()) {
            (Some((x, weight)), None, None) => <Dispatch as Conv3x3Backend>::conv3x3(x, weight, bias, slope),
            (Some((x, weight)), Some((second_x, second_weight)), None) => {
                <Dispatch as Conv3x3Backend>::conv3x3_sum(x, weight, second_x, second_weight, bias, slope)
            }
            _ => panic!("a convolution over one or two parts"),
        };
        return Tensor::from_dispatch(output);
    }
    let options = ConvOptions::new([1, 1], [1, 1], [1, 1], 1);
    let channels = bias.dims()[0];
    let sum = parts
        .into_iter()
        .map(|(x, weight)| burn::tensor::module::conv2d(x.permute([0, 3, 1, 2]), weight, None, options.clone()))
        .reduce(|a, b| a + b)
        .expect("a convolution has at least one part");
    let y = sum + bias.reshape([1, channels, 1, 1]);
    let y = match activation {
        Activation::LeakyRelu => burn::tensor::activation::leaky_relu(y, f64::from(slope)),
        Activation::Linear => y,
    };
    y.permute([0, 2, 3, 1])
}

#[backend_extension(Flex, Autodiff)]
pub trait Conv3x3Backend: Backend {
    /// One part.
    fn conv3x3(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        negative_slope: f32,
    ) -> FloatTensor<Self>;

    /// Two parts.
    fn conv3x3_sum(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        second_x: FloatTensor<Self>,
        second_weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        negative_slope: f32,
    ) -> FloatTensor<Self>;
}

/// The f32 values of a flex tensor in row-major order, copied only if it is
/// not laid out contiguously. The network runs in f32 on flex
/// ([`crate::model::Precision::runs_on`]).
fn flex_values(tensor: &FlexTensor) -> std::borrow::Cow<'_, [f32]> {
    assert_eq!(tensor.dtype(), DType::F32, "the flex convolution runs in f32");
    match tensor.as_slice::<f32>() {
        Some(values) => std::borrow::Cow::Borrowed(values),
        None => std::borrow::Cow::Owned(
            tensor.to_contiguous().as_slice::<f32>().expect("contiguous f32 after the copy").to_vec(),
        ),
    }
}

fn dims4(tensor: &FlexTensor) -> [usize; 4] {
    let shape = tensor.shape();
    [shape[0], shape[1], shape[2], shape[3]]
}

fn flex_tensor(values: Vec<f32>, shape: Vec<usize>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape))
}

/// One part of a convolution, as flex tensors: an input and its weights.
struct FlexPart<'a> {
    x: &'a FlexTensor,
    weight: &'a FlexTensor,
}

/// The forward pass over any number of parts.
fn flex_forward(parts: &[FlexPart], bias: &FlexTensor, slope: f32) -> FlexTensor {
    let bias = flex_values(bias);
    let values: Vec<_> = parts.iter().map(|part| (flex_values(part.x), flex_values(part.weight))).collect();
    let weights: Vec<_> = parts
        .iter()
        .zip(&values)
        .map(|(part, (_, weight))| {
            let [out_channels, in_channels, _, _] = dims4(part.weight);
            PackedWeights::new(weight, out_channels, in_channels)
        })
        .collect();
    let kernel_parts: Vec<_> = parts
        .iter()
        .zip(&values)
        .zip(&weights)
        .map(|((part, (x, _)), weights)| Part { image: Image::new(x, dims4(part.x)), weights })
        .collect();
    let [batch, height, width, _] = dims4(parts[0].x);
    flex_tensor(kernels::forward(&kernel_parts, &bias, slope), vec![batch, height, width, bias.len()])
}

impl Conv3x3Backend for Flex {
    fn conv3x3(x: FlexTensor, weight: FlexTensor, bias: FlexTensor, negative_slope: f32) -> FlexTensor {
        flex_forward(&[FlexPart { x: &x, weight: &weight }], &bias, negative_slope)
    }

    fn conv3x3_sum(
        x: FlexTensor,
        weight: FlexTensor,
        second_x: FlexTensor,
        second_weight: FlexTensor,
        bias: FlexTensor,
        negative_slope: f32,
    ) -> FlexTensor {
        let parts = [FlexPart { x: &x, weight: &weight }, FlexPart { x: &second_x, weight: &second_weight }];
        flex_forward(&parts, &bias, negative_slope)
    }
}

/// The gradient before the activation, from the output y and its gradient:
/// the activation's slope is 1 where y > 0 and `slope` elsewhere (y and the
/// value before the activation have the same sign).
fn before_activation(y: &FlexTensor, output_grad: FlexTensor, slope: f32) -> FlexTensor {
    if slope == 1.0 {
        return output_grad;
    }
    let (y, grad) = (flex_values(y), flex_values(&output_grad));
    let mut before = Vec::with_capacity(grad.len());
    before.par_extend(grad.par_iter().zip(y.par_iter()).map(|(&g, &v)| if v > 0.0 { g } else { slope * g }));
    flex_tensor(before, output_grad.shape().to_vec())
}

/// Pixels per part of [`bias_grad`]'s sum: a fixed split, so that the sums
/// are the same for any number of threads.
const BIAS_GRAD_PIXELS: usize = 4096;

/// d loss / d bias: the gradient before the activation summed over pixels.
fn bias_grad(grad: &[f32], channels: usize) -> Vec<f32> {
    let parts: Vec<Vec<f32>> = grad
        .par_chunks(BIAS_GRAD_PIXELS * channels)
        .map(|part| {
            let mut sums = vec![0.0f32; channels];
            for pixel in part.chunks(channels) {
                for (sum, value) in sums.iter_mut().zip(pixel) {
                    *sum += value;
                }
            }
            sums
        })
        .collect();
    let mut total = vec![0.0f32; channels];
    for part in parts {
        for (sum, value) in total.iter_mut().zip(part) {
            *sum += value;
        }
    }
    total
}

/// One part of a convolution in the backward pass, and the nodes of its
/// input and weights where they want gradients.
struct PartNodes<'a> {
    x: &'a FlexTensor,
    weight: &'a FlexTensor,
    x_node: Option<NodeId>,
    weight_node: Option<NodeId>,
}

/// Registers the gradients of a convolution's parts and bias from the
/// gradient of its output y.
fn register_grads(
    grads: &mut Gradients,
    (y, output_grad, slope): (&FlexTensor, FlexTensor, f32),
    bias_node: Option<NodeId>,
    parts: &[PartNodes],
) {
    let grad = before_activation(y, output_grad, slope);
    let (grad_dims, grad) = (dims4(&grad), flex_values(&grad));
    let [batch, height, width, out_channels] = grad_dims;
    if let Some(node) = bias_node {
        grads.register::<Flex>(node, flex_tensor(bias_grad(&grad, out_channels), vec![out_channels]));
    }
    for part in parts {
        let in_channels = dims4(part.weight)[1];
        if let Some(node) = part.weight_node {
            let x = flex_values(part.x);
            let weight_grad = kernels::weight_grad(Image::new(&x, dims4(part.x)), &grad, out_channels);
            grads.register::<Flex>(node, flex_tensor(weight_grad, vec![out_channels, in_channels, 3, 3]));
        }
        if let Some(node) = part.x_node {
            let adjoint = PackedWeights::adjoint(&flex_values(part.weight), out_channels, in_channels);
            let zero_bias = vec![0.0f32; in_channels];
            let parts = [Part { image: Image::new(&grad, grad_dims), weights: &adjoint }];
            let input_grad = kernels::forward(&parts, &zero_bias, 1.0);
            grads.register::<Flex>(node, flex_tensor(input_grad, vec![batch, height, width, in_channels]));
        }
    }
}

#[derive(Debug)]
struct ConvGrad {
    slope: f32,
}

impl Backward<Flex, 3> for ConvGrad {
    /// The input, the weights and the output.
    type State = (FlexTensor, FlexTensor, FlexTensor);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [x_node, weight_node, bias_node] = ops.parents.map(|node| node.map(|n| n.id));
        let (x, weight, y) = ops.state;
        let output_grad = grads.consume::<Flex>(&ops.node);
        let parts = [PartNodes { x: &x, weight: &weight, x_node, weight_node }];
        register_grads(grads, (&y, output_grad, self.slope), bias_node, &parts);
    }
}

#[derive(Debug)]
struct ConvSumGrad {
    slope: f32,
}

impl Backward<Flex, 5> for ConvSumGrad {
    /// Each part's input and weights, and the output.
    type State = (FlexTensor, FlexTensor, FlexTensor, FlexTensor, FlexTensor);

    fn backward(self, ops: Ops<Self::State, 5>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [x_node, weight_node, second_x_node, second_weight_node, bias_node] =
            ops.parents.map(|node| node.map(|n| n.id));
        let (x, weight, second_x, second_weight, y) = ops.state;
        let output_grad = grads.consume::<Flex>(&ops.node);
        let parts = [
            PartNodes { x: &x, weight: &weight, x_node, weight_node },
            PartNodes { x: &second_x, weight: &second_weight, x_node: second_x_node, weight_node: second_weight_node },
        ];
        register_grads(grads, (&y, output_grad, self.slope), bias_node, &parts);
    }
}

impl<C: CheckpointStrategy> Conv3x3Backend for Autodiff<Flex, C> {
    fn conv3x3(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        negative_slope: f32,
    ) -> FloatTensor<Self> {
        let slope = negative_slope;
        match (ConvGrad { slope }).prepare::<C>([x.node(), weight.node(), bias.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (x, weight, bias) = (x.into_primitive(), weight.into_primitive(), bias.into_primitive());
                let output = Flex::conv3x3(x.clone(), weight.clone(), bias, slope);
                prep.finish((x, weight, output.clone()), output)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(Flex::conv3x3(x.into_primitive(), weight.into_primitive(), bias.into_primitive(), slope))
            }
        }
    }

    fn conv3x3_sum(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        second_x: FloatTensor<Self>,
        second_weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        negative_slope: f32,
    ) -> FloatTensor<Self> {
        let slope = negative_slope;
        let nodes = [x.node(), weight.node(), second_x.node(), second_weight.node(), bias.node()];
        let (x, weight) = (x.into_primitive(), weight.into_primitive());
        let (second_x, second_weight) = (second_x.into_primitive(), second_weight.into_primitive());
        let bias = bias.into_primitive();
        match (ConvSumGrad { slope }).prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let output =
                    Flex::conv3x3_sum(x.clone(), weight.clone(), second_x.clone(), second_weight.clone(), bias, slope);
                prep.finish((x, weight, second_x, second_weight, output.clone()), output)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::conv3x3_sum(x, weight, second_x, second_weight, bias, slope)),
        }
    }
}
