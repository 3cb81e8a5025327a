//! Procedural albedo textures, deterministic (hashed value noise), as sRGB PNGs.

use std::path::Path;

use anyhow::{Context, Result};
use image::{Rgb, RgbImage, Rgba, RgbaImage};

const SIZE: u32 = 256;

fn hash(x: i64, y: i64, seed: u64) -> f32 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F) ^ seed;
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// Tileable value noise in [0, 1] with `octaves` octaves from `cells` cells across.
fn noise(u: f32, v: f32, cells: u32, octaves: u32, seed: u64) -> f32 {
    let (mut total, mut amplitude, mut weight, mut cells) = (0.0, 1.0, 0.0, cells as i64);
    for octave in 0..octaves {
        let (x, y) = (u * cells as f32, v * cells as f32);
        let (x0, y0) = (x.floor() as i64, y.floor() as i64);
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
        let at = |i: i64, j: i64| hash(i.rem_euclid(cells), j.rem_euclid(cells), seed + octave as u64);
        let top = at(x0, y0) + (at(x0 + 1, y0) - at(x0, y0)) * sx;
        let bottom = at(x0, y0 + 1) + (at(x0 + 1, y0 + 1) - at(x0, y0 + 1)) * sx;
        total += amplitude * (top + (bottom - top) * sy);
        weight += amplitude;
        amplitude *= 0.5;
        cells *= 2;
    }
    total / weight
}

fn to_byte(linear: f32) -> u8 {
    let v = linear.clamp(0.0, 1.0);
    let encoded = if v <= 0.0031308 { 12.92 * v } else { 1.055 * v.powf(1.0 / 2.4) - 0.055 };
    (encoded * 255.0).round() as u8
}

fn save_rgb(path: &Path, pixel: impl Fn(f32, f32) -> [f32; 3]) -> Result<()> {
    let image = RgbImage::from_fn(SIZE, SIZE, |x, y| {
        let (u, v) = ((x as f32 + 0.5) / SIZE as f32, (y as f32 + 0.5) / SIZE as f32);
        Rgb(pixel(u, v).map(to_byte))
    });
    let staged = files::StagedFile::new(path)?;
    image.save(staged.path()).with_context(|| format!("writing {}", path.display()))?;
    Ok(staged.commit()?)
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    std::array::from_fn(|i| a[i] + (b[i] - a[i]) * t)
}

fn scale(c: [f32; 3], s: f32) -> [f32; 3] {
    c.map(|v| v * s)
}

/// Plaster or stone: a base colour with soft mottling.
pub fn plaster(path: &Path, base: [f32; 3], seed: u64) -> Result<()> {
    save_rgb(path, |u, v| scale(base, 0.85 + 0.3 * noise(u, v, 8, 5, seed)))
}

/// Wood grain: stripes along u, distorted by noise.
pub fn wood(path: &Path, seed: u64) -> Result<()> {
    let (light, dark) = ([0.45, 0.27, 0.12], [0.22, 0.11, 0.05]);
    save_rgb(path, |u, v| {
        let ring = (v * 24.0 + 3.0 * noise(u, v, 4, 3, seed)).fract();
        mix(light, dark, (ring * std::f32::consts::TAU).sin() * 0.5 + 0.5)
    })
}

/// Square tiles of two colours with dark grout.
pub fn tiles(path: &Path, a: [f32; 3], b: [f32; 3], count: u32, seed: u64) -> Result<()> {
    save_rgb(path, |u, v| {
        let (x, y) = (u * count as f32, v * count as f32);
        let grout = x.fract() < 0.04 || y.fract() < 0.04;
        if grout {
            return [0.08, 0.08, 0.08];
        }
        let checker = (x.floor() as i32 + y.floor() as i32) % 2 == 0;
        scale(if checker { a } else { b }, 0.8 + 0.35 * noise(u, v, 16, 3, seed))
    })
}

/// A chalkboard: dark green with pale scribbled lines.
pub fn chalkboard(path: &Path, seed: u64) -> Result<()> {
    save_rgb(path, |u, v| {
        let line = ((v * 12.0).fract() - 0.5).abs() < 0.03 && noise(u, v, 12, 2, seed) > 0.45 && u > 0.08 && u < 0.9;
        if line { [0.7, 0.7, 0.65] } else { scale([0.04, 0.09, 0.06], 0.8 + 0.4 * noise(u, v, 8, 4, seed)) }
    })
}

/// Book spines: vertical bands of assorted colours.
pub fn books(path: &Path, seed: u64) -> Result<()> {
    let palette =
        [[0.5, 0.08, 0.06], [0.1, 0.2, 0.45], [0.08, 0.3, 0.1], [0.6, 0.5, 0.1], [0.3, 0.3, 0.3], [0.55, 0.3, 0.1]];
    save_rgb(path, |u, v| {
        let band = (u * 20.0).floor() as i64;
        let colour = palette[(hash(band, 0, seed) * palette.len() as f32) as usize % palette.len()];
        let label = (v - 0.3).abs() < 0.05;
        scale(if label { [0.8, 0.75, 0.6] } else { colour }, 0.85 + 0.2 * noise(u, v, 32, 2, seed))
    })
}

/// Woven fabric: stripes of a colour and its darker shade.
pub fn fabric(path: &Path, colour: [f32; 3], seed: u64) -> Result<()> {
    save_rgb(path, |u, v| {
        let stripe = ((u * 10.0).floor() as i32) % 2 == 0;
        let weave = 0.9 + 0.1 * (((u * 200.0).floor() as i32 + (v * 200.0).floor() as i32) % 2) as f32;
        scale(colour, if stripe { 1.0 } else { 0.6 } * weave * (0.9 + 0.2 * noise(u, v, 8, 2, seed)))
    })
}

/// A leaf with an alpha mask: an ellipse with a midrib, transparent outside.
pub fn leaf(path: &Path, colour: [f32; 3], seed: u64) -> Result<()> {
    let image = RgbaImage::from_fn(SIZE, SIZE, |x, y| {
        let (u, v) = ((x as f32 + 0.5) / SIZE as f32, (y as f32 + 0.5) / SIZE as f32);
        // v = 0 is the tip, v = 1 the stem.
        let half_width = 0.42 * (std::f32::consts::PI * v).sin().max(0.0).powf(0.8);
        let inside = (u - 0.5).abs() < half_width;
        let rib = (u - 0.5).abs() < 0.015;
        let shade = 0.75 + 0.35 * noise(u, v, 8, 3, seed);
        let rgb = if rib { scale(colour, 1.4) } else { scale(colour, shade) };
        Rgba([to_byte(rgb[0]), to_byte(rgb[1]), to_byte(rgb[2]), if inside { 255 } else { 0 }])
    });
    let staged = files::StagedFile::new(path)?;
    image.save(staged.path()).with_context(|| format!("writing {}", path.display()))?;
    Ok(staged.commit()?)
}
