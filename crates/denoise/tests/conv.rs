//! The flex 3x3 convolution (channels-last, with its bias and activation, over
//! one part or the two parts of a concatenation) against a direct evaluation
//! of the sums that define it, forward and every gradient, and against burn's
//! own `conv2d` and `leaky_relu`.

mod common;

use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Tensor, TensorData};
use common::signed_values;
use denoise::conv::{Activation, conv3x3};

struct Case {
    batch: usize,
    inputs: usize,
    outputs: usize,
    height: usize,
    width: usize,
}

impl Case {
    fn x(&self, x: &[f32], b: usize, i: usize, row: isize, column: isize) -> f32 {
        if row < 0 || column < 0 || row >= self.height as isize || column >= self.width as isize {
            return 0.0;
        }
        x[((b * self.height + row as usize) * self.width + column as usize) * self.inputs + i]
    }

    fn g(&self, g: &[f32], b: usize, o: usize, row: usize, column: usize) -> f32 {
        g[((b * self.height + row) * self.width + column) * self.outputs + o]
    }

    fn dims(&self, channels: usize) -> [usize; 4] {
        [self.batch, self.height, self.width, channels]
    }

    /// y[b, r, c, o] = sum over i, ky, kx of w[o, i, ky, kx] x[b, r + ky - 1, c + kx - 1, i].
    fn direct(&self, x: &[f32], w: &[f32]) -> Vec<f32> {
        let mut y = Vec::new();
        for b in 0..self.batch {
            for r in 0..self.height as isize {
                for c in 0..self.width as isize {
                    for o in 0..self.outputs {
                        let mut sum = 0.0f64;
                        for i in 0..self.inputs {
                            for ky in 0..3 {
                                for kx in 0..3 {
                                    let weight = w[((o * self.inputs + i) * 3 + ky) * 3 + kx];
                                    sum += (weight * self.x(x, b, i, r + ky as isize - 1, c + kx as isize - 1)) as f64;
                                }
                            }
                        }
                        y.push(sum as f32);
                    }
                }
            }
        }
        y
    }

    /// d(sum y g)/dw[o, i, ky, kx] = sum over b, r, c of g[b, o, r, c] x[b, i, r + ky - 1, c + kx - 1].
    fn direct_weight_grad(&self, x: &[f32], g: &[f32]) -> Vec<f32> {
        let mut grad = Vec::new();
        for o in 0..self.outputs {
            for i in 0..self.inputs {
                for ky in 0..3isize {
                    for kx in 0..3isize {
                        let mut sum = 0.0f64;
                        for b in 0..self.batch {
                            for r in 0..self.height {
                                for c in 0..self.width {
                                    let gradient = self.g(g, b, o, r, c);
                                    sum +=
                                        (gradient * self.x(x, b, i, r as isize + ky - 1, c as isize + kx - 1)) as f64;
                                }
                            }
                        }
                        grad.push(sum as f32);
                    }
                }
            }
        }
        grad
    }

    /// d(sum y g)/dx[b, r, c, i] = sum over o, ky, kx of g[b, r - ky + 1, c - kx + 1, o] w[o, i, ky, kx].
    fn direct_input_grad(&self, w: &[f32], g: &[f32]) -> Vec<f32> {
        let mut grad = Vec::new();
        for b in 0..self.batch {
            for r in 0..self.height as isize {
                for c in 0..self.width as isize {
                    for i in 0..self.inputs {
                        let mut sum = 0.0f64;
                        for o in 0..self.outputs {
                            for ky in 0..3isize {
                                for kx in 0..3isize {
                                    let (gr, gc) = (r - ky + 1, c - kx + 1);
                                    if gr < 0 || gc < 0 || gr >= self.height as isize || gc >= self.width as isize {
                                        continue;
                                    }
                                    let gradient = self.g(g, b, o, gr as usize, gc as usize);
                                    sum += (gradient * w[((o * self.inputs + i) * 3 + ky as usize) * 3 + kx as usize])
                                        as f64;
                                }
                            }
                        }
                        grad.push(sum as f32);
                    }
                }
            }
        }
        grad
    }
}

/// Leaky ReLU (0.01) of `pre`, and its derivative at `pre` times `g`.
fn leaky(pre: &[f32], g: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let slope = |v: f32| if v > 0.0 { 1.0 } else { 0.01 };
    (pre.iter().map(|&v| slope(v) * v).collect(), pre.iter().zip(g).map(|(&v, &g)| slope(v) * g).collect())
}

fn with_bias(y: Vec<f32>, bias: &[f32]) -> Vec<f32> {
    y.chunks(bias.len()).flat_map(|pixel| pixel.iter().zip(bias).map(|(v, b)| v + b)).collect()
}

fn bias_grad(g: &[f32], channels: usize) -> Vec<f32> {
    (0..channels).map(|o| g.iter().skip(o).step_by(channels).map(|&v| v as f64).sum::<f64>() as f32).collect()
}

fn assert_close(what: &str, actual: &[f32], expected: &[f32]) {
    assert_eq!(actual.len(), expected.len(), "{what}: length");
    let scale = expected.iter().fold(1.0f32, |m, v| m.max(v.abs()));
    for (index, (a, e)) in actual.iter().zip(expected).enumerate() {
        assert!((a - e).abs() <= 1e-5 * scale, "{what}[{index}]: {a} against {e}");
    }
}

fn tensor_values<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
    tensor.into_data().try_to_vec().unwrap()
}

fn tensor<const D: usize>(values: &[f32], shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape), device)
}

const CASES: [Case; 4] = [
    Case { batch: 2, inputs: 5, outputs: 7, height: 9, width: 13 },
    Case { batch: 1, inputs: 3, outputs: 4, height: 1, width: 1 },
    Case { batch: 3, inputs: 6, outputs: 32, height: 8, width: 2 },
    Case { batch: 1, inputs: 33, outputs: 37, height: 5, width: 17 },
];

#[test]
fn flex_convolution_and_its_gradients_match_the_direct_sums() {
    let device = Device::flex().autodiff();
    for (index, case) in CASES.iter().enumerate() {
        let seed = 10 * index as u64;
        let x = signed_values(case.batch * case.inputs * case.height * case.width, seed);
        let w = signed_values(case.outputs * case.inputs * 9, seed + 1);
        let g = signed_values(case.batch * case.outputs * case.height * case.width, seed + 2);
        let bias = signed_values(case.outputs, seed + 3);
        let xt = tensor(&x, case.dims(case.inputs), &device).require_grad();
        let wt = tensor(&w, [case.outputs, case.inputs, 3, 3], &device).require_grad();
        let bt = tensor(&bias, [case.outputs], &device).require_grad();
        for activation in [Activation::LeakyRelu, Activation::Linear] {
            let y = conv3x3(vec![(xt.clone(), wt.clone())], bt.clone(), activation);
            assert_eq!(y.dims(), case.dims(case.outputs));
            let pre = with_bias(case.direct(&x, &w), &bias);
            let (expected, d) = match activation {
                Activation::LeakyRelu => leaky(&pre, &g),
                Activation::Linear => (pre, g.clone()),
            };
            let what = format!("case {index}, {activation:?}");
            assert_close(&format!("{what} output"), &tensor_values(y.clone()), &expected);
            let grads = (y * tensor(&g, case.dims(case.outputs), &device)).sum().backward();
            let input_grad = tensor_values(xt.grad(&grads).unwrap());
            assert_close(&format!("{what} input gradient"), &input_grad, &case.direct_input_grad(&w, &d));
            let weight_grad = tensor_values(wt.grad(&grads).unwrap());
            assert_close(&format!("{what} weight gradient"), &weight_grad, &case.direct_weight_grad(&x, &d));
            let bias_grad_values = tensor_values(bt.grad(&grads).unwrap());
            assert_close(&format!("{what} bias gradient"), &bias_grad_values, &bias_grad(&d, case.outputs));
        }
    }
}

/// Channel `i` of the concatenation of a (channels `first`) and b, pixel by pixel.
fn concatenated(a: &[f32], first: usize, b: &[f32], second: usize) -> Vec<f32> {
    a.chunks(first).zip(b.chunks(second)).flat_map(|(a, b)| a.iter().chain(b).copied()).collect()
}

#[test]
fn a_convolution_in_two_parts_is_the_convolution_over_their_concatenation() {
    let device = Device::flex().autodiff();
    let (first, second) = (5, 3);
    let case = Case { batch: 2, inputs: first + second, outputs: 19, height: 6, width: 11 };
    let pixels = case.batch * case.height * case.width;
    let (a, b) = (signed_values(pixels * first, 1), signed_values(pixels * second, 2));
    let (wa, wb) = (signed_values(case.outputs * first * 9, 3), signed_values(case.outputs * second * 9, 4));
    let bias = signed_values(case.outputs, 5);
    let g = signed_values(pixels * case.outputs, 6);
    let at = tensor(&a, case.dims(first), &device).require_grad();
    let bt = tensor(&b, case.dims(second), &device).require_grad();
    let wat = tensor(&wa, [case.outputs, first, 3, 3], &device).require_grad();
    let wbt = tensor(&wb, [case.outputs, second, 3, 3], &device).require_grad();
    let biast = tensor(&bias, [case.outputs], &device).require_grad();
    let y = conv3x3(vec![(at.clone(), wat.clone()), (bt.clone(), wbt.clone())], biast.clone(), Activation::LeakyRelu);
    let x = concatenated(&a, first, &b, second);
    let w = concatenated(&wa, first * 9, &wb, second * 9);
    let (expected, d) = leaky(&with_bias(case.direct(&x, &w), &bias), &g);
    assert_close("output", &tensor_values(y.clone()), &expected);
    let grads = (y * tensor(&g, case.dims(case.outputs), &device)).sum().backward();
    let input_grad =
        concatenated(&tensor_values(at.grad(&grads).unwrap()), first, &tensor_values(bt.grad(&grads).unwrap()), second);
    assert_close("input gradients", &input_grad, &case.direct_input_grad(&w, &d));
    let weight_grad = concatenated(
        &tensor_values(wat.grad(&grads).unwrap()),
        first * 9,
        &tensor_values(wbt.grad(&grads).unwrap()),
        second * 9,
    );
    assert_close("weight gradients", &weight_grad, &case.direct_weight_grad(&x, &d));
    assert_close("bias gradient", &tensor_values(biast.grad(&grads).unwrap()), &bias_grad(&d, case.outputs));
}

#[test]
fn the_output_is_burns_conv2d_and_leaky_relu() {
    let device = Device::flex();
    let case = &CASES[0];
    let x =
        tensor(&signed_values(case.batch * case.inputs * case.height * case.width, 7), case.dims(case.inputs), &device);
    let w = tensor(&signed_values(case.outputs * case.inputs * 9, 8), [case.outputs, case.inputs, 3, 3], &device);
    let bias = tensor(&signed_values(case.outputs, 9), [case.outputs], &device);
    let ours = conv3x3(vec![(x.clone(), w.clone())], bias.clone(), Activation::LeakyRelu);
    let options = ConvOptions::new([1, 1], [1, 1], [1, 1], 1);
    let burns = burn::tensor::module::conv2d(x.permute([0, 3, 1, 2]), w, Some(bias), options);
    let burns = burn::tensor::activation::leaky_relu(burns, 0.01).permute([0, 2, 3, 1]);
    assert_close("output", &tensor_values(ours), &tensor_values(burns));
}

#[test]
fn inference_without_autodiff_gives_the_same_output() {
    let case = Case { batch: 1, inputs: 4, outputs: 6, height: 7, width: 5 };
    let x = signed_values(4 * 7 * 5, 3);
    let w = signed_values(6 * 4 * 9, 4);
    let device = Device::flex();
    let zero = vec![0.0f32; 6];
    let y = conv3x3(
        vec![(tensor(&x, case.dims(4), &device), tensor(&w, [6, 4, 3, 3], &device))],
        tensor(&zero, [6], &device),
        Activation::Linear,
    );
    assert_close("output", &tensor_values(y), &case.direct(&x, &w));
}

#[test]
fn output_and_gradients_are_the_same_bits_on_one_and_two_threads() {
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let device = Device::flex().autodiff();
            let x = tensor(&signed_values(2 * 16 * 40 * 40, 5), [2, 40, 40, 16], &device).require_grad();
            let w = tensor(&signed_values(24 * 16 * 9, 6), [24, 16, 3, 3], &device).require_grad();
            let bias = tensor(&signed_values(24, 8), [24], &device).require_grad();
            let g = tensor(&signed_values(2 * 24 * 40 * 40, 7), [2, 40, 40, 24], &device);
            let y = conv3x3(vec![(x.clone(), w.clone())], bias.clone(), Activation::LeakyRelu);
            let grads = (y.clone() * g).sum().backward();
            let bits = |v: Vec<f32>| v.into_iter().map(f32::to_bits).collect::<Vec<_>>();
            (
                bits(tensor_values(y)),
                bits(tensor_values(x.grad(&grads).unwrap())),
                bits(tensor_values(w.grad(&grads).unwrap())),
                bits(tensor_values(bias.grad(&grads).unwrap())),
            )
        })
    };
    assert!(run(1) == run(2), "results differ between one and two threads");
}
