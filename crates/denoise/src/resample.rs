//! The network's 2x2 max pooling and nearest-neighbour 2x upsampling of
//! channels-last images ([batch, height, width, channels]); on the flex CPU
//! backend as one pass each way, through burn's backend-extension API with a
//! hand-written backward. Through burn's own tensor operations (reshapes, a
//! max over an axis, an expansion) they took about a tenth of a training step,
//! most of it in the scatter of the maximum's backward.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::tensor::{DType, Tensor, TensorData};
use burn_flex::FlexTensor;
use rayon::prelude::*;

/// 2x2 max pooling, stride 2: [B, H, W, C] -> [B, H/2, W/2, C].
pub fn max_pool_2x2(x: Tensor<4>) -> Tensor<4> {
    if crate::is_flex(&x.device()) {
        return Tensor::from_dispatch(<Dispatch as ResampleBackend>::max_pool_2x2(x.into_dispatch()));
    }
    let [batch, height, width, channels] = x.dims();
    x.reshape([batch * height / 2, 2, width / 2, 2 * channels])
        .max_dim(1)
        .reshape([batch * height / 2 * width / 2, 2, channels])
        .max_dim(1)
        .reshape([batch, height / 2, width / 2, channels])
}

/// Nearest-neighbour upsampling by 2: [B, H, W, C] -> [B, 2H, 2W, C].
pub fn upsample_2x(x: Tensor<4>) -> Tensor<4> {
    if crate::is_flex(&x.device()) {
        return Tensor::from_dispatch(<Dispatch as ResampleBackend>::upsample_2x(x.into_dispatch()));
    }
    let [batch, height, width, channels] = x.dims();
    x.reshape([batch * height, 1, width, 1, channels]).expand([batch * height, 2, width, 2, channels]).reshape([
        batch,
        2 * height,
        2 * width,
        channels,
    ])
}

#[backend_extension(Flex, Autodiff)]
pub trait ResampleBackend: Backend {
    fn max_pool_2x2(x: FloatTensor<Self>) -> FloatTensor<Self>;
    fn upsample_2x(x: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// The f32 values of a flex tensor, contiguous, and its shape.
fn values_and_dims(tensor: &FlexTensor) -> (std::borrow::Cow<'_, [f32]>, [usize; 4]) {
    assert_eq!(tensor.dtype(), DType::F32, "the flex network runs in f32");
    let shape = tensor.shape();
    let dims = [shape[0], shape[1], shape[2], shape[3]];
    let values = match tensor.as_slice::<f32>() {
        Some(values) => std::borrow::Cow::Borrowed(values),
        None => std::borrow::Cow::Owned(
            tensor.to_contiguous().as_slice::<f32>().expect("contiguous f32 after the copy").to_vec(),
        ),
    };
    (values, dims)
}

/// Pixel `column` of a channels-last image row.
fn pixel(row: &[f32], column: usize, channels: usize) -> &[f32] {
    &row[column * channels..][..channels]
}

fn flex_tensor(values: Vec<f32>, shape: [usize; 4]) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape))
}

/// Where within each 2x2 window of `x` its maximum lies (0..4, row-major;
/// the first of equal values, as PyTorch and burn take), and the maximum.
fn pool(x: &[f32], [batch, height, width, channels]: [usize; 4]) -> (Vec<f32>, Vec<u8>) {
    let (out_height, out_width) = (height / 2, width / 2);
    let out_len = batch * out_height * out_width * channels;
    let mut maxima = vec![0.0f32; out_len];
    let mut positions = vec![0u8; out_len];
    let out_row = out_width * channels;
    maxima.par_chunks_mut(out_row.max(1)).zip(positions.par_chunks_mut(out_row.max(1))).enumerate().for_each(
        |(row, (maxima, positions))| {
            let (image, y) = (row / out_height, row % out_height);
            let top = &x[((image * height + 2 * y) * width) * channels..][..width * channels];
            let bottom = &x[((image * height + 2 * y + 1) * width) * channels..][..width * channels];
            // Pixel by pixel, channels innermost, so the loops vectorise.
            let pixels = maxima.chunks_mut(channels).zip(positions.chunks_mut(channels));
            for (column, (maxima, positions)) in pixels.enumerate() {
                maxima.copy_from_slice(pixel(top, 2 * column, channels));
                positions.fill(0);
                for (candidate, window) in [
                    pixel(top, 2 * column + 1, channels),
                    pixel(bottom, 2 * column, channels),
                    pixel(bottom, 2 * column + 1, channels),
                ]
                .into_iter()
                .enumerate()
                {
                    for ((maximum, position), &v) in maxima.iter_mut().zip(positions.iter_mut()).zip(window) {
                        if v > *maximum {
                            *maximum = v;
                            *position = candidate as u8 + 1;
                        }
                    }
                }
            }
        },
    );
    (maxima, positions)
}

fn upsample(x: &[f32], [batch, height, width, channels]: [usize; 4]) -> Vec<f32> {
    let out_row = 2 * width * channels;
    let mut y = vec![0.0f32; batch * 2 * height * out_row];
    y.par_chunks_mut(out_row.max(1)).enumerate().for_each(|(row, out)| {
        let (image, y) = (row / (2 * height), row % (2 * height));
        let source = &x[((image * height + y / 2) * width) * channels..][..width * channels];
        for (pixel, values) in source.chunks(channels).enumerate() {
            out[2 * pixel * channels..][..channels].copy_from_slice(values);
            out[(2 * pixel + 1) * channels..][..channels].copy_from_slice(values);
        }
    });
    y
}

impl ResampleBackend for Flex {
    fn max_pool_2x2(x: FlexTensor) -> FlexTensor {
        let (values, [batch, height, width, channels]) = values_and_dims(&x);
        let (maxima, _) = pool(&values, [batch, height, width, channels]);
        flex_tensor(maxima, [batch, height / 2, width / 2, channels])
    }

    fn upsample_2x(x: FlexTensor) -> FlexTensor {
        let (values, [batch, height, width, channels]) = values_and_dims(&x);
        flex_tensor(upsample(&values, [batch, height, width, channels]), [batch, 2 * height, 2 * width, channels])
    }
}

#[derive(Debug)]
struct PoolGrad;

impl Backward<Flex, 1> for PoolGrad {
    /// The input's shape and where each window's maximum lies.
    type State = ([usize; 4], Vec<u8>);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let [Some(node)] = ops.parents else { return };
        let ([batch, height, width, channels], positions) = ops.state;
        let (grad, _) = values_and_dims(&grad);
        let (out_height, out_width) = (height / 2, width / 2);
        let mut input_grad = vec![0.0f32; batch * height * width * channels];
        // One pair of input rows per output row.
        input_grad.par_chunks_mut((2 * width * channels).max(1)).enumerate().for_each(|(row, pair)| {
            if row >= batch * out_height {
                return;
            }
            let start = row * out_width * channels;
            let (grad, positions) =
                (&grad[start..][..out_width * channels], &positions[start..][..out_width * channels]);
            let (top, bottom) = pair.split_at_mut(width * channels);
            for (column, (grad, positions)) in grad.chunks(channels).zip(positions.chunks(channels)).enumerate() {
                let (top_left, top_right) = top[2 * column * channels..][..2 * channels].split_at_mut(channels);
                let (bottom_left, bottom_right) =
                    bottom[2 * column * channels..][..2 * channels].split_at_mut(channels);
                // The window's positions in the order `pool` numbers them.
                for (position, target) in [top_left, top_right, bottom_left, bottom_right].into_iter().enumerate() {
                    for ((value, &g), &at) in target.iter_mut().zip(grad).zip(positions) {
                        *value = if usize::from(at) == position { g } else { 0.0 };
                    }
                }
            }
        });
        grads.register::<Flex>(node.id, flex_tensor(input_grad, [batch, height, width, channels]));
    }
}

#[derive(Debug)]
struct UpsampleGrad;

impl Backward<Flex, 1> for UpsampleGrad {
    /// The input's shape.
    type State = [usize; 4];

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let [Some(node)] = ops.parents else { return };
        let [batch, height, width, channels] = ops.state;
        let (grad, _) = values_and_dims(&grad);
        let mut input_grad = vec![0.0f32; batch * height * width * channels];
        let out_row = 2 * width * channels;
        input_grad.par_chunks_mut((width * channels).max(1)).enumerate().for_each(|(row, sums)| {
            let (image, y) = (row / height, row % height);
            let top = &grad[(image * 2 * height + 2 * y) * out_row..][..out_row];
            let bottom = &grad[(image * 2 * height + 2 * y + 1) * out_row..][..out_row];
            for (column, sums) in sums.chunks_mut(channels).enumerate() {
                let windows = pixel(top, 2 * column, channels)
                    .iter()
                    .zip(pixel(top, 2 * column + 1, channels))
                    .zip(pixel(bottom, 2 * column, channels))
                    .zip(pixel(bottom, 2 * column + 1, channels));
                for (sum, (((a, b), c), d)) in sums.iter_mut().zip(windows) {
                    *sum = a + b + c + d;
                }
            }
        });
        grads.register::<Flex>(node.id, flex_tensor(input_grad, [batch, height, width, channels]));
    }
}

impl<C: CheckpointStrategy> ResampleBackend for Autodiff<Flex, C> {
    fn max_pool_2x2(x: FloatTensor<Self>) -> FloatTensor<Self> {
        match PoolGrad.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let x = x.into_primitive();
                let (values, [batch, height, width, channels]) = values_and_dims(&x);
                let (maxima, positions) = pool(&values, [batch, height, width, channels]);
                let output = flex_tensor(maxima, [batch, height / 2, width / 2, channels]);
                prep.finish(([batch, height, width, channels], positions), output)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::max_pool_2x2(x.into_primitive())),
        }
    }

    fn upsample_2x(x: FloatTensor<Self>) -> FloatTensor<Self> {
        match UpsampleGrad.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let x = x.into_primitive();
                let shape = x.shape();
                let dims = [shape[0], shape[1], shape[2], shape[3]];
                prep.finish(dims, Flex::upsample_2x(x))
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::upsample_2x(x.into_primitive())),
        }
    }
}
