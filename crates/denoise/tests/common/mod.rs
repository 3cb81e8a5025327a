//! Shared by several test binaries, each of which uses only part of it.
#![allow(dead_code)]

//! Small synthetic data sets written directly as npy arrays and a manifest.

use std::path::Path;

use dataset::Manifest;
use dataset::npy::ArrayWriter;

pub struct Pixel {
    pub color: [f32; 3],
    pub albedo: [f32; 3],
    pub normal: [f32; 3],
}

/// Writes a data set of `frames` frames of `width` x `height` pixels whose
/// values `pixel(t, y, x)` gives.
pub fn write_dataset(
    dir: &Path,
    frames: usize,
    width: usize,
    height: usize,
    seed: u64,
    pixel: impl Fn(usize, usize, usize) -> Pixel,
) {
    std::fs::create_dir_all(dir).unwrap();
    let shape = [frames as u64, height as u64, width as u64, 3];
    let mut writers =
        ["color.npy", "albedo.npy", "normal.npy"].map(|name| ArrayWriter::create(&dir.join(name), shape).unwrap());
    for t in 0..frames {
        let mut buffers = [Vec::new(), Vec::new(), Vec::new()];
        for y in 0..height {
            for x in 0..width {
                let p = pixel(t, y, x);
                buffers[0].extend(p.color);
                buffers[1].extend(p.albedo);
                buffers[2].extend(p.normal);
            }
        }
        for (writer, buffer) in writers.iter_mut().zip(&buffers) {
            writer.write_frame(buffer).unwrap();
        }
    }
    for writer in writers {
        writer.finish().unwrap();
    }
    let manifest = Manifest {
        format_version: dataset::FORMAT_VERSION,
        scene: "synthetic".into(),
        scene_digest: "synthetic".into(),
        camera: "synthetic".into(),
        camera_digest: "synthetic".into(),
        spp: 1,
        seed,
        max_bounces: 1,
        width,
        height,
        frames: 0..frames as u32,
        renderer: "test".into(),
        demodulation_epsilon: dataset::modulation::DEFAULT_EPSILON,
        nonfinite_values: 0,
        source: "synthetic".into(),
        guides: None,
        prefiltered: None,
        accumulation: None,
    };
    std::fs::write(dir.join(dataset::MANIFEST), serde_json::to_string_pretty(&manifest).unwrap()).unwrap();
}

/// A cheap deterministic hash to [0, 1).
pub fn hash01(a: usize, b: usize, c: usize, seed: u64) -> f32 {
    let mut h = (a as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (b as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (c as u64).wrapping_mul(0x1656_67B1_9E37_79F9)
        ^ seed.wrapping_mul(0x27D4_EB2F_1656_67C5);
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 29;
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// `count` values in [-0.5, 0.5) from a linear congruential generator.
pub fn signed_values(count: usize, seed: u64) -> Vec<f32> {
    let mut state = seed;
    (0..count)
        .map(|_| {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        })
        .collect()
}
