//! The flex pooling and upsampling of channels-last images, and their
//! gradients, against direct loops over their definitions.

mod common;

use burn::tensor::{Device, Tensor, TensorData};
use common::signed_values;
use denoise::resample::{max_pool_2x2, upsample_2x};

fn tensor_values(tensor: Tensor<4>) -> Vec<f32> {
    tensor.into_data().try_to_vec().unwrap()
}

const DIMS: [usize; 4] = [2, 6, 10, 5];

fn index([_, height, width, channels]: [usize; 4], b: usize, y: usize, x: usize, c: usize) -> usize {
    ((b * height + y) * width + x) * channels + c
}

#[test]
fn max_pooling_takes_each_windows_maximum_and_routes_its_gradient_there() {
    let [batch, height, width, channels] = DIMS;
    let out = [batch, height / 2, width / 2, channels];
    let x = signed_values(DIMS.iter().product(), 1);
    let g = signed_values(out.iter().product(), 2);
    let device = Device::flex().autodiff();
    let xt = Tensor::<4>::from_data(TensorData::new(x.clone(), DIMS), &device).require_grad();
    let y = max_pool_2x2(xt.clone());
    assert_eq!(y.dims(), out);
    let (mut expected, mut expected_grad) = (Vec::new(), vec![0.0f32; x.len()]);
    for b in 0..batch {
        for oy in 0..height / 2 {
            for ox in 0..width / 2 {
                for c in 0..channels {
                    let window =
                        [(0, 0), (0, 1), (1, 0), (1, 1)].map(|(dy, dx)| index(DIMS, b, 2 * oy + dy, 2 * ox + dx, c));
                    let best = window.into_iter().reduce(|a, b| if x[b] > x[a] { b } else { a }).unwrap();
                    expected.push(x[best]);
                    expected_grad[best] = g[index(out, b, oy, ox, c)];
                }
            }
        }
    }
    assert_eq!(tensor_values(y.clone()), expected);
    let grads = (y * Tensor::from_data(TensorData::new(g, out), &device)).sum().backward();
    assert_eq!(tensor_values(xt.grad(&grads).unwrap()), expected_grad);
}

#[test]
fn upsampling_repeats_each_pixel_and_sums_its_four_gradients() {
    let [batch, height, width, channels] = DIMS;
    let out = [batch, 2 * height, 2 * width, channels];
    let x = signed_values(DIMS.iter().product(), 3);
    let g = signed_values(out.iter().product(), 4);
    let device = Device::flex().autodiff();
    let xt = Tensor::<4>::from_data(TensorData::new(x.clone(), DIMS), &device).require_grad();
    let y = upsample_2x(xt.clone());
    assert_eq!(y.dims(), out);
    let mut expected = Vec::new();
    for b in 0..batch {
        for oy in 0..2 * height {
            for ox in 0..2 * width {
                for c in 0..channels {
                    expected.push(x[index(DIMS, b, oy / 2, ox / 2, c)]);
                }
            }
        }
    }
    assert_eq!(tensor_values(y.clone()), expected);
    let grads = (y * Tensor::from_data(TensorData::new(g.clone(), out), &device)).sum().backward();
    let mut expected_grad = Vec::new();
    for b in 0..batch {
        for y in 0..height {
            for x in 0..width {
                for c in 0..channels {
                    let at = |dy, dx| g[index(out, b, 2 * y + dy, 2 * x + dx, c)];
                    expected_grad.push(at(0, 0) + at(0, 1) + at(1, 0) + at(1, 1));
                }
            }
        }
    }
    assert_eq!(tensor_values(xt.grad(&grads).unwrap()), expected_grad);
}
