//! The wgpu backend against flex: the same seeded study network and batch,
//! forward, L_HDR, backward and two Adam steps on each, compared. Built only
//! with `--features wgpu`; CI runs it on Mesa's lavapipe, a Vulkan 1.3
//! implementation on the CPU (`cargo test -p denoise --features wgpu --test gpu`).
#![cfg(feature = "wgpu")]

mod common;

use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, FloatDType, Tensor, TensorData};
use denoise::{Loss, NetworkConfig};

const CROPS: usize = 2;
const FRAMES: usize = 3;
const SIZE: usize = 32;
/// Measured on lavapipe: losses 0.45% and 0.31% below f32, outputs off by an
/// RMS of 0.8% of theirs (README, "Training on a GPU").
const F16_LOSS_TOLERANCE: f32 = 1e-2;
const F16_OUTPUT_TOLERANCE: f32 = 2e-2;

fn tensor(seed: u64, channels: usize, device: &Device, map: impl Fn(f32) -> f32) -> Tensor<4> {
    let values = (0..CROPS * channels * SIZE * SIZE).map(|i| map(common::hash01(i, 0, 0, seed))).collect::<Vec<_>>();
    Tensor::from_data(TensorData::new(values, [CROPS, channels, SIZE, SIZE]), device)
}

/// The loss before each of two Adam steps, and the outputs after them, with
/// the network computing in `dtype` (f32 weights either way, as training
/// with `network.precision` does).
fn train_two_steps(device: &Device, dtype: FloatDType) -> (Vec<f32>, Vec<f32>) {
    let inputs: Vec<_> = (0..FRAMES as u64).map(|t| tensor(10 + t, 6, device, |v| v).cast(dtype)).collect();
    let forward = |network: &denoise::Denoiser, inputs: Vec<Tensor<4>>| -> Vec<Tensor<4>> {
        network.forward_sequence(inputs, None).0.into_iter().map(|output| output.cast(FloatDType::F32)).collect()
    };
    // Radiance targets: positive, with a long tail as renders have.
    let targets: Vec<_> = (0..FRAMES as u64).map(|t| tensor(20 + t, 3, device, |v| v * v * 4.0)).collect();
    let mut network = NetworkConfig::default().init(7, device);
    let mut optimizer = AdamConfig::new().with_beta_1(0.9).with_beta_2(0.99).with_epsilon(1e-8).init();
    let mut losses = Vec::new();
    for _ in 0..2 {
        let outputs = forward(&network, inputs.clone());
        let loss = Loss::Hdr.sequence(&outputs, &targets);
        losses.push(loss.clone().into_scalar());
        let gradients = GradientsParams::from_grads(loss.backward(), &network);
        network = optimizer.step(3e-4, network, gradients);
    }
    let outputs = forward(&network, inputs);
    let last = outputs.last().unwrap().to_data().try_to_vec::<f32>().unwrap();
    (losses, last)
}

#[test]
fn two_training_steps_on_wgpu_match_flex() {
    let (_, wgpu) = denoise::device("wgpu").unwrap();
    let (gpu_losses, gpu_outputs) = train_two_steps(&wgpu.autodiff(), FloatDType::F32);
    let (cpu_losses, cpu_outputs) = train_two_steps(&Device::flex().autodiff(), FloatDType::F32);
    eprintln!("losses: wgpu {gpu_losses:?}, flex {cpu_losses:?}");
    // Sums are reduced in other orders on the GPU, and flex's convolution is
    // sppkit's own (direct, channels-last) where wgpu runs burn's conv2d.
    for (gpu, cpu) in gpu_losses.iter().zip(&cpu_losses) {
        assert!(((gpu - cpu) / cpu).abs() < 1e-4, "loss {gpu} on wgpu vs {cpu} on flex");
    }
    assert_ne!(cpu_losses[0], cpu_losses[1], "the first step changed the weights");
    let scale = (cpu_outputs.iter().map(|v| v * v).sum::<f32>() / cpu_outputs.len() as f32).sqrt();
    let worst = gpu_outputs.iter().zip(&cpu_outputs).map(|(g, c)| (g - c).abs()).fold(0.0f32, f32::max);
    eprintln!("outputs after two steps: largest difference {worst:.3e} against an RMS of {scale:.3e}");
    assert!(worst < 1e-3 * scale, "outputs differ by up to {worst} (RMS {scale})");
}

#[test]
fn two_training_steps_in_f16_on_wgpu_stay_near_f32_on_flex() {
    let (_, wgpu) = denoise::device("wgpu").unwrap();
    let (half_losses, half_outputs) = train_two_steps(&wgpu.autodiff(), FloatDType::F16);
    let (cpu_losses, cpu_outputs) = train_two_steps(&Device::flex().autodiff(), FloatDType::F32);
    eprintln!("losses: wgpu f16 {half_losses:?}, flex f32 {cpu_losses:?}");
    // f16 keeps 11 significant bits (a relative step of 4.9e-4) through 25
    // convolutions of up to 1,818 products each, accumulated as cubecl's
    // kernels accumulate them.
    for (half, cpu) in half_losses.iter().zip(&cpu_losses) {
        assert!(((half - cpu) / cpu).abs() < F16_LOSS_TOLERANCE, "loss {half} in f16 vs {cpu} in f32");
    }
    let scale = (cpu_outputs.iter().map(|v| v * v).sum::<f32>() / cpu_outputs.len() as f32).sqrt();
    let rms = (half_outputs.iter().zip(&cpu_outputs).map(|(h, c)| (h - c) * (h - c)).sum::<f32>()
        / cpu_outputs.len() as f32)
        .sqrt();
    eprintln!("outputs after two steps: RMS difference {rms:.3e} against an RMS of {scale:.3e}");
    assert!(rms < F16_OUTPUT_TOLERANCE * scale, "f16 outputs differ by an RMS of {rms} (RMS {scale})");
}
