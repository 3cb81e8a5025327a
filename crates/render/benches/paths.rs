//! Paths per second of the render core alone: one frame of a scene from its
//! own camera, rendered `--repeats` times after an untimed one, without the
//! CLI, the frame files or the rest of the workspace (so that a change to the
//! renderer rebuilds and profiles in seconds).
//!
//!     cargo bench -p render --bench paths -- scenes/cornell-box [--size 256] [--spp 64]
//!         [--bounces 1] [--threads 2] [--repeats 3] [--materials full|diffuse]
//!         [--lockstep baseline8|avx2x8|avx2x16|avx512x16]
//!
//! `--lockstep` picks how paths are traced side by side (`Lockstep::preferred`
//! by default); the line says which ran.
//!
//! `bench/paths_per_second.py` is the comparison with Mitsuba; this is its
//! sppkit half, for profiling (`--profile profiling` keeps the symbols). It
//! prints a digest of the frame's bits, so that a change that must keep the
//! pixels can be checked to keep them.

use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicU64;
use std::time::Instant;

use frames::Materials;
use render::camera::Camera;
use render::{Lockstep, RenderSettings, Renderer};

struct Options {
    scene: PathBuf,
    size: u32,
    spp: u32,
    bounces: u32,
    threads: usize,
    repeats: usize,
    materials: Materials,
    lockstep: Lockstep,
}

fn options() -> Result<Options, String> {
    let mut options = Options {
        scene: PathBuf::new(),
        size: 256,
        spp: 64,
        bounces: 1,
        threads: 2,
        repeats: 3,
        materials: Materials::Full,
        lockstep: Lockstep::preferred(),
    };
    let mut args = std::env::args().skip(1).filter(|arg| arg != "--bench");
    while let Some(arg) = args.next() {
        let mut value = || args.next().ok_or(format!("{arg} needs a value"));
        let mut number = |least: u32| -> Result<u32, String> {
            let text = value()?;
            text.parse()
                .ok()
                .filter(|&n| n >= least)
                .ok_or(format!("{arg} must be a whole number of at least {least}, got {text}"))
        };
        match arg.as_str() {
            "--size" => options.size = number(1)?,
            "--spp" => options.spp = number(1)?,
            "--bounces" => options.bounces = number(0)?,
            "--threads" => options.threads = number(1)? as usize,
            "--repeats" => options.repeats = number(1)? as usize,
            "--materials" => {
                options.materials = match value()?.as_str() {
                    "full" => Materials::Full,
                    "diffuse" => Materials::Diffuse,
                    other => return Err(format!("--materials must be full or diffuse, got {other}")),
                }
            }
            "--lockstep" => {
                let name = value()?;
                let supported = Lockstep::supported();
                options.lockstep = Lockstep::from_name(&name)
                    .filter(|lockstep| supported.contains(lockstep))
                    .ok_or(format!("--lockstep {name}: not one of this processor's {supported:?}"))?;
            }
            // `cargo bench` runs this in crates/render; a relative path is
            // meant from the workspace root, where the commands are typed.
            scene if !scene.starts_with("--") => {
                options.scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(scene)
            }
            other => return Err(format!("unknown option {other}")),
        }
    }
    if options.scene.as_os_str().is_empty() {
        return Err("give a scene (a folder, OBJ or glTF)".into());
    }
    Ok(options)
}

/// A hash of every bit of the frame's buffers: equal digests, equal frames
/// (to compare a change of the renderer that must not change its pixels).
fn frame_digest(frame: &frames::Frame) -> u64 {
    let mut hasher = std::hash::DefaultHasher::new();
    let buffers = [&frame.color, &frame.albedo, &frame.normal];
    for value in buffers.into_iter().flatten().flatten().chain(&frame.depth) {
        value.to_bits().hash(&mut hasher);
    }
    hasher.finish()
}

fn main() {
    if let Err(problem) = run() {
        eprintln!("error: {problem}");
        std::process::exit(2);
    }
}

fn run() -> Result<(), String> {
    let options = options()?;
    rayon::ThreadPoolBuilder::new().num_threads(options.threads).build_global().map_err(|err| err.to_string())?;
    let scene = scene::Scene::load(&options.scene).map_err(|err| err.to_string())?;
    let start = Instant::now();
    let renderer = Renderer::new(&scene).with_lockstep(options.lockstep);
    let build = start.elapsed().as_secs_f64();
    let camera = Camera::new(scene.camera_path().at(0), options.size, options.size);
    let settings = RenderSettings {
        width: options.size,
        height: options.size,
        spp: options.spp,
        seed: 1,
        max_bounces: options.bounces,
        aovs_only: false,
        materials: options.materials,
        masking: Default::default(),
    };
    let paths = f64::from(options.size) * f64::from(options.size) * f64::from(options.spp);
    let untimed = renderer.render_frame(&camera, 0, &settings, &AtomicU64::new(0));
    let mut rates: Vec<f64> = (0..options.repeats)
        .map(|_| {
            let start = Instant::now();
            renderer.render_frame(&camera, 0, &settings, &AtomicU64::new(0));
            paths / start.elapsed().as_secs_f64()
        })
        .collect();
    rates.sort_by(f64::total_cmp);
    let listed: Vec<String> = rates.iter().map(|rate| format!("{:.3}", rate / 1e6)).collect();
    println!(
        "{}: {} triangles, BVH and lights {build:.3} s; {} threads, {}: {} M paths/s (median {:.3}), \
         {:.3} rays a path; frame bits {:016x}",
        options.scene.display(),
        scene.triangles.len(),
        options.threads,
        options.lockstep,
        listed.join(", "),
        rates[rates.len() / 2] / 1e6,
        untimed.rays as f64 / paths,
        frame_digest(&untimed.frame)
    );
    Ok(())
}
