//! The network's 3x3 convolutions (stride 1, zero padding 1), with a faster
//! implementation for the flex CPU backend, through burn's backend-extension
//! API.
//!
//! burn 0.22's flex convolution copies its input into an im2col matrix with
//! scalar loops, computes the input gradient through a scalar col2im, and
//! computes the weight gradient as a convolution with the output gradient as
//! its kernel (burn-backend's default): most of a training step went there
//! (bench/README.md). Here a convolution is three matrix products over one
//! padded channels-last copy of the input, no im2col: with the input laid out
//! as rows of (pixel, channel) and every image row padded by one pixel on each
//! side, the 3 x C inputs of kernel row `ky` at output pixel `q` are the 3C
//! consecutive values starting at pixel `q + ky * padded_width`, so each
//! kernel row is one strided product of the `gemm` crate (the one flex uses)
//! over all pixels of the batch at once. Positions in the padding columns are
//! computed and dropped. The input gradient is the same convolution of the
//! output gradient with the flipped, transposed kernel; the weight gradient is
//! three products with the pixels as the inner dimension.
//!
//! Other backends (cuda, wgpu) use burn's `conv2d`.

use std::borrow::Cow;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::ops::ModuleOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{DType, Tensor, TensorData};
use burn_flex::FlexTensor;
use rayon::prelude::*;

fn options() -> ConvOptions<2> {
    ConvOptions::new([1, 1], [1, 1], [1, 1], 1)
}

/// A 3x3 convolution, stride 1, zero padding 1, no bias:
/// x [B, C_in, H, W], weight [C_out, C_in, 3, 3] -> [B, C_out, H, W].
pub fn conv3x3(x: Tensor<4>, weight: Tensor<4>) -> Tensor<4> {
    if crate::is_flex(&x.device()) {
        Tensor::from_dispatch(<Dispatch as Conv3x3Backend>::conv3x3(x.into_dispatch(), weight.into_dispatch()))
    } else {
        burn::tensor::module::conv2d(x, weight, None, options())
    }
}

#[backend_extension(Flex, Autodiff)]
pub trait Conv3x3Backend: Backend {
    fn conv3x3(x: FloatTensor<Self>, weight: FloatTensor<Self>) -> FloatTensor<Self> {
        Self::conv2d(x, weight, None, options())
    }

    fn conv3x3_input_grad(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        output_grad: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        Self::conv2d_x_backward(x, weight, output_grad, options())
    }

    fn conv3x3_weight_grad(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        output_grad: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        Self::conv2d_weight_backward(x, weight, output_grad, options())
    }
}

/// f32 values of a flex tensor in row-major order, or `None` for other dtypes.
fn flex_values(tensor: &FlexTensor) -> Option<Cow<'_, [f32]>> {
    if tensor.dtype() != DType::F32 {
        return None;
    }
    Some(match tensor.as_slice::<f32>() {
        Some(values) => Cow::Borrowed(values),
        None => Cow::Owned(tensor.to_contiguous().as_slice::<f32>()?.to_vec()),
    })
}

fn dims4(tensor: &FlexTensor) -> [usize; 4] {
    let shape = tensor.shape();
    [shape[0], shape[1], shape[2], shape[3]]
}

fn flex_tensor(values: Vec<f32>, shape: [usize; 4]) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape))
}

impl Conv3x3Backend for Flex {
    fn conv3x3(x: FloatTensor<Self>, weight: FloatTensor<Self>) -> FloatTensor<Self> {
        match (flex_values(&x), flex_values(&weight)) {
            (Some(x_values), Some(weight_values)) => {
                let [batch, _, height, width] = dims4(&x);
                let out_channels = dims4(&weight)[0];
                let y = forward(&x_values, dims4(&x), &weight_values, out_channels);
                flex_tensor(y, [batch, out_channels, height, width])
            }
            _ => Self::conv2d(x, weight, None, options()),
        }
    }

    fn conv3x3_input_grad(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        output_grad: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        match (flex_values(&weight), flex_values(&output_grad)) {
            (Some(weight_values), Some(grad_values)) => {
                let dims = dims4(&x);
                let [out_channels, in_channels, _, _] = dims4(&weight);
                let adjoint = flipped_transposed(&weight_values, out_channels, in_channels);
                let grad = forward(&grad_values, dims4(&output_grad), &adjoint, in_channels);
                flex_tensor(grad, dims)
            }
            _ => Self::conv2d_x_backward(x, weight, output_grad, options()),
        }
    }

    fn conv3x3_weight_grad(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        output_grad: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        match (flex_values(&x), flex_values(&output_grad)) {
            (Some(x_values), Some(grad_values)) => {
                let dims = dims4(&weight);
                flex_tensor(weight_grad(&x_values, dims4(&x), &grad_values, dims[0]), dims)
            }
            _ => Self::conv2d_weight_backward(x, weight, output_grad, options()),
        }
    }
}

#[derive(Debug)]
struct Conv3x3Grad;

impl<B: Conv3x3Backend> Backward<B, 2> for Conv3x3Grad {
    type State = (FloatTensor<B>, FloatTensor<B>);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x, node_weight] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let (x, weight) = ops.state;
        if let Some(node) = node_weight {
            grads.register::<B>(node.id, B::conv3x3_weight_grad(x.clone(), weight.clone(), grad.clone()));
        }
        if let Some(node) = node_x {
            grads.register::<B>(node.id, B::conv3x3_input_grad(x, weight, grad));
        }
    }
}

impl<B: Conv3x3Backend, C: CheckpointStrategy> Conv3x3Backend for Autodiff<B, C> {
    fn conv3x3(x: FloatTensor<Self>, weight: FloatTensor<Self>) -> FloatTensor<Self> {
        match Conv3x3Grad.prepare::<C>([x.node(), weight.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (x, weight) = (x.into_primitive(), weight.into_primitive());
                let output = B::conv3x3(x.clone(), weight.clone());
                prep.finish((x, weight), output)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::conv3x3(x.into_primitive(), weight.into_primitive())),
        }
    }
}

/// The input of a convolution as rows of (pixel, channel), every image padded
/// by one zero pixel on each side and one zero row above and below, and three
/// zero rows after the last image, where the last padding pixels' products
/// read.
struct PaddedInput {
    values: Vec<f32>,
    padded_width: usize,
    /// Pixels per image, padding included.
    image_pixels: usize,
    /// Pixels whose outputs are computed: all images, padding columns included.
    output_pixels: usize,
}

impl PaddedInput {
    fn new(x: &[f32], [batch, channels, height, width]: [usize; 4]) -> Self {
        let padded_width = width + 2;
        let image_rows = height + 2;
        let rows = batch * image_rows + 3;
        let mut values = vec![0.0f32; rows * padded_width * channels];
        values.par_chunks_mut(padded_width * channels).enumerate().for_each(|(row, out)| {
            let (image, image_row) = (row / image_rows, row % image_rows);
            if image >= batch || image_row == 0 || image_row > height {
                return;
            }
            let y = image_row - 1;
            for channel in 0..channels {
                let source = &x[((image * channels + channel) * height + y) * width..][..width];
                for (column, &value) in source.iter().enumerate() {
                    out[(column + 1) * channels + channel] = value;
                }
            }
        });
        let image_pixels = image_rows * padded_width;
        Self { values, padded_width, image_pixels, output_pixels: batch * image_pixels }
    }
}

fn parallelism() -> gemm::Parallelism {
    gemm::Parallelism::Rayon(rayon::current_num_threads())
}

/// `weight` [C_out, C_in, 3, 3] as [C_out, ky, kx, C_in]: kernel row `ky` of
/// output channel `o` is then 3 C_in consecutive values.
fn taps_last(weight: &[f32], out_channels: usize, in_channels: usize) -> Vec<f32> {
    let mut permuted = vec![0.0f32; weight.len()];
    for o in 0..out_channels {
        for i in 0..in_channels {
            for tap in 0..9 {
                permuted[(o * 9 + tap) * in_channels + i] = weight[(o * in_channels + i) * 9 + tap];
            }
        }
    }
    permuted
}

/// The kernel of the adjoint convolution: [C_in, C_out, 3, 3], flipped in
/// both directions.
fn flipped_transposed(weight: &[f32], out_channels: usize, in_channels: usize) -> Vec<f32> {
    let mut adjoint = vec![0.0f32; weight.len()];
    for o in 0..out_channels {
        for i in 0..in_channels {
            for tap in 0..9 {
                adjoint[(i * out_channels + o) * 9 + (8 - tap)] = weight[(o * in_channels + i) * 9 + tap];
            }
        }
    }
    adjoint
}

/// y [B, C_out, H, W] = conv3x3(x [B, C_in, H, W], weight [C_out, C_in, 3, 3]).
fn forward(x: &[f32], dims: [usize; 4], weight: &[f32], out_channels: usize) -> Vec<f32> {
    let [batch, in_channels, height, width] = dims;
    let input = PaddedInput::new(x, dims);
    let kernel = taps_last(weight, out_channels, in_channels);
    let pixels = input.output_pixels;
    let mut extended = vec![0.0f32; out_channels * pixels];
    for ky in 0..3 {
        // SAFETY: the destination is [C_out, pixels] (row stride `pixels`);
        // the kernel row is [C_out, 3 C_in] inside `kernel` (row stride
        // 9 C_in); the input block is [3 C_in, pixels] with pixel stride C_in
        // starting at pixel `ky * padded_width`, whose last read, pixel
        // `pixels - 1 + 2 * padded_width + 2`, lies inside the three zero rows
        // `PaddedInput` adds after the last image.
        unsafe {
            gemm::gemm(
                out_channels,
                pixels,
                3 * in_channels,
                extended.as_mut_ptr(),
                1,
                pixels as isize,
                ky > 0,
                kernel.as_ptr().add(ky * 3 * in_channels),
                1,
                (9 * in_channels) as isize,
                input.values.as_ptr().add(ky * input.padded_width * in_channels),
                in_channels as isize,
                1,
                1.0,
                1.0,
                false,
                false,
                false,
                parallelism(),
            );
        }
    }
    let mut y = vec![0.0f32; batch * out_channels * height * width];
    y.par_chunks_mut(height * width).enumerate().for_each(|(plane, out)| {
        let (image, channel) = (plane / out_channels, plane % out_channels);
        let source = &extended[channel * pixels + image * input.image_pixels..];
        for row in 0..height {
            out[row * width..][..width].copy_from_slice(&source[row * input.padded_width..][..width]);
        }
    });
    y
}

const WEIGHT_GRAD_PARTS: usize = 8;

/// d loss / d weight [C_out, C_in, 3, 3] from the input x [B, C_in, H, W] and
/// the output gradient [B, C_out, H, W].
fn weight_grad(x: &[f32], dims: [usize; 4], output_grad: &[f32], out_channels: usize) -> Vec<f32> {
    let [batch, in_channels, height, width] = dims;
    let input = PaddedInput::new(x, dims);
    let pixels = input.output_pixels;
    // The output gradient on the padded pixel grid, zero in the padding, so
    // the padding columns' outputs contribute nothing.
    let mut extended = vec![0.0f32; out_channels * pixels];
    extended.par_chunks_mut(pixels).enumerate().for_each(|(channel, out)| {
        for image in 0..batch {
            for row in 0..height {
                let source = &output_grad[((image * out_channels + channel) * height + row) * width..][..width];
                out[image * input.image_pixels + row * input.padded_width..][..width].copy_from_slice(source);
            }
        }
    });
    // The products are [C_out, 3 C_in] with all pixels as the inner
    // dimension, too small to split across threads by rows and columns:
    // split the pixels instead and add the parts. A fixed number of parts,
    // added in order, keeps the sums the same for any number of threads.
    let part_pixels = pixels.div_ceil(WEIGHT_GRAD_PARTS);
    let kernel_size = out_channels * 9 * in_channels;
    let partial: Vec<Vec<f32>> = (0..WEIGHT_GRAD_PARTS)
        .into_par_iter()
        .map(|part| {
            let start = part * part_pixels;
            let count = part_pixels.min(pixels.saturating_sub(start));
            let mut kernel = vec![0.0f32; kernel_size];
            if count == 0 {
                return kernel;
            }
            for ky in 0..3 {
                // SAFETY: the destination is kernel row `ky` of
                // [C_out, ky, kx, C_in] (row stride 9 C_in); the left factor
                // is columns start..start+count of [C_out, pixels]; the right
                // factor is [count, 3 C_in] with pixel stride C_in starting at
                // pixel `start + ky * padded_width`, inside the padded input
                // as in `forward`.
                unsafe {
                    gemm::gemm(
                        out_channels,
                        3 * in_channels,
                        count,
                        kernel.as_mut_ptr().add(ky * 3 * in_channels),
                        1,
                        (9 * in_channels) as isize,
                        false,
                        extended.as_ptr().add(start),
                        1,
                        pixels as isize,
                        input.values.as_ptr().add((start + ky * input.padded_width) * in_channels),
                        1,
                        in_channels as isize,
                        0.0,
                        1.0,
                        false,
                        false,
                        false,
                        gemm::Parallelism::None,
                    );
                }
            }
            kernel
        })
        .collect();
    let mut grad = vec![0.0f32; kernel_size];
    for o in 0..out_channels {
        for tap in 0..9 {
            for i in 0..in_channels {
                let position = (o * 9 + tap) * in_channels + i;
                grad[(o * in_channels + i) * 9 + tap] = partial.iter().map(|part| part[position]).sum();
            }
        }
    }
    grad
}
