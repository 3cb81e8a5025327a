//! Seconds per training step at the study's batch (4 crops x 7 frames x
//! 128x128, forward + backward + Adam) and per full-resolution inference
//! frame, on the CPU backend; peak memory. `bench/denoiser_step_pytorch.py`
//! runs the same network in PyTorch for comparison.
//!
//! cargo bench -p denoise --bench step [-- --steps N --frame SIZE --threads N]

use std::time::Instant;

use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use denoise::{Loss, NetworkConfig};

fn argument(name: &str, default: usize) -> usize {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map(|v| v.parse().unwrap_or_else(|_| panic!("{name} takes a number")))
        .unwrap_or(default)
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
    let (batch, frames, crop) = (4, 7, 128);
    let config = NetworkConfig::default();
    let device = Device::flex().autodiff();
    let mut network = config.init(1, &device);
    let mut optimizer = AdamConfig::new().with_beta_1(0.9).with_beta_2(0.99).with_epsilon(1e-8).init();
    let inputs: Vec<_> = (0..frames).map(|t| random([batch, 6, crop, crop], t as u64, &device)).collect();
    let targets: Vec<_> = (0..frames).map(|t| random([batch, 3, crop, crop], 100 + t as u64, &device)).collect();

    let mut times = Vec::new();
    // One warm-up step, then the timed ones.
    for step in 0..=steps {
        let started = Instant::now();
        let outputs = network.forward_sequence(inputs.clone(), None).0;
        let loss = Loss::Hdr.sequence(&outputs, &targets);
        let forward = started.elapsed().as_secs_f64();
        let gradients = GradientsParams::from_grads(loss.backward(), &network);
        network = optimizer.step(1e-4, network, gradients);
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

    let plain = Device::flex();
    let network = config.init(1, &plain);
    let input = random([1, 6, frame_size, frame_size], 7, &plain);
    let (_, hidden) = network.forward_frame(input.clone(), None);
    let started = Instant::now();
    let (output, _) = network.forward_frame(input, Some(hidden));
    let _: Vec<f32> = output.into_data().try_to_vec().expect("f32 output");
    println!(
        "inference {frame_size}x{frame_size} frame (recurrent state given): {:.2} s",
        started.elapsed().as_secs_f64()
    );
    println!("peak memory: {:.0} MiB", peak_memory_mib().unwrap_or(f64::NAN));
}
