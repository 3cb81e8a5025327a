//! Seconds per training step at the study's batch (4 crops x 7 frames x
//! 128x128, forward + backward + Adam) and per full-resolution inference
//! frame, on the CPU backend or a GPU one; peak memory (of the process: on a
//! GPU, the device's is not in it). `bench/denoiser_step_pytorch.py` runs the
//! same network in PyTorch for comparison.
//!
//! cargo bench -p denoise --bench step [-- --steps N --frame SIZE --threads N]
//! cargo bench -p denoise --features wgpu --bench step -- --device wgpu [--precision f16]

mod common;

use std::time::Instant;

use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, FloatDType, Tensor, TensorData};
use common::argument;
use denoise::{Loss, NetworkConfig, Precision};

fn text_argument(name: &str, default: &str) -> String {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned().unwrap_or_else(|| default.into())
}

fn random(shape: [usize; 4], seed: u64, device: &Device) -> Tensor<4> {
    let mut state = seed;
    let values = (0..shape.iter().product::<usize>())
        .map(|_| {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        })
        .collect::<Vec<_>>();
    Tensor::from_data(TensorData::new(values, shape), device)
}

fn peak_memory_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|line| line.starts_with("VmHWM:"))?;
    Some(line.split_whitespace().nth(1)?.parse::<f64>().ok()? / 1024.0)
}

fn main() {
    let steps = argument("--steps", 3);
    let frame_size = argument("--frame", 1024);
    let threads = argument("--threads", 0);
    if threads > 0 {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build_global().expect("thread pool");
    }
    let (batch, frames, crop) = (4, 7, argument("--crop", 128));
    let precision = match text_argument("--precision", "f32").as_str() {
        "f32" => Precision::F32,
        "f16" => Precision::F16,
        other => panic!("--precision takes f32 or f16, not {other}"),
    };
    let config = NetworkConfig { precision, ..NetworkConfig::default() };
    let (name, plain) =
        denoise::device(&text_argument("--device", "cpu")).unwrap_or_else(|message| panic!("{message}"));
    assert!(precision.runs_on(&plain), "{precision:?} runs on the GPU backends only");
    let dtype = precision.compute_dtype(&plain);
    println!("device {name}, precision {precision:?}");
    let device = plain.clone().autodiff();
    let mut network = config.init(1, &device);
    let mut optimizer = AdamConfig::new().with_beta_1(0.9).with_beta_2(0.99).with_epsilon(1e-8).init();
    let inputs: Vec<_> = (0..frames).map(|t| random([batch, 6, crop, crop], t as u64, &device).cast(dtype)).collect();
    let targets: Vec<_> = (0..frames).map(|t| random([batch, 3, crop, crop], 100 + t as u64, &device)).collect();

    let mut times = Vec::new();
    // One warm-up step, then the timed ones.
    for step in 0..=steps {
        let started = Instant::now();
        let outputs: Vec<_> =
            network.forward_sequence(inputs.clone(), None).0.into_iter().map(|o| o.cast(FloatDType::F32)).collect();
        let loss = Loss::Hdr.sequence(&outputs, &targets);
        // Reading a value back waits for a GPU's queued work.
        let _: f32 = loss.clone().into_scalar();
        let forward = started.elapsed().as_secs_f64();
        let gradients = GradientsParams::from_grads(loss.backward(), &network);
        network = optimizer.step(1e-4, network, gradients);
        // A 32x32 forward (0.2% of the step) reads the updated weights back.
        let probe = inputs[0].clone().slice([0..1, 0..6, 0..32, 0..32]);
        let _: f32 = network.forward_frame(probe, None).0.sum().cast(FloatDType::F32).into_scalar();
        let total = started.elapsed().as_secs_f64();
        if step > 0 {
            times.push((forward, total));
        }
    }
    let mean = |f: fn(&(f64, f64)) -> f64| times.iter().map(f).sum::<f64>() / times.len() as f64;
    println!(
        "training step {batch}x{frames}x{crop}x{crop}: {:.2} s (forward {:.2} s, backward + Adam {:.2} s), mean of {steps}",
        mean(|t| t.1),
        mean(|t| t.0),
        mean(|t| t.1 - t.0)
    );
    println!("peak memory after training steps: {:.0} MiB", peak_memory_mib().unwrap_or(f64::NAN));

    let network = config.init(1, &plain);
    let input = random([1, 6, frame_size, frame_size], 7, &plain).cast(dtype);
    let (_, hidden) = network.forward_frame(input.clone(), None);
    let started = Instant::now();
    let (output, _) = network.forward_frame(input, Some(hidden));
    let _: Vec<f32> = output.cast(FloatDType::F32).into_data().try_to_vec().expect("f32 output");
    println!(
        "inference {frame_size}x{frame_size} frame (recurrent state given): {:.2} s",
        started.elapsed().as_secs_f64()
    );
    println!("peak memory: {:.0} MiB", peak_memory_mib().unwrap_or(f64::NAN));
}
