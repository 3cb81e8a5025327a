//! Rays per second of the BVH traversal alone, on rays read from a file, so
//! that it can be timed against another tracer on the very same rays
//! (`bench/trace_rays.py` times Mitsuba's Embree on them and runs this):
//!
//!     cargo bench -p render --bench rays -- SCENE RAYS [--threads 2] [--repeats 3]
//!
//! RAYS holds little-endian f32 sextuples: origin, then unit direction. It
//! prints M rays/s for closest hits and for occlusion tests over the whole
//! file, medians of `--repeats` after an untimed pass, and how many rays hit,
//! for comparing with the other tracer's count.

use std::path::{Path, PathBuf};
use std::time::Instant;

use glam::Vec3;
use rayon::prelude::*;
use render::bvh::Bvh;
use scene::Scene;

struct Options {
    scene: PathBuf,
    rays: PathBuf,
    threads: usize,
    repeats: usize,
}

fn options() -> Result<Options, String> {
    let mut paths = Vec::new();
    let (mut threads, mut repeats) = (2, 3);
    let mut args = std::env::args().skip(1).filter(|arg| arg != "--bench");
    while let Some(arg) = args.next() {
        let mut number = || -> Result<usize, String> {
            let text = args.next().ok_or(format!("{arg} needs a value"))?;
            text.parse()
                .ok()
                .filter(|&n| n >= 1)
                .ok_or(format!("{arg} must be a whole number of at least 1, got {text}"))
        };
        match arg.as_str() {
            "--threads" => threads = number()?,
            "--repeats" => repeats = number()?,
            // `cargo bench` runs this in crates/render; a relative path is
            // meant from the workspace root, where the commands are typed.
            path if !path.starts_with("--") => {
                paths.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(path))
            }
            other => return Err(format!("unknown option {other}")),
        }
    }
    let [scene, rays] = <[PathBuf; 2]>::try_from(paths).map_err(|_| "give a scene and a rays file".to_string())?;
    Ok(Options { scene, rays, threads, repeats })
}

/// The largest rays file read: 4 GiB, 179 M rays.
const MAX_RAYS_BYTES: u64 = 1 << 32;

fn read_rays(path: &Path) -> Result<Vec<(Vec3, Vec3)>, String> {
    let bytes = files::read(path, MAX_RAYS_BYTES).map_err(|err| err.to_string())?;
    const RAY_BYTES: usize = 6 * 4;
    if bytes.is_empty() || bytes.len() % RAY_BYTES != 0 {
        return Err(format!("{}: {} bytes, not a whole number of 24-byte rays", path.display(), bytes.len()));
    }
    let rays = bytes
        .chunks_exact(RAY_BYTES)
        .map(|ray| {
            let value = |i: usize| f32::from_le_bytes(ray[4 * i..4 * i + 4].try_into().expect("four bytes"));
            (Vec3::new(value(0), value(1), value(2)), Vec3::new(value(3), value(4), value(5)))
        })
        .collect::<Vec<_>>();
    match rays.iter().position(|(origin, direction)| !origin.is_finite() || !direction.is_normalized()) {
        Some(index) => Err(format!(
            "{}: ray {index} has a non-finite origin or a direction of length other than 1",
            path.display()
        )),
        None => Ok(rays),
    }
}

/// The median rate of `repeats` timed passes of `trace` over `rays`, after
/// an untimed one, and how many rays `trace` found hitting.
fn rate(rays: &[(Vec3, Vec3)], repeats: usize, trace: impl Fn(Vec3, Vec3) -> bool + Sync) -> (f64, usize) {
    let pass = || rays.par_chunks(4096).map(|chunk| chunk.iter().filter(|&&(o, d)| trace(o, d)).count()).sum::<usize>();
    let hits = pass();
    let mut rates: Vec<f64> = (0..repeats)
        .map(|_| {
            let start = Instant::now();
            pass();
            rays.len() as f64 / start.elapsed().as_secs_f64()
        })
        .collect();
    rates.sort_by(f64::total_cmp);
    (rates[rates.len() / 2], hits)
}

fn run() -> Result<(), String> {
    let options = options()?;
    rayon::ThreadPoolBuilder::new().num_threads(options.threads).build_global().map_err(|err| err.to_string())?;
    let scene = Scene::load(&options.scene).map_err(|err| err.to_string())?;
    let rays = read_rays(&options.rays)?;
    let bvh = Bvh::build(&scene);
    let (closest, hits) = rate(&rays, options.repeats, |o, d| bvh.closest_hit(&scene, o, d, f32::INFINITY).is_some());
    let (occluded, blocked) = rate(&rays, options.repeats, |o, d| bvh.occluded(&scene, o, d, f32::INFINITY));
    println!(
        "{} rays, {} threads: closest hit {:.2} M rays/s ({hits} hit), occlusion {:.2} M rays/s ({blocked} blocked)",
        rays.len(),
        options.threads,
        closest / 1e6,
        occluded / 1e6
    );
    Ok(())
}

fn main() {
    if let Err(message) = run() {
        eprintln!("error: {message}");
        std::process::exit(2);
    }
}
