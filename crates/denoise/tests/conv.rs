//! The flex 3x3 convolution against a direct evaluation of the sum that
//! defines it, forward and both gradients.

use burn::tensor::{Device, Tensor, TensorData};
use denoise::conv::conv3x3;

fn values(count: usize, seed: u64) -> Vec<f32> {
    let mut state = seed;
    (0..count)
        .map(|_| {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        })
        .collect()
}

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
        x[((b * self.inputs + i) * self.height + row as usize) * self.width + column as usize]
    }

    /// y[b, o, r, c] = sum over i, ky, kx of w[o, i, ky, kx] x[b, i, r + ky - 1, c + kx - 1].
    fn direct(&self, x: &[f32], w: &[f32]) -> Vec<f32> {
        let mut y = Vec::new();
        for b in 0..self.batch {
            for o in 0..self.outputs {
                for r in 0..self.height as isize {
                    for c in 0..self.width as isize {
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
                                    let gradient = g[((b * self.outputs + o) * self.height + r) * self.width + c];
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

    /// d(sum y g)/dx[b, i, r, c] = sum over o, ky, kx of g[b, o, r - ky + 1, c - kx + 1] w[o, i, ky, kx].
    fn direct_input_grad(&self, w: &[f32], g: &[f32]) -> Vec<f32> {
        let mut grad = Vec::new();
        for b in 0..self.batch {
            for i in 0..self.inputs {
                for r in 0..self.height as isize {
                    for c in 0..self.width as isize {
                        let mut sum = 0.0f64;
                        for o in 0..self.outputs {
                            for ky in 0..3isize {
                                for kx in 0..3isize {
                                    let (gr, gc) = (r - ky + 1, c - kx + 1);
                                    if gr < 0 || gc < 0 || gr >= self.height as isize || gc >= self.width as isize {
                                        continue;
                                    }
                                    let gradient = g[((b * self.outputs + o) * self.height + gr as usize) * self.width
                                        + gc as usize];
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

#[test]
fn flex_convolution_and_its_gradients_match_the_direct_sums() {
    let cases = [
        Case { batch: 2, inputs: 5, outputs: 7, height: 9, width: 13 },
        Case { batch: 1, inputs: 3, outputs: 4, height: 1, width: 1 },
        Case { batch: 3, inputs: 6, outputs: 32, height: 8, width: 2 },
        Case { batch: 1, inputs: 33, outputs: 3, height: 5, width: 17 },
    ];
    let device = Device::flex().autodiff();
    for (index, case) in cases.iter().enumerate() {
        let seed = 10 * index as u64;
        let x = values(case.batch * case.inputs * case.height * case.width, seed);
        let w = values(case.outputs * case.inputs * 9, seed + 1);
        let g = values(case.batch * case.outputs * case.height * case.width, seed + 2);
        let xt = Tensor::<4>::from_data(
            TensorData::new(x.clone(), [case.batch, case.inputs, case.height, case.width]),
            &device,
        )
        .require_grad();
        let wt = Tensor::<4>::from_data(TensorData::new(w.clone(), [case.outputs, case.inputs, 3, 3]), &device)
            .require_grad();
        let gt = Tensor::<4>::from_data(
            TensorData::new(g.clone(), [case.batch, case.outputs, case.height, case.width]),
            &device,
        );
        let y = conv3x3(xt.clone(), wt.clone());
        assert_eq!(y.dims(), [case.batch, case.outputs, case.height, case.width]);
        assert_close(&format!("case {index} output"), &tensor_values(y.clone()), &case.direct(&x, &w));
        let grads = (y * gt).sum().backward();
        assert_close(
            &format!("case {index} input gradient"),
            &tensor_values(xt.grad(&grads).unwrap()),
            &case.direct_input_grad(&w, &g),
        );
        assert_close(
            &format!("case {index} weight gradient"),
            &tensor_values(wt.grad(&grads).unwrap()),
            &case.direct_weight_grad(&x, &g),
        );
    }
}

#[test]
fn inference_without_autodiff_gives_the_same_output() {
    let case = Case { batch: 1, inputs: 4, outputs: 6, height: 7, width: 5 };
    let x = values(4 * 7 * 5, 3);
    let w = values(6 * 4 * 9, 4);
    let device = Device::flex();
    let y = conv3x3(
        Tensor::from_data(TensorData::new(x.clone(), [1, 4, 7, 5]), &device),
        Tensor::from_data(TensorData::new(w.clone(), [6, 4, 3, 3]), &device),
    );
    assert_close("output", &tensor_values(y), &case.direct(&x, &w));
}

#[test]
fn output_and_gradients_are_the_same_bits_on_one_and_two_threads() {
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let device = Device::flex().autodiff();
            let shape = [2, 16, 40, 40];
            let x = Tensor::<4>::from_data(TensorData::new(values(2 * 16 * 40 * 40, 5), shape), &device).require_grad();
            let w =
                Tensor::<4>::from_data(TensorData::new(values(24 * 16 * 9, 6), [24, 16, 3, 3]), &device).require_grad();
            let g = Tensor::<4>::from_data(TensorData::new(values(2 * 24 * 40 * 40, 7), [2, 24, 40, 40]), &device);
            let y = conv3x3(x.clone(), w.clone());
            let grads = (y.clone() * g).sum().backward();
            let bits = |v: Vec<f32>| v.into_iter().map(f32::to_bits).collect::<Vec<_>>();
            (
                bits(tensor_values(y)),
                bits(tensor_values(x.grad(&grads).unwrap())),
                bits(tensor_values(w.grad(&grads).unwrap())),
            )
        })
    };
    assert!(run(1) == run(2), "results differ between one and two threads");
}
