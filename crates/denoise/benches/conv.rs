//! The CPU convolution kernels layer by layer, and the machine's peak: for
//! every convolution shape of the study's network at the training batch
//! (4 crops of 128x128), the seconds and GFLOP/s of the forward pass, the
//! input gradient and the weight gradient, weighted by how often a frame uses
//! the shape; then the f32 FMA peak of the same cores, from a loop of
//! independent fused multiply-adds on registers.
//!
//! cargo bench -p denoise --bench conv [-- --threads N --repeats N]

mod common;

use std::time::Instant;

use common::argument;
use denoise::NetworkConfig;
use denoise::conv::kernels::{self, Image, PackedWeights, Part};

/// Values in [-1, 1] that differ from element to element.
fn values(count: usize, seed: u64) -> Vec<f32> {
    (0..count).map(|i| ((i as u64 * 2654435761 + seed * 97) as f32 * 1e-3).sin()).collect()
}

/// (input channels, output channels, image size, uses per frame) of every
/// convolution of `config`'s network on `size` x `size` frames, the two parts
/// of a convolution over a concatenation counted apart.
fn layers(config: &NetworkConfig, size: usize) -> Vec<(usize, usize, usize, usize)> {
    let widths = &config.encoder_widths;
    let mut layers = Vec::new();
    let mut add = |input: usize, output: usize, size: usize| match layers
        .iter_mut()
        .find(|(i, o, s, _)| (*i, *o, *s) == (input, output, size))
    {
        Some((_, _, _, count)) => *count += 1,
        None => layers.push((input, output, size, 1)),
    };
    for (level, &width) in widths.iter().enumerate() {
        let level_size = size >> level;
        add(if level == 0 { config.features.channels() } else { widths[level - 1] }, width, level_size);
        if level == 0 {
            add(width, width, level_size);
        }
        for _ in 0..2 + config.recurrent_convs {
            add(width, width, level_size);
        }
    }
    add(*widths.last().unwrap(), config.bottleneck_width, size >> widths.len());
    for (level, &width) in widths.iter().enumerate() {
        let below = widths.get(level + 1).copied().unwrap_or(config.bottleneck_width);
        add(below, width, size >> level);
        add(width, width, size >> level);
        add(width, width, size >> level);
    }
    add(widths[0], 3, size);
    layers
}

fn seconds(repeats: usize, mut run: impl FnMut()) -> f64 {
    run();
    let started = Instant::now();
    for _ in 0..repeats {
        run();
    }
    started.elapsed().as_secs_f64() / repeats as f64
}

/// `iterations` times 16 independent 16-lane FMAs, in assembly so that the
/// compiler cannot spill or reorder them: 16 chains cover the latency of two
/// FMA units.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn fma_loop(iterations: usize) {
    // SAFETY: only registers named as clobbered are written; the CPU has
    // AVX-512 (the caller checks).
    unsafe {
        std::arch::asm!(
            "vxorps zmm30, zmm30, zmm30",
            "vxorps zmm31, zmm31, zmm31",
            "2:",
            "vfmadd231ps zmm0, zmm30, zmm31",
            "vfmadd231ps zmm1, zmm30, zmm31",
            "vfmadd231ps zmm2, zmm30, zmm31",
            "vfmadd231ps zmm3, zmm30, zmm31",
            "vfmadd231ps zmm4, zmm30, zmm31",
            "vfmadd231ps zmm5, zmm30, zmm31",
            "vfmadd231ps zmm6, zmm30, zmm31",
            "vfmadd231ps zmm7, zmm30, zmm31",
            "vfmadd231ps zmm8, zmm30, zmm31",
            "vfmadd231ps zmm9, zmm30, zmm31",
            "vfmadd231ps zmm10, zmm30, zmm31",
            "vfmadd231ps zmm11, zmm30, zmm31",
            "vfmadd231ps zmm12, zmm30, zmm31",
            "vfmadd231ps zmm13, zmm30, zmm31",
            "vfmadd231ps zmm14, zmm30, zmm31",
            "vfmadd231ps zmm15, zmm30, zmm31",
            "dec {n}",
            "jnz 2b",
            n = inout(reg) iterations => _,
            out("zmm0") _, out("zmm1") _, out("zmm2") _, out("zmm3") _,
            out("zmm4") _, out("zmm5") _, out("zmm6") _, out("zmm7") _,
            out("zmm8") _, out("zmm9") _, out("zmm10") _, out("zmm11") _,
            out("zmm12") _, out("zmm13") _, out("zmm14") _, out("zmm15") _,
            out("zmm30") _, out("zmm31") _,
            options(nostack),
        );
    }
}

/// The f32 FMA peak in GFLOP/s on the thread pool's threads, or `None`
/// without AVX-512.
fn fma_peak() -> Option<f64> {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        let threads = rayon::current_num_threads();
        let iterations = 200_000_000;
        let started = Instant::now();
        rayon::broadcast(|_| {
            // SAFETY: the CPU has AVX-512 (checked above).
            unsafe { fma_loop(iterations) }
        });
        let flops = (threads * iterations * 16 * 16 * 2) as f64;
        return Some(flops / started.elapsed().as_secs_f64() / 1e9);
    }
    None
}

fn main() {
    let threads = argument("--threads", 0);
    if threads > 0 {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build_global().expect("thread pool");
    }
    let repeats = argument("--repeats", 3);
    let (batch, size, frames_per_step) = (4, 128, 7);
    let config = NetworkConfig::default();
    println!("{} threads, batch {batch} x {size}x{size}, mean of {repeats}", rayon::current_num_threads());
    println!(
        "{:>4} {:>4} {:>5} {:>5} | {:>9} {:>7} | {:>9} {:>7} | {:>9} {:>7} | {:>8}",
        "in", "out", "size", "uses", "forward", "GFLOP/s", "input gr", "GFLOP/s", "weight gr", "GFLOP/s", "s/step"
    );
    let mut totals = [0.0f64; 3];
    let mut total_flops = 0.0;
    for (index, (input, output, image_size, uses)) in layers(&config, size).into_iter().enumerate() {
        let seed = 10 * index as u64;
        let dims = [batch, image_size, image_size, input];
        let x = values(dims.iter().product(), seed);
        let grad = values(batch * image_size * image_size * output, seed + 1);
        let weight = values(output * input * 9, seed + 2);
        let bias = vec![0.0f32; output];
        let packed = PackedWeights::new(&weight, output, input);
        let adjoint = PackedWeights::adjoint(&weight, output, input);
        let zero = vec![0.0f32; input];
        let forward = seconds(repeats, || {
            std::hint::black_box(kernels::forward(
                &[Part { image: Image::new(&x, dims), weights: &packed }],
                &bias,
                0.01,
            ));
        });
        let grad_dims = [batch, image_size, image_size, output];
        let input_grad = seconds(repeats, || {
            let parts = [Part { image: Image::new(&grad, grad_dims), weights: &adjoint }];
            std::hint::black_box(kernels::forward(&parts, &zero, 1.0));
        });
        let weight_grad = seconds(repeats, || {
            std::hint::black_box(kernels::weight_grad(Image::new(&x, dims), &grad, output));
        });
        let flops = 2.0 * 9.0 * (input * output * batch * image_size * image_size) as f64;
        let rate = |s: f64| flops / s / 1e9;
        let per_step = (frames_per_step * uses) as f64;
        for (total, s) in totals.iter_mut().zip([forward, input_grad, weight_grad]) {
            *total += s * per_step;
        }
        total_flops += 3.0 * flops * per_step;
        println!(
            "{input:>4} {output:>4} {image_size:>5} {uses:>5} | {forward:>9.5} {:>7.1} | {input_grad:>9.5} {:>7.1} | {weight_grad:>9.5} {:>7.1} | {:>8.3}",
            rate(forward),
            rate(input_grad),
            rate(weight_grad),
            (forward + input_grad + weight_grad) * per_step
        );
    }
    let sum: f64 = totals.iter().sum();
    println!(
        "per training step ({frames_per_step} frames): forward {:.2} s, input gradients {:.2} s, weight gradients {:.2} s; {sum:.2} s, {:.1} GFLOP/s (the first layer's input gradient, which training skips, included)",
        totals[0],
        totals[1],
        totals[2],
        total_flops / sum / 1e9
    );
    match fma_peak() {
        Some(peak) => println!(
            "f32 FMA peak of {} threads: {peak:.1} GFLOP/s; the kernels reach {:.0}% of it",
            rayon::current_num_threads(),
            100.0 * total_flops / sum / 1e9 / peak
        ),
        None => println!("f32 FMA peak: not measured (no AVX-512)"),
    }
}
