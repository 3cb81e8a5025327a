//! End-to-end tests: the real `sppkit` executable run in a temporary folder.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use frames::{Frame, FrameInfo};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn cornell_box() -> PathBuf {
    repo().join("scenes/cornell-box")
}

fn sppkit(args: &[&str], envs: &[(&str, &str)]) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_sppkit"));
    command.args(args).arg("--quiet");
    for (key, value) in envs {
        command.env(key, value);
    }
    command.output().expect("sppkit runs")
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

#[track_caller]
fn assert_success(output: &Output) {
    assert!(output.status.success(), "sppkit failed: {}", stderr(output));
}

#[track_caller]
fn assert_failure_mentioning(output: &Output, needle: &str) {
    assert!(!output.status.success(), "sppkit should have failed");
    let message = stderr(output);
    assert!(message.contains(needle), "error should mention `{needle}`: {message}");
    assert!(!message.contains("panicked"), "sppkit panicked: {message}");
}

use testing::skip;

/// Renders frames of `scene` into `out` with small settings.
fn render(scene: &Path, out: &Path, spp: u32, seed: u64, frames: &str, extra: &[&str]) -> Output {
    render_with_env(scene, out, spp, seed, frames, extra, &[])
}

fn render_with_env(
    scene: &Path,
    out: &Path,
    spp: u32,
    seed: u64,
    frames: &str,
    extra: &[&str],
    envs: &[(&str, &str)],
) -> Output {
    let spp = spp.to_string();
    let seed = seed.to_string();
    let mut args = vec![
        "render",
        "--scene",
        scene.to_str().unwrap(),
        "--width",
        "24",
        "--height",
        "20",
        "--spp",
        &spp,
        "--seed",
        &seed,
        "--frames",
        frames,
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    sppkit(&args, envs)
}

fn read_frame(dir: &Path, frame: u32) -> (Frame, FrameInfo) {
    Frame::read(&dir.join(format!("frame_{frame:05}.exr"))).expect("a readable frame")
}

fn flat(frame: &Frame) -> Vec<f64> {
    frame.color.iter().flat_map(|c| c.iter().map(|&v| v as f64)).collect()
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

#[test]
fn frames_have_the_contract_channels_header_and_unit_normals() {
    let dir = tempfile::tempdir().unwrap();
    assert_success(&render(&cornell_box(), dir.path(), 4, 9, "2..4", &[]));
    assert!(!dir.path().join("frame_00001.exr").exists());
    let (frame, info) = read_frame(dir.path(), 3);
    assert_eq!((frame.width, frame.height), (24, 20));
    assert_eq!((info.spp, info.seed, info.frame, info.max_bounces), (4, 9, 3, 1));
    assert!(info.scene.ends_with("scenes/cornell-box"), "{}", info.scene);
    assert!(info.camera.ends_with("camera.toml"), "{}", info.camera);
    for normal in &frame.normal {
        let length = normal.iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((length - 1.0).abs() < 1e-4, "normal {normal:?}");
    }
    for albedo in &frame.albedo {
        assert!(albedo.iter().all(|v| (0.0..=1.0).contains(v)));
    }
    assert!(frame.depth.iter().all(|d| d.is_finite() && *d >= 0.0));
    assert!(flat(&frame).iter().any(|&v| v > 0.0));
    // The camera moves: frames 2 and 3 differ in their depth buffers.
    let (frame2, _) = read_frame(dir.path(), 2);
    assert_ne!(frame2.depth, frame.depth);
}

#[test]
fn the_same_seed_gives_the_same_bits_on_one_thread_and_on_two() {
    let dir = tempfile::tempdir().unwrap();
    let (one, two, env) = (dir.path().join("one"), dir.path().join("two"), dir.path().join("env"));
    assert_success(&render(&cornell_box(), &one, 8, 5, "0..2", &["--threads", "1"]));
    assert_success(&render(&cornell_box(), &two, 8, 5, "0..2", &["--threads", "2"]));
    assert_success(&render_with_env(&cornell_box(), &env, 8, 5, "0..2", &[], &[("RAYON_NUM_THREADS", "1")]));
    // Pixels and header values are compared, not file bytes: the exr crate
    // writes header attributes in hash-map order, which varies per process.
    for frame in 0..2 {
        let reference = read_frame(&one, frame);
        assert!(read_frame(&two, frame) == reference, "frame {frame} differs between 1 and 2 threads");
        assert!(read_frame(&env, frame) == reference, "frame {frame} differs under RAYON_NUM_THREADS=1");
    }
}

#[test]
fn every_lockstep_the_processor_has_renders_the_same_bits_and_the_others_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let preferred = dir.path().join("preferred");
    assert_success(&render(&cornell_box(), &preferred, 8, 5, "0..1", &[]));
    let reference = read_frame(&preferred, 0);
    for lockstep in render::Lockstep::ALL {
        let (name, out) = (lockstep.name(), dir.path().join(lockstep.name()));
        let output = render(&cornell_box(), &out, 8, 5, "0..1", &["--lockstep", &name]);
        if lockstep.is_supported() {
            assert_success(&output);
            assert!(read_frame(&out, 0) == reference, "--lockstep {name} renders other bits");
        } else {
            assert_failure_mentioning(&output, &format!("lockstep {name}: this processor lacks its instructions"));
            assert!(!out.join("frame_00000.exr").exists(), "--lockstep {name} wrote a frame");
        }
    }
    let unknown = render(&cornell_box(), &dir.path().join("unknown"), 8, 5, "0..1", &["--lockstep", "avx1024"]);
    assert_failure_mentioning(&unknown, "`avx1024` is not a lockstep");
}

/// A camera that looks down at the floor, so that no pixel sees the light:
/// pixels on the light's edge have two-valued noise that would dominate any
/// correlation estimate.
const TOP_CAMERA: &str =
    "fov_y_deg = 60\n[[key]]\nframe = 0\nposition = [0.278, 0.5, 0.28]\nlook_at = [0.278, 0.0, 0.28]\nup = [0, 0, 1]\n";

#[test]
fn different_seeds_give_uncorrelated_noise() {
    // Noise images (a - b) and (c - d) from four independent seeds have zero
    // expected correlation; two renders with one seed are identical.
    let dir = tempfile::tempdir().unwrap();
    let camera = dir.path().join("top.toml");
    std::fs::write(&camera, TOP_CAMERA).unwrap();
    let images: Vec<Vec<f64>> = [1, 2, 3, 4, 1]
        .iter()
        .enumerate()
        .map(|(i, &seed)| {
            let out = dir.path().join(i.to_string());
            assert_success(&render(&cornell_box(), &out, 2, seed, "0..1", &["--camera", camera.to_str().unwrap()]));
            // Tonemapped, so that no single bright sample dominates the estimate.
            flat(&read_frame(&out, 0).0).iter().map(|v| v / (1.0 + v)).collect()
        })
        .collect();
    assert_eq!(images[0], images[4]);
    let difference = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x - y).collect::<Vec<_>>();
    let noise_ab = difference(&images[0], &images[1]);
    let noise_cd = difference(&images[2], &images[3]);
    let r = correlation(&noise_ab, &noise_cd);
    // 480 pixels whose channels share paths: the standard deviation of r
    // under independence is about 1/sqrt(480) = 0.046.
    assert!(r.abs() < 0.2, "correlation of independent noise images: {r}");
    assert!(correlation(&images[0], &images[1]) > 0.3, "renders of one scene must share the signal");
}

#[test]
fn an_interrupted_render_resumes_and_refuses_to_mix_settings() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("frames");
    assert_success(&render(&cornell_box(), &out, 2, 1, "0..2", &[]));
    let first = std::fs::read(out.join("frame_00000.exr")).unwrap();
    // A partial file left by a crash does not count as a frame.
    std::fs::write(out.join("frame_00002.partial.exr"), b"half a frame").unwrap();
    let output = render(&cornell_box(), &out, 2, 1, "0..3", &[]);
    assert_success(&output);
    assert!(stderr(&output).contains("2 frames already rendered"), "{}", stderr(&output));
    assert!(!out.join("frame_00002.partial.exr").exists());
    read_frame(&out, 2);
    assert_eq!(std::fs::read(out.join("frame_00000.exr")).unwrap(), first);

    assert_failure_mentioning(&render(&cornell_box(), &out, 4, 1, "0..3", &[]), "spp 2 vs 4");
    assert_eq!(std::fs::read(out.join("frame_00000.exr")).unwrap(), first, "a refused run must not touch frames");
    assert_success(&render(&cornell_box(), &out, 4, 1, "0..1", &["--force"]));
    assert_eq!(read_frame(&out, 0).1.spp, 4);
}

#[test]
fn frames_of_a_changed_scene_are_not_kept() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("box");
    std::fs::create_dir(&scene).unwrap();
    for name in ["cornell-box.obj", "cornell-box.mtl", "camera.toml"] {
        std::fs::copy(cornell_box().join(name), scene.join(name)).unwrap();
    }
    let out = dir.path().join("frames");
    assert_success(&render(&scene, &out, 1, 1, "0..1", &[]));
    let mtl = std::fs::read_to_string(scene.join("cornell-box.mtl")).unwrap();
    std::fs::write(scene.join("cornell-box.mtl"), mtl.replace("Kd 0.63 0.065 0.05", "Kd 0.1 0.6 0.6")).unwrap();
    assert_failure_mentioning(&render(&scene, &out, 1, 1, "0..1", &[]), "scene's files changed");
    let camera = std::fs::read_to_string(scene.join("camera.toml")).unwrap();
    std::fs::write(scene.join("camera.toml"), camera.replace("39.3", "45.0")).unwrap();
    assert_failure_mentioning(&render(&scene, &out, 1, 1, "0..1", &[]), "camera path changed");
    // --update re-renders exactly the stale frames.
    assert_success(&render(&scene, &out, 1, 1, "0..2", &["--update"]));
    let output = render(&scene, &out, 1, 1, "0..2", &["--update"]);
    assert_success(&output);
    assert!(stderr(&output).contains("2 frames already rendered"), "{}", stderr(&output));
}

#[test]
fn wrong_flags_are_refused_with_the_flag_named() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("frames");
    assert_failure_mentioning(&render(&cornell_box(), &out, 0, 1, "0..1", &[]), "--spp");
    assert_failure_mentioning(&render(&cornell_box(), &out, 1, 1, "5..2", &[]), "half-open");
    assert_failure_mentioning(&render(&cornell_box(), &out, 1, 1, "3..3", &[]), "half-open");
    assert_failure_mentioning(&render(&cornell_box(), &out, 1, 1, "zero..2", &[]), "--frames");
    assert_failure_mentioning(
        &render(&cornell_box(), &out, 1, 1, "0..1", &["--threads", "100000"]),
        "--threads must be between 1 and",
    );
    assert_failure_mentioning(
        &render(&cornell_box(), &out, 1, 1, "0..1", &["--threads", "0"]),
        "--threads must be between 1 and",
    );
    let output = sppkit(&["render", "--scene", "x", "--width", "8"], &[]);
    assert_eq!(output.status.code(), Some(2));
    assert!(!out.exists(), "nothing is written for refused flags");
}

#[test]
fn bad_scenes_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("frames");
    assert_failure_mentioning(&render(&dir.path().join("missing.obj"), &out, 1, 1, "0..1", &[]), "missing.obj");

    let malformed = dir.path().join("malformed.obj");
    std::fs::write(&malformed, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n").unwrap();
    assert_failure_mentioning(&render(&malformed, &out, 1, 1, "0..1", &[]), "malformed.obj");

    let nan = dir.path().join("nan.obj");
    std::fs::write(&nan, "v 0 0 0\nv 1 nan 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    assert_failure_mentioning(&render(&nan, &out, 1, 1, "0..1", &[]), "NaN");

    let empty = dir.path().join("empty.obj");
    std::fs::write(&empty, "# nothing\n").unwrap();
    assert_failure_mentioning(&render(&empty, &out, 1, 1, "0..1", &[]), "no triangles");

    let scene_dir = dir.path().join("scene");
    std::fs::create_dir(&scene_dir).unwrap();
    std::fs::write(scene_dir.join("a.obj"), "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    std::fs::write(scene_dir.join("camera.toml"), "fov_y_deg = 40\n[[key]]\nframe = 0\nposition = [0, 0, 1]\n")
        .unwrap();
    assert_failure_mentioning(&render(&scene_dir, &out, 1, 1, "0..1", &[]), "camera.toml");

    assert!(!out.exists(), "nothing is written for a scene that does not load");
}

#[test]
fn a_scene_without_emitters_warns_and_renders_black() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("dark.obj");
    std::fs::write(&scene, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let out = dir.path().join("frames");
    let output = render(&scene, &out, 2, 1, "0..1", &[]);
    assert_success(&output);
    assert!(stderr(&output).contains("no emitters"), "{}", stderr(&output));
    assert!(stderr(&output).contains("material library") || stderr(&output).contains("grey"));
    let (frame, info) = read_frame(&out, 0);
    assert!(flat(&frame).iter().all(|&v| v == 0.0));
    assert_eq!(info.camera, "default framing of the scene bounds");
}

#[test]
fn an_unwritable_output_folder_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let blocker = dir.path().join("not-a-folder");
    std::fs::write(&blocker, b"a file").unwrap();
    let out = blocker.join("frames");
    assert_failure_mentioning(&render(&cornell_box(), &out, 1, 1, "0..1", &[]), "not-a-folder");
}

#[test]
fn a_camera_file_overrides_the_scene_camera() {
    let dir = tempfile::tempdir().unwrap();
    let camera = dir.path().join("top.toml");
    std::fs::write(&camera, TOP_CAMERA).unwrap();
    let out = dir.path().join("frames");
    assert_success(&render(&cornell_box(), &out, 1, 1, "0..1", &["--camera", camera.to_str().unwrap()]));
    let (frame, info) = read_frame(&out, 0);
    assert_eq!(info.camera, camera.display().to_string());
    // Looking straight down from 0.5 m: the centre pixel sees the floor or a block top.
    let centre = frame.depth[10 * 24 + 12];
    assert!(centre > 0.1 && centre <= 0.5 + 1e-3, "depth {centre}");
    assert!(frame.normal[10 * 24 + 12][1] > 0.99);
}

/// The third-party Cornell boxes in ../shared/scenes-ext (not part of the repo).
fn shared_scene(name: &str) -> Option<PathBuf> {
    let path = repo().join("../shared/scenes-ext").join(name);
    if path.is_dir() {
        Some(path)
    } else {
        testing::skip_lacking(
            testing::SHARED_SCENES,
            &format!("{} is absent (../shared is not checked out here)", path.display()),
        );
        None
    }
}

#[test]
fn third_party_cornell_boxes_load_and_render_lit() {
    // McGuire's box is open towards +Z, where the default camera stands; the
    // measured box (in millimetres) is open towards -Z, so it gets the Cornell camera.
    let cornell_camera_mm =
        "fov_y_deg = 39.3\n[[key]]\nframe = 0\nposition = [278, 273, -800]\nlook_at = [278, 273, 0]\n";
    for (name, camera) in [("cornell-box-mcguire", None), ("cornell-box-tinyobjloader", Some(cornell_camera_mm))] {
        let Some(scene) = shared_scene(name) else { continue };
        let dir = tempfile::tempdir().unwrap();
        let camera_file = dir.path().join("camera.toml");
        let mut extra = Vec::new();
        if let Some(camera) = camera {
            std::fs::write(&camera_file, camera).unwrap();
            extra = vec!["--camera", camera_file.to_str().unwrap()];
        }
        let output = render(&scene, &dir.path().join("frames"), 4, 1, "0..1", &extra);
        assert_success(&output);
        assert!(!stderr(&output).contains("no emitters"), "{name}: {}", stderr(&output));
        let (frame, _) = read_frame(&dir.path().join("frames"), 0);
        let mean = flat(&frame).iter().sum::<f64>() / (frame.color.len() * 3) as f64;
        assert!(mean > 1e-3 && mean.is_finite(), "{name}: mean radiance {mean}");
    }
}

#[test]
fn dataset_build_and_stats_from_rendered_frames() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    assert_success(&render(&cornell_box(), &frames, 2, 3, "0..3", &[]));
    let ds = dir.path().join("ds");
    let output =
        sppkit(&["dataset", "build", "--frames", frames.to_str().unwrap(), "--out", ds.to_str().unwrap()], &[]);
    assert_success(&output);
    assert!(stderr(&output).contains("packed frames 0..3"), "{}", stderr(&output));

    let stats_dir = dir.path().join("stats");
    let output = sppkit(&["dataset", "stats", ds.to_str().unwrap(), "--out", stats_dir.to_str().unwrap()], &[]);
    assert_success(&output);
    let csv = std::fs::read_to_string(stats_dir.join("stats.csv")).unwrap();
    let row: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    let number = |i: usize| row[i].parse::<f64>().unwrap();
    // The same statistics computed here from the EXR frames.
    let values: Vec<f64> = (0..3).flat_map(|f| flat(&read_frame(&frames, f).0)).collect();
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    let max = values.iter().cloned().fold(f64::MIN, f64::max);
    assert_eq!((row[1], row[2]), ("2", "3"));
    assert_eq!(number(3), values.iter().cloned().fold(f64::MAX, f64::min));
    assert_eq!(number(4), max);
    assert!((number(5) - mean).abs() < 1e-9 * mean.abs().max(1.0));
    assert!((number(6) - variance).abs() < 1e-9 * variance.max(1.0));
    let mut sorted = values.clone();
    sorted.sort_by(f64::total_cmp);
    let p999 = sorted[(0.999 * n).ceil() as usize - 1];
    assert!((number(7) - p999).abs() <= 0.003 * p999, "p99.9 {} vs {p999}", number(7));
    assert!(std::fs::read_to_string(stats_dir.join("stats.md")).unwrap().contains("| 99.9th percentile |"));
    let png = std::fs::read(stats_dir.join("histogram-ds.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");

    let missing = dir.path().join("missing");
    let output = sppkit(&["dataset", "stats", missing.to_str().unwrap()], &[]);
    assert_failure_mentioning(&output, "missing");

    // `render --dataset` packs the same frames into the same arrays.
    let direct = dir.path().join("direct");
    assert_success(&render(&cornell_box(), &frames, 2, 3, "0..3", &["--dataset", direct.to_str().unwrap()]));
    assert_eq!(std::fs::read(direct.join("color.npy")).unwrap(), std::fs::read(ds.join("color.npy")).unwrap());
}

#[test]
fn metrics_of_exr_images_and_their_bad_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let (noisy, clean) = (dir.path().join("noisy"), dir.path().join("clean"));
    assert_success(&render(&cornell_box(), &noisy, 2, 1, "0..1", &[]));
    assert_success(&render(&cornell_box(), &clean, 32, 2, "0..1", &[]));
    let (a, b) = (noisy.join("frame_00000.exr"), clean.join("frame_00000.exr"));
    let json = |output: &Output| -> serde_json::Value { serde_json::from_slice(&output.stdout).unwrap() };

    let output = sppkit(&["metrics", a.to_str().unwrap(), b.to_str().unwrap(), "--json"], &[]);
    assert_success(&output);
    let scores = json(&output);
    let psnr = scores["psnr"].as_f64().unwrap();
    assert!(psnr > 5.0 && psnr < 60.0, "{scores}");
    assert!((scores["rmse"].as_f64().unwrap() - 10f64.powf(-psnr / 20.0)).abs() < 1e-9, "RMSE and PSNR agree");
    let output = sppkit(&["metrics", a.to_str().unwrap(), a.to_str().unwrap(), "--json"], &[]);
    assert_success(&output);
    let identical = json(&output);
    assert_eq!(identical["psnr"], "inf");
    assert_eq!((identical["ssim"].as_f64(), identical["ssim_global"].as_f64()), (Some(1.0), Some(1.0)));

    // NaN never becomes a good score.
    let (mut frame, info) = read_frame(&noisy, 0);
    frame.color[5][0] = f32::NAN;
    let nan = dir.path().join("nan.exr");
    frame.write(&nan, &info).unwrap();
    assert_failure_mentioning(&sppkit(&["metrics", nan.to_str().unwrap(), b.to_str().unwrap()], &[]), "NaN");
    let small = dir.path().join("small");
    let scene = cornell_box();
    let args = [
        "render",
        "--scene",
        scene.to_str().unwrap(),
        "--width",
        "8",
        "--height",
        "8",
        "--spp",
        "1",
        "--seed",
        "1",
        "--frames",
        "0..1",
        "--out",
        small.to_str().unwrap(),
    ];
    assert_success(&sppkit(&args, &[]));
    assert_failure_mentioning(
        &sppkit(&["metrics", small.join("frame_00000.exr").to_str().unwrap(), b.to_str().unwrap()], &[]),
        "8x8",
    );
    let missing = dir.path().join("missing.exr");
    assert_failure_mentioning(
        &sppkit(&["metrics", missing.to_str().unwrap(), b.to_str().unwrap()], &[]),
        "missing.exr",
    );
}

#[test]
fn eval_scores_a_noisy_data_set_against_its_reference_frame_by_frame() {
    let dir = tempfile::tempdir().unwrap();
    for (name, spp, seed) in [("noisy", 2, 1), ("clean", 32, 2)] {
        let frames = dir.path().join(format!("{name}-frames"));
        assert_success(&render(&cornell_box(), &frames, spp, seed, "0..3", &[]));
        let ds = dir.path().join(name);
        assert_success(&sppkit(
            &["dataset", "build", "--frames", frames.to_str().unwrap(), "--out", ds.to_str().unwrap()],
            &[],
        ));
    }
    let out = dir.path().join("eval.json");
    let (noisy, clean) = (dir.path().join("noisy"), dir.path().join("clean"));
    let args = [
        "eval",
        "--input",
        noisy.to_str().unwrap(),
        "--target",
        clean.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    assert_success(&sppkit(&args, &[]));
    let evaluation: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let frames = evaluation["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 3);
    let mean_psnr = frames.iter().map(|f| f["psnr"].as_f64().unwrap()).sum::<f64>() / 3.0;
    assert!((evaluation["mean"]["psnr"].as_f64().unwrap() - mean_psnr).abs() < 1e-9);
    assert!(evaluation["tpsnr"].as_f64().unwrap() > 0.0);
    // Each frame's score is what `metrics` gives for the same two EXR files.
    let metrics = sppkit(
        &[
            "metrics",
            dir.path().join("noisy-frames/frame_00001.exr").to_str().unwrap(),
            dir.path().join("clean-frames/frame_00001.exr").to_str().unwrap(),
            "--json",
        ],
        &[],
    );
    let scores: serde_json::Value = serde_json::from_slice(&metrics.stdout).unwrap();
    assert_eq!(frames[1]["frame"], 1);
    assert_eq!(frames[1]["psnr"], scores["psnr"]);
    assert_eq!(frames[1]["ssim"], scores["ssim"]);
    let model = dir.path().join("model");
    let mut with_model = args.to_vec();
    with_model.extend(["--model", model.to_str().unwrap()]);
    assert_failure_mentioning(&sppkit(&with_model, &[]), "is not a model folder");

    // Train a small network on the pair, then score it and denoise with it.
    let config = dir.path().join("train.toml");
    std::fs::write(
        &config,
        format!(
            "seed = 3\nloss = \"hdr\"\nepochs = 2\nbatches_per_epoch = 2\n\
             [schedule]\nlearning_rate = 0.001\nramp_up = true\n\
             [network]\nencoder_widths = [4, 6]\nbottleneck_width = 6\n\
             [batch]\ncrop = 16\nframes = 2\nsize = 1\n\
             [validation]\ninput = {noisy:?}\ntarget = {clean:?}\n\
             [[pairs]]\ninput = {noisy:?}\ntarget = {clean:?}\ntarget_kind = \"clean\"\n"
        ),
    )
    .unwrap();
    let train = ["train", "--config", config.to_str().unwrap(), "--out", model.to_str().unwrap()];
    assert_success(&sppkit(&train, &[]));
    let curves = std::fs::read_to_string(model.join("curves.csv")).unwrap();
    assert_eq!(curves.lines().count(), 4, "the device, the header and two epochs: {curves}");
    let again = sppkit(&train, &[]);
    assert_success(&again);
    assert!(String::from_utf8_lossy(&again.stderr).contains("already trained (2 epochs)"));

    let frames_out = dir.path().join("denoised");
    with_model.extend(["--frames-out", frames_out.to_str().unwrap()]);
    assert_success(&sppkit(&with_model, &[]));
    let scored: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert!(scored["scored"].as_str().unwrap().contains("epoch 2"));
    // The last epoch's validation row of curves.csv is the same computation as eval.
    let last = curves.lines().last().unwrap().split(',').collect::<Vec<_>>();
    let psnr: f64 = last[3].parse().unwrap();
    assert!((psnr - scored["mean"]["psnr"].as_f64().unwrap()).abs() < 1e-9, "{psnr} vs {}", scored["mean"]);
    let denoised = dir.path().join("denoise-out");
    let denoise = [
        "denoise",
        "--model",
        model.to_str().unwrap(),
        "--input",
        noisy.to_str().unwrap(),
        "--out",
        denoised.to_str().unwrap(),
    ];
    assert_success(&sppkit(&denoise, &[]));
    for frame in ["frame_00000.exr", "frame_00001.exr", "frame_00002.exr"] {
        let a = std::fs::read(frames_out.join(frame)).unwrap();
        let b = std::fs::read(denoised.join(frame)).unwrap();
        assert_eq!(a, b, "eval --frames-out and denoise write the same {frame}");
    }
    let bad_device = sppkit(&[&denoise[..], &["--device", "tpu"]].concat(), &[]);
    assert_failure_mentioning(&bad_device, "unknown device \"tpu\"");
}

/// Renders `frames` of the shipped courtyard at 64x64 along `camera` (its own
/// path by default) into `DIR/NAME-frames` and packs them into `DIR/NAME`,
/// albedo and normal taken from the frame folder `guides` (which may be the
/// one just rendered).
fn courtyard_dataset(
    dir: &Path,
    name: &str,
    (spp, seed): (u32, u64),
    frames: &str,
    camera: Option<&str>,
    guides: Option<&Path>,
) -> PathBuf {
    let scene = repo().join("scenes/courtyard");
    let frames_dir = dir.join(format!("{name}-frames"));
    let (spp, seed) = (spp.to_string(), seed.to_string());
    let mut args = vec!["render", "--scene", scene.to_str().unwrap(), "--width", "64", "--height", "64"];
    args.extend(["--spp", &spp, "--seed", &seed, "--frames", frames, "--out", frames_dir.to_str().unwrap()]);
    let camera_path = camera.map(|c| scene.join(c));
    if let Some(camera) = &camera_path {
        args.extend(["--camera", camera.to_str().unwrap()]);
    }
    assert_success(&sppkit(&args, &[]));
    let out = dir.join(name);
    let mut build = vec!["dataset", "build", "--frames", frames_dir.to_str().unwrap(), "--out", out.to_str().unwrap()];
    if let Some(guides) = guides {
        build.extend(["--guides", guides.to_str().unwrap()]);
    }
    assert_success(&sppkit(&build, &[]));
    out
}

#[test]
fn dataset_accumulate_brings_the_frames_nearer_the_reference_and_refuses_another_scene() {
    let dir = tempfile::tempdir().unwrap();
    let input = courtyard_dataset(dir.path(), "noisy", (1, 1), "0..6", None, None);
    let reference = courtyard_dataset(dir.path(), "reference", (64, 9), "0..6", None, None);
    let out = dir.path().join("accumulated");
    let scene = repo().join("scenes/courtyard");
    let accumulate = |scene: &Path, out: &Path| {
        sppkit(
            &[
                "dataset",
                "accumulate",
                "--input",
                input.to_str().unwrap(),
                "--scene",
                scene.to_str().unwrap(),
                "--window",
                "2",
                "--out",
                out.to_str().unwrap(),
            ],
            &[],
        )
    };
    assert_success(&accumulate(&scene, &out));
    let before = eval_psnr(&input, &reference, &[], &dir.path().join("input.json"));
    let after = eval_psnr(&out, &reference, &[], &dir.path().join("accumulated.json"));
    eprintln!("PSNR against 64 spp: the 1 spp input {before:.2} dB, accumulated over 2 frames either side {after:.2}");
    // Up to five frames a pixel along the courtyard's moving camera.
    assert!(after > before + 2.0, "accumulated {after:.2} dB against the input's {before:.2}");
    // Two copies estimate the noise of the target only where the input is a
    // copy like it: an accumulated one is not.
    let copy = courtyard_dataset(dir.path(), "noisy-b", (1, 2), "0..6", None, None);
    let variance = |input: &Path| {
        let out = dir.path().join(format!("{}-noisy-target.json", input.file_name().unwrap().to_string_lossy()));
        let (input, copy_str) = (input.to_str().unwrap(), copy.to_str().unwrap());
        let args = ["eval", "--noisy-target", "--input", input, "--target", copy_str, "--out", out.to_str().unwrap()];
        assert_success(&sppkit(&args, &[]));
        let scores: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        scores["target_variance"].as_f64()
    };
    assert!(variance(&input).is_some_and(|v| v > 0.0));
    assert_eq!(variance(&out), None, "an accumulated input says nothing of the copy's noise");
    let other = accumulate(&repo().join("scenes/cornell-box"), &dir.path().join("other"));
    assert!(!other.status.success() && stderr(&other).contains("was rendered from scene"), "{}", stderr(&other));
    assert!(!dir.path().join("other").exists());
}

/// The mean PSNR `eval` gives against `target`: the input itself, or what
/// `extra` flags name (e.g. `--outputs FILE`).
fn eval_psnr(input: &Path, target: &Path, extra: &[&str], out: &Path) -> f64 {
    let (input, target, out_str) = (input.to_str().unwrap(), target.to_str().unwrap(), out.to_str().unwrap());
    let mut args = vec!["eval", "--input", input, "--target", target, "--out", out_str];
    args.extend_from_slice(extra);
    assert_success(&sppkit(&args, &[]));
    let scores: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap();
    scores["mean"]["psnr"].as_f64().unwrap()
}

/// L_HDR, as `denoise::loss` defines it, of `output` against `target`
/// (de-modulated colour), over every value.
fn hdr_loss(output: &dataset::Dataset, target: &dataset::Dataset) -> f64 {
    let m = &output.manifest;
    let crop = dataset::Crop { frames: 0..m.frame_count(), rows: 0..m.height, columns: 0..m.width };
    let x = output.read_crop(dataset::Buffer::DemodulatedColor, &crop).unwrap();
    let y = target.read_crop(dataset::Buffer::DemodulatedColor, &crop).unwrap();
    let sum: f64 = x.iter().zip(&y).map(|(x, y)| f64::from((x - y).powi(2) / (x.abs() + 0.01).powi(2))).sum();
    sum / x.len() as f64
}

fn train_config(dir: &Path, name: &str, body: &str) -> PathBuf {
    let config = dir.join(format!("{name}.toml"));
    std::fs::write(&config, body).unwrap();
    let model = dir.join(name);
    assert_success(&sppkit(&["train", "--config", config.to_str().unwrap(), "--out", model.to_str().unwrap()], &[]));
    model
}

fn curve_column(model: &Path, column: &str) -> Vec<f64> {
    let curves = std::fs::read_to_string(model.join("curves.csv")).unwrap();
    let mut lines = curves.lines().filter(|line| !line.starts_with('#'));
    let index = lines.next().unwrap().split(',').position(|h| h == column).unwrap();
    lines.map(|line| line.split(',').nth(index).unwrap().parse().unwrap()).collect()
}

#[test]
fn lhdr_starts_near_its_converged_loss_on_real_renders() {
    let dir = tempfile::tempdir().unwrap();
    let guide_frames = dir.path().join("guides-frames");
    let guides = courtyard_dataset(dir.path(), "guides", (64, 7), "0..7", None, None);
    let input = courtyard_dataset(dir.path(), "input", (1, 3), "0..7", None, Some(&guide_frames));
    let target = courtyard_dataset(dir.path(), "target", (1, 4), "0..7", None, Some(&guide_frames));
    // What a perfect denoiser would score against the noisy target: the
    // 64 spp render stands in for the expected value.
    let converged = hdr_loss(&dataset::Dataset::open(&guides).unwrap(), &dataset::Dataset::open(&target).unwrap());
    let first_loss = |loss: &str, output_init: &str| {
        let body = format!(
            "seed = 1\nloss = \"{loss}\"\nepochs = 1\nbatches_per_epoch = 1\n\
             [schedule]\nlearning_rate = 0.0003\nramp_up = true\n\
             [network]\noutput_init = \"{output_init}\"\n\
             [batch]\ncrop = 64\nframes = 7\nsize = 2\n\
             [[pairs]]\ninput = {input:?}\ntarget = {target:?}\ntarget_kind = \"noisy\"\n"
        );
        curve_column(&train_config(dir.path(), &format!("{loss}-{output_init}"), &body), "loss")[0]
    };
    let default = first_loss("hdr", "target-mean");
    let he = first_loss("hdr", "he");
    let clamped = first_loss("hdr-clamped", "he");
    eprintln!("converged {converged:.3}, first L_HDR {default:.3} (He output layer {he:.3}, clamped {clamped:.1})");
    assert!(default < 3.0 * converged, "first L_HDR {default} vs converged {converged}");
    assert!(he < 30.0 * converged, "first L_HDR with the study's initialisation {he} vs converged {converged}");
    // The reading that clamps negative outputs at zero starts hundreds of times higher.
    assert!(clamped > 300.0 * converged, "first clamped L_HDR {clamped} vs converged {converged}");
}

#[test]
fn a_hundred_steps_of_lhdr_beat_the_noisy_input_with_clean_and_with_noisy_targets() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path();
    let guide_frames = path.join("guides-frames");
    let guides = courtyard_dataset(path, "guides", (64, 7), "0..16", None, None);
    let noisy_a = courtyard_dataset(path, "noisy-a", (1, 3), "0..16", None, Some(&guide_frames));
    let noisy_b = courtyard_dataset(path, "noisy-b", (1, 4), "0..16", None, Some(&guide_frames));
    // The validation path's reference is its own guide render.
    let (val_camera, val_guides) = (Some("camera-validation.toml"), path.join("val-ref-frames"));
    let val_ref = courtyard_dataset(path, "val-ref", (256, 1006), "0..4", val_camera, Some(&val_guides));
    let val_input = courtyard_dataset(path, "val-input", (1, 6), "0..4", val_camera, Some(&val_guides));
    let noisy_psnr = eval_psnr(&val_input, &val_ref, &[], &path.join("no-denoising.json"));
    // The demo's batch shape, the study's learning rate and schedule shape,
    // 10 epochs of 10 batches; clean targets are the 64 spp renders.
    for (name, target, kind) in [("noisy-target", &noisy_b, "noisy"), ("clean-target", &guides, "clean")] {
        let body = format!(
            "seed = 1\nloss = \"hdr\"\nepochs = 10\nbatches_per_epoch = 10\n\
             [schedule]\nlearning_rate = 0.0003\nramp_up = true\nramp_up_epochs = 0.33\n\
             [batch]\ncrop = 64\nframes = 4\nsize = 2\n\
             [validation]\ninput = {val_input:?}\ntarget = {val_ref:?}\n\
             [[pairs]]\ninput = {noisy_a:?}\ntarget = {target:?}\ntarget_kind = \"{kind}\"\n"
        );
        let psnr = curve_column(&train_config(path, name, &body), "val_psnr");
        let last = *psnr.last().unwrap();
        assert!(
            last > noisy_psnr + 1.0,
            "{name}: validation PSNR {last:.2} dB after 100 steps vs the input's {noisy_psnr:.2} dB ({psnr:?})"
        );
    }
}

#[test]
fn dataset_guides_replace_albedo_and_normal_and_must_show_the_same_frames() {
    let dir = tempfile::tempdir().unwrap();
    let (noisy, guides) = (dir.path().join("noisy"), dir.path().join("guides"));
    assert_success(&render(&cornell_box(), &noisy, 1, 1, "0..2", &[]));
    assert_success(&render(&cornell_box(), &guides, 16, 9, "0..2", &[]));
    let out = dir.path().join("data");
    let build = |guides: &Path| {
        sppkit(
            &[
                "dataset",
                "build",
                "--frames",
                noisy.to_str().unwrap(),
                "--guides",
                guides.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ],
            &[],
        )
    };
    assert_success(&build(&guides));
    let data = dataset::Dataset::open(&out).unwrap();
    let guide_record = data.manifest.guides.clone().expect("the manifest records the guides");
    assert_eq!((guide_record.spp, guide_record.seed), (16, 9));
    for frame in 0..2 {
        let (noisy_frame, _) = read_frame(&noisy, frame);
        let (guide_frame, _) = read_frame(&guides, frame);
        let crop = dataset::Crop { frames: frame as usize..frame as usize + 1, rows: 0..20, columns: 0..24 };
        let albedo = data.read_crop(dataset::Buffer::Albedo, &crop).unwrap();
        let normal = data.read_crop(dataset::Buffer::Normal, &crop).unwrap();
        let color = data.read_crop(dataset::Buffer::Color, &crop).unwrap();
        assert_eq!(albedo, guide_frame.albedo.as_flattened());
        assert_eq!(normal, guide_frame.normal.as_flattened());
        assert_eq!(color, noisy_frame.color.as_flattened(), "the colour stays the frames' own");
        assert_ne!(albedo, noisy_frame.albedo.as_flattened(), "a 1 spp albedo is not the 16 spp one");
    }
    drop(data);

    // Guides of another resolution, or missing a frame, are refused by name.
    let small = dir.path().join("small-guides");
    assert_success(&sppkit(
        &[
            "render",
            "--scene",
            cornell_box().to_str().unwrap(),
            "--width",
            "20",
            "--height",
            "20",
            "--spp",
            "4",
            "--seed",
            "9",
            "--frames",
            "0..2",
            "--out",
            small.to_str().unwrap(),
        ],
        &[],
    ));
    assert_failure_mentioning(&build(&small), "resolution 20x20 vs 24x20");
    let short = dir.path().join("short-guides");
    assert_success(&render(&cornell_box(), &short, 4, 9, "0..1", &[]));
    assert_failure_mentioning(&build(&short), "frame_00001.exr");
}

#[test]
fn eval_scores_another_denoisers_outputs_from_an_npy_array() {
    let dir = tempfile::tempdir().unwrap();
    let mut sets = Vec::new();
    for (name, spp, seed) in [("noisy", 1, 1), ("clean", 16, 2)] {
        let frames = dir.path().join(format!("{name}-frames"));
        assert_success(&render(&cornell_box(), &frames, spp, seed, "0..2", &[]));
        let ds = dir.path().join(name);
        assert_success(&sppkit(
            &["dataset", "build", "--frames", frames.to_str().unwrap(), "--out", ds.to_str().unwrap()],
            &[],
        ));
        sets.push(ds);
    }
    let write_array = |path: &Path, frames: u64, values: &[f32]| {
        let mut writer = dataset::npy::ArrayWriter::create(path, [frames, 20, 24, 3]).unwrap();
        for frame in values.chunks(20 * 24 * 3).take(frames as usize) {
            writer.write_frame(frame).unwrap();
        }
        writer.finish().unwrap();
    };
    let clean = dataset::Dataset::open(&sets[1]).unwrap();
    let reference: Vec<f32> = (0..2).flat_map(|t| clean.color().frame(t)).collect();
    let outputs = dir.path().join("outputs.npy");
    write_array(&outputs, 2, &reference);
    let out = dir.path().join("eval.json");
    let eval = |outputs: &Path| {
        sppkit(
            &[
                "eval",
                "--input",
                sets[0].to_str().unwrap(),
                "--target",
                sets[1].to_str().unwrap(),
                "--outputs",
                outputs.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ],
            &[],
        )
    };
    assert_success(&eval(&outputs));
    let scored: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(scored["mean"]["psnr"], "inf", "the reference scored against itself");
    assert_eq!(scored["frames"].as_array().unwrap().len(), 2);
    // A NaN in the outputs is an error naming the array, not the input.
    let nan = dir.path().join("nan.npy");
    let mut with_nan = reference.clone();
    with_nan[7] = f32::NAN;
    with_nan[20 * 24 * 3 + 5] = f32::INFINITY;
    with_nan[20 * 24 * 3 + 9] = f32::NAN;
    write_array(&nan, 2, &with_nan);
    assert_failure_mentioning(
        &eval(&nan),
        "nan.npy: NaN or infinite colour values in 2 of 2 frames: frame 0 (1 value), frame 1 (2 values)",
    );
    // One frame short of the input: refused, naming the array.
    let short = dir.path().join("short.npy");
    write_array(&short, 1, &reference);
    assert_failure_mentioning(&eval(&short), "short.npy");
}

#[test]
fn oidn_denoises_a_noisy_data_set_better_than_the_input_scores() {
    if !has_pyoidn() {
        return skip("python3 with numpy and pyoidn is not installed (pip install -r bench/requirements.txt)");
    }
    let dir = tempfile::tempdir().unwrap();
    let guides = dir.path().join("guides-frames");
    assert_success(&render(&cornell_box(), &guides, 64, 5, "0..2", &[]));
    let mut sets = Vec::new();
    for (name, spp, seed) in [("noisy", 2, 1), ("clean", 64, 2)] {
        let frames = dir.path().join(format!("{name}-frames"));
        assert_success(&render(&cornell_box(), &frames, spp, seed, "0..2", &[]));
        let ds = dir.path().join(name);
        let (frames, guides, ds_str) = (frames.to_str().unwrap(), guides.to_str().unwrap(), ds.to_str().unwrap());
        assert_success(&sppkit(&["dataset", "build", "--frames", frames, "--guides", guides, "--out", ds_str], &[]));
        sets.push(ds);
    }
    let oidn_dir = dir.path().join("oidn");
    let script = repo().join("bench/oidn_denoise.py");
    let run = Command::new("python3")
        .args([script.to_str().unwrap(), "--input", sets[0].to_str().unwrap(), "--out", oidn_dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(run.status.success(), "oidn_denoise.py failed: {}", String::from_utf8_lossy(&run.stderr));
    let timing: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(oidn_dir.join("timing.json")).unwrap()).unwrap();
    assert_eq!(timing["clean_aux"], true, "guide buffers are clean");
    assert!(timing["seconds_per_frame"].as_f64().unwrap() > 0.0);
    let scores = dir.path().join("scores.json");
    let outputs = oidn_dir.join("outputs.npy");
    let noisy = eval_psnr(&sets[0], &sets[1], &[], &scores);
    let denoised = eval_psnr(&sets[0], &sets[1], &["--outputs", outputs.to_str().unwrap()], &scores);
    // Its own outputs are replaced by a second run; a user's outputs.npy never is.
    let oidn = |out: &Path| {
        Command::new("python3")
            .args([script.to_str().unwrap(), "--input", sets[0].to_str().unwrap(), "--out", out.to_str().unwrap()])
            .output()
            .unwrap()
    };
    assert!(oidn(&oidn_dir).status.success());
    let users = dir.path().join("users");
    std::fs::create_dir(&users).unwrap();
    std::fs::write(users.join("outputs.npy"), "mine").unwrap();
    let refused = oidn(&users);
    assert!(!refused.status.success() && String::from_utf8_lossy(&refused.stderr).contains("refusing to replace it"));
    assert_eq!(std::fs::read_to_string(users.join("outputs.npy")).unwrap(), "mine");
    assert!(denoised > noisy + 3.0, "OIDN {denoised:.2} dB vs the 2 spp input {noisy:.2} dB");

    // `sppkit dataset oidn` loads the same library itself and gives what the
    // pyoidn script gives.
    let prefiltered = dir.path().join("noisy-oidn");
    assert_success(&sppkit(
        &["dataset", "oidn", "--input", sets[0].to_str().unwrap(), "--out", prefiltered.to_str().unwrap()],
        &[],
    ));
    let array = prefiltered.join(dataset::PREFILTERED_ARRAY);
    let own = eval_psnr(&sets[0], &sets[1], &["--outputs", array.to_str().unwrap()], &scores);
    assert!((own - denoised).abs() < 0.05, "dataset oidn {own:.3} dB vs the script's {denoised:.3} dB");
    // It replaces only a data set of its own: never its input, nor a user's folder.
    let into = |out: &Path| {
        sppkit(&["dataset", "oidn", "--input", sets[0].to_str().unwrap(), "--out", out.to_str().unwrap()], &[])
    };
    assert_failure_mentioning(&into(&sets[0]), "lies inside the data set it denoises");
    assert_failure_mentioning(&into(&users), "is not a data set made by sppkit");
    assert_eq!(std::fs::read_to_string(users.join("outputs.npy")).unwrap(), "mine");
    assert!(dataset::Dataset::open(&sets[0]).is_ok(), "the input is intact");
}

#[test]
fn dataset_build_never_replaces_a_folder_it_did_not_make() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    assert_success(&render(&cornell_box(), &frames, 1, 3, "0..2", &[]));
    let build = |out: &Path| {
        sppkit(&["dataset", "build", "--frames", frames.to_str().unwrap(), "--out", out.to_str().unwrap()], &[])
    };
    // A user's folder: refused, and every file of it is still there.
    let notes = dir.path().join("notes");
    std::fs::create_dir(&notes).unwrap();
    std::fs::write(notes.join("thesis.tex"), "chapter one").unwrap();
    assert_failure_mentioning(&build(&notes), "is not a data set made by sppkit");
    assert_eq!(std::fs::read_to_string(notes.join("thesis.tex")).unwrap(), "chapter one");
    // The frame folder itself, a folder inside it, and one holding it.
    for out in [frames.clone(), frames.join("data"), dir.path().to_path_buf()] {
        assert_failure_mentioning(&build(&out), "frame folder");
    }
    let rendered = sppkit(
        &[
            "render",
            "--scene",
            cornell_box().to_str().unwrap(),
            "--width",
            "24",
            "--height",
            "20",
            "--spp",
            "1",
            "--seed",
            "3",
            "--frames",
            "0..2",
            "--out",
            frames.to_str().unwrap(),
            "--dataset",
            frames.to_str().unwrap(),
        ],
        &[],
    );
    assert_failure_mentioning(&rendered, "frame folder");
    assert!(frames.join("frame_00001.exr").exists(), "the frames survive");
    // A data set sppkit made is replaced as before.
    let data = dir.path().join("data");
    assert_success(&build(&data));
    assert_success(&build(&data));
}

/// Needs the `fault-injection` build (`make test` runs it).
#[cfg(feature = "fault-injection")]
#[test]
fn a_data_set_replacement_killed_at_any_step_leaves_the_old_or_the_new_one() {
    let dir = tempfile::tempdir().unwrap();
    let (old_frames, new_frames) = (dir.path().join("old"), dir.path().join("new"));
    assert_success(&render(&cornell_box(), &old_frames, 1, 3, "0..2", &[]));
    assert_success(&render(&cornell_box(), &new_frames, 1, 4, "0..2", &[]));
    let data = dir.path().join("data");
    let build = |frames: &Path, envs: &[(&str, &str)]| {
        sppkit(&["dataset", "build", "--frames", frames.to_str().unwrap(), "--out", data.to_str().unwrap()], envs)
    };
    let color = || std::fs::read(data.join("color.npy")).unwrap();
    let seed = || dataset::Dataset::open(&data).unwrap().manifest.seed;
    assert_success(&build(&new_frames, &[]));
    let new_color = color();
    assert_success(&build(&old_frames, &[]));
    let old_color = color();
    assert_ne!(old_color, new_color);

    let mut aborted_steps = 0;
    for step in 1.. {
        assert!(step < 100, "a data set build takes fewer than 100 filesystem steps");
        assert_success(&build(&old_frames, &[]));
        assert_eq!((seed(), color()), (3, old_color.clone()), "the old data set is back before step {step}");
        let output = build(&new_frames, &[("SPPKIT_ABORT_BEFORE_STEP", &step.to_string())]);
        if output.status.success() {
            break;
        }
        assert!(stderr(&output).contains(&format!("aborting before step {step}")), "{}", stderr(&output));
        aborted_steps += 1;
        // A whole data set under the final name, old or new, never a mix.
        let expected = if seed() == 3 { &old_color } else { &new_color };
        assert_eq!(&color(), expected, "killed before step {step}");
    }
    assert!(aborted_steps >= 5, "only {aborted_steps} steps were tried");
    assert_eq!((seed(), color()), (4, new_color));
    for leftover in ["data.partial", "data.replaced"] {
        assert!(!dir.path().join(leftover).exists(), "{leftover} is left over");
    }
}

#[test]
fn a_second_process_writing_into_a_locked_folder_is_refused_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    let held = files::lock(&frames).unwrap();
    let output = render(&cornell_box(), &frames, 1, 3, "0..1", &[]);
    assert_failure_mentioning(&output, &format!("is in use by process {}", std::process::id()));
    assert!(!frames.join("frame_00000.exr").exists());
    drop(held);
    assert_success(&render(&cornell_box(), &frames, 1, 3, "0..1", &[]));
    // A cluster job's shards render other ranges into the folder at once; the same range twice is refused.
    let shard = files::lock_part(&frames, "frames-1-2").unwrap();
    assert_success(&render(&cornell_box(), &frames, 1, 3, "2..3", &[]));
    assert_failure_mentioning(&render(&cornell_box(), &frames, 1, 3, "1..2", &[]), "is in use by process");
    drop(shard);
    assert_success(&render(&cornell_box(), &frames, 1, 3, "1..2", &[]));
}

#[test]
fn errors_say_the_problem_once_and_name_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing");
    let output = sppkit(&["dataset", "stats", missing.to_str().unwrap()], &[]);
    assert_failure_mentioning(&output, "missing/manifest.json");
    assert_eq!(stderr(&output).matches("No such file or directory").count(), 1, "{}", stderr(&output));

    let file = dir.path().join("notes.txt");
    std::fs::write(&file, "mine").unwrap();
    assert_failure_mentioning(&render(&cornell_box(), &file, 1, 1, "0..1", &[]), "notes.txt is a file, not a folder");
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "mine");

    let out = dir.path().join("frames");
    let classroom = repo().join("scenes/classroom");
    let no_cameras = render(&classroom, &out, 1, 1, "0..1", &["--camera-name", "Nope"]);
    assert_failure_mentioning(&no_cameras, "no camera named `Nope`; the file has no cameras");
    let obj = render(&cornell_box(), &out, 1, 1, "0..1", &["--camera-name", "Nope"]);
    assert_failure_mentioning(&obj, "--camera-name chooses a glTF camera, but this is an OBJ scene");

    // Valid at both keys, but frame 1 looks from the camera's own position.
    let turning = dir.path().join("turning.toml");
    let key = |frame: u32, z: f32| {
        format!("[[key]]\nframe = {frame}\nposition = [0.278, 0.273, -0.8]\nlook_at = [0.278, 0.273, {}]\n", -0.8 + z)
    };
    std::fs::write(&turning, format!("fov_y_deg = 39.3\n{}{}", key(0, -1.0), key(2, 1.0))).unwrap();
    let degenerate = render(&cornell_box(), &out, 1, 1, "0..3", &["--camera", turning.to_str().unwrap()]);
    assert_failure_mentioning(&degenerate, "frame 1, between the camera path's keys: look_at must differ");
    assert!(!out.join("frame_00000.exr").exists(), "nothing is rendered before the check");
}

#[test]
fn nan_in_a_data_set_is_counted_in_stats_and_refused_by_eval_and_denoise_naming_every_frame() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    assert_success(&render(&cornell_box(), &frames, 1, 1, "0..3", &[]));
    for (frame, pixels) in [(0, 1), (2, 3)] {
        let (mut image, info) = read_frame(&frames, frame);
        for pixel in 0..pixels {
            image.color[pixel * 7][1] = f32::NAN;
        }
        image.write(&frames.join(frames::file_name(frame)), &info).unwrap();
    }
    let nan_set = dir.path().join("nan-set");
    let build = ["dataset", "build", "--frames", frames.to_str().unwrap(), "--out", nan_set.to_str().unwrap()];
    assert_success(&sppkit(&[&build[..], &["--allow-nonfinite"]].concat(), &[]));
    let clean_frames = dir.path().join("clean-frames");
    assert_success(&render(&cornell_box(), &clean_frames, 4, 2, "0..3", &[]));
    let clean = dir.path().join("clean");
    assert_success(&sppkit(
        &["dataset", "build", "--frames", clean_frames.to_str().unwrap(), "--out", clean.to_str().unwrap()],
        &[],
    ));

    let stats = sppkit(&["dataset", "stats", nan_set.to_str().unwrap()], &[]);
    assert_success(&stats);
    let markdown = String::from_utf8_lossy(&stats.stdout).into_owned();
    assert!(markdown.contains("| NaN or infinite |") && markdown.trim_end().ends_with("| 4 |"), "{markdown}");

    let listing = "nan-set: NaN or infinite colour values in 2 of 3 frames: frame 0 (1 value), frame 2 (3 values)";
    let out = dir.path().join("eval.json");
    let (input, target) = (nan_set.to_str().unwrap(), clean.to_str().unwrap());
    let eval = sppkit(&["eval", "--input", input, "--target", target, "--out", out.to_str().unwrap()], &[]);
    assert_failure_mentioning(&eval, listing);
    assert!(!out.exists());

    let body = format!(
        "seed = 1\nloss = \"l1\"\nepochs = 1\nbatches_per_epoch = 1\n[schedule]\nlearning_rate = 0.001\nramp_up = true\n[network]\nencoder_widths = [8]\nbottleneck_width = 8\n\
         [batch]\ncrop = 16\nframes = 2\nsize = 1\n[[pairs]]\ninput = {clean:?}\ntarget = {clean:?}\ntarget_kind = \"clean\"\n"
    );
    let model = train_config(dir.path(), "model", &body);
    let denoised = dir.path().join("denoised");
    let denoise = sppkit(
        &["denoise", "--model", model.to_str().unwrap(), "--input", input, "--out", denoised.to_str().unwrap()],
        &[],
    );
    assert_failure_mentioning(&denoise, listing);
    assert!(!stderr(&denoise).contains("the network produced"), "the input is to blame: {}", stderr(&denoise));
    let with_model = sppkit(
        &[
            "eval",
            "--model",
            model.to_str().unwrap(),
            "--input",
            input,
            "--target",
            target,
            "--out",
            out.to_str().unwrap(),
        ],
        &[],
    );
    assert_failure_mentioning(&with_model, listing);

    // Training on it as a target is refused before a step, naming it.
    let config = dir.path().join("on-nan.toml");
    std::fs::write(
        &config,
        body.replacen(&format!("target = {clean:?}"), &format!("target = {target:?}", target = nan_set), 1),
    )
    .unwrap();
    let on_nan = dir.path().join("on-nan");
    let train = sppkit(&["train", "--config", config.to_str().unwrap(), "--out", on_nan.to_str().unwrap()], &[]);
    assert_failure_mentioning(&train, &format!("{}: holds 4 NaN or infinite colour values", nan_set.display()));
    assert!(!stderr(&train).contains("diverged"), "{}", stderr(&train));
}

/// An output folder that is a link to nothing is named as such.
#[cfg(unix)]
#[test]
fn an_output_folder_that_is_a_symlink_loop_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    std::os::unix::fs::symlink(&b, &a).unwrap();
    std::os::unix::fs::symlink(&a, &b).unwrap();
    assert_failure_mentioning(
        &render(&cornell_box(), &a, 1, 1, "0..1", &[]),
        &format!("{} is a symbolic link that leads to no folder (a loop", a.display()),
    );
}

#[test]
fn scene_files_that_are_devices_fifos_or_out_of_bounds_are_refused_without_reading_them() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("frames");
    let triangle = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";
    // An MTL library that never ends: refused at once, naming it.
    let endless_library = dir.path().join("endless.obj");
    std::fs::write(&endless_library, format!("mtllib /dev/zero\n{triangle}usemtl m\nf 1 2 3\n")).unwrap();
    assert_failure_mentioning(&render(&endless_library, &out, 1, 1, "0..1", &[]), "/dev/zero is not a regular file");
    // A texture that is a device: ignored with a warning, the frame renders.
    let folder = dir.path().join("scene");
    std::fs::create_dir(&folder).unwrap();
    std::fs::write(folder.join("a.mtl"), "newmtl m\nKd 0.5 0.5 0.5\nKe 1 1 1\nmap_Kd /dev/urandom\n").unwrap();
    std::fs::write(folder.join("a.obj"), format!("mtllib a.mtl\n{triangle}usemtl m\nf 1 2 3\n")).unwrap();
    let output = render(&folder.join("a.obj"), &out, 1, 1, "0..1", &[]);
    assert_success(&output);
    assert!(stderr(&output).contains("/dev/urandom is not a regular file"), "{}", stderr(&output));
    assert!(stderr(&output).contains("`/dev/urandom` is outside the scene's folder"), "{}", stderr(&output));
    // A glTF buffer that is a device, however short it claims to be.
    let gltf = dir.path().join("zero.gltf");
    let document = serde_json::json!({
        "asset": {"version": "2.0"},
        "buffers": [{"uri": "../../../../../../dev/zero", "byteLength": 36}],
        "scenes": [{"nodes": []}],
        "scene": 0
    });
    std::fs::write(&gltf, document.to_string()).unwrap();
    let output = render(&gltf, &out, 1, 1, "0..1", &[]);
    assert_failure_mentioning(&output, "is not a regular file");
}

#[test]
fn configurations_and_manifests_that_are_devices_are_refused_without_reading_them() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model");
    let train = sppkit(&["train", "--config", "/dev/zero", "--out", model.to_str().unwrap()], &[]);
    assert_failure_mentioning(&train, "/dev/zero is not a regular file");
    let makefile = dir.path().join("pipeline.mk");
    let pipeline =
        sppkit(&["pipeline", "makefile", "--pipeline", "/dev/urandom", "--out", makefile.to_str().unwrap()], &[]);
    assert_failure_mentioning(&pipeline, "/dev/urandom is not a regular file");
    let data = dir.path().join("data");
    std::fs::create_dir(&data).unwrap();
    std::os::unix::fs::symlink("/dev/zero", data.join("manifest.json")).unwrap();
    assert_failure_mentioning(
        &sppkit(&["dataset", "stats", data.to_str().unwrap()], &[]),
        "manifest.json is not a regular file",
    );
}

/// Needs the `fault-injection` build (`make test` runs it).
#[cfg(feature = "fault-injection")]
#[test]
fn a_training_killed_at_any_step_resumes_to_the_same_weights() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    assert_success(&render(&cornell_box(), &frames, 2, 1, "0..3", &[]));
    let data = dir.path().join("data");
    assert_success(&sppkit(
        &["dataset", "build", "--frames", frames.to_str().unwrap(), "--out", data.to_str().unwrap()],
        &[],
    ));
    let config = dir.path().join("train.toml");
    std::fs::write(
        &config,
        format!(
            "seed = 1\nloss = \"l1\"\nepochs = 2\nbatches_per_epoch = 1\n\
             [schedule]\nlearning_rate = 0.001\nramp_up = true\n\
             [network]\nencoder_widths = [8]\nbottleneck_width = 8\n\
             [batch]\ncrop = 16\nframes = 2\nsize = 1\n\
             [[pairs]]\ninput = {data:?}\ntarget = {data:?}\ntarget_kind = \"clean\"\n"
        ),
    )
    .unwrap();
    let train = |model: &Path, envs: &[(&str, &str)]| {
        sppkit(&["train", "--config", config.to_str().unwrap(), "--out", model.to_str().unwrap()], envs)
    };
    // Checkpoints hold burn's random parameter ids, so two trainings are
    // compared by what the weights do: each epoch's loss (the weights before
    // it), and the final model's score.
    let outcome = |model: &Path| {
        let scores = model.with_extension("json");
        let (input, out) = (data.to_str().unwrap(), scores.to_str().unwrap());
        let model_arg = model.to_str().unwrap();
        assert_success(&sppkit(
            &["eval", "--model", model_arg, "--input", input, "--target", input, "--out", out],
            &[],
        ));
        let score: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&scores).unwrap()).unwrap();
        (curve_column(model, "loss"), score["mean"]["psnr"].clone())
    };
    let whole = dir.path().join("whole");
    assert_success(&train(&whole, &[]));
    let expected = outcome(&whole);
    let mut aborted_steps = 0;
    for step in 1.. {
        assert!(step < 100, "two epochs take fewer than 100 filesystem steps");
        let model = dir.path().join(format!("killed-{step}"));
        let output = train(&model, &[("SPPKIT_ABORT_BEFORE_STEP", &step.to_string())]);
        if output.status.success() {
            break;
        }
        assert!(stderr(&output).contains(&format!("aborting before step {step}")), "{}", stderr(&output));
        aborted_steps += 1;
        assert_success(&train(&model, &[]));
        assert_eq!(outcome(&model), expected, "killed before step {step}, then resumed");
    }
    assert!(aborted_steps >= 10, "only {aborted_steps} steps were tried");
}

/// `train --device wgpu` and `denoise --device wgpu` against the CPU, on a
/// software GPU in CI (Mesa's lavapipe): built only with `--features wgpu`.
#[cfg(feature = "wgpu")]
#[test]
fn training_and_denoising_on_wgpu_give_what_the_cpu_gives() {
    let dir = tempfile::tempdir().unwrap();
    let input = courtyard_dataset(dir.path(), "input", (1, 3), "0..4", None, None);
    let target = courtyard_dataset(dir.path(), "target", (1, 4), "0..4", None, None);
    let body = format!(
        "seed = 1\nloss = \"hdr\"\nepochs = 2\nbatches_per_epoch = 2\n\
         [schedule]\nlearning_rate = 0.0003\nramp_up = true\n\
         [batch]\ncrop = 32\nframes = 3\nsize = 2\n\
         [validation]\ninput = {input:?}\ntarget = {target:?}\n\
         [[pairs]]\ninput = {input:?}\ntarget = {target:?}\ntarget_kind = \"noisy\"\n"
    );
    let config = dir.path().join("config.toml");
    std::fs::write(&config, body).unwrap();
    let run = |device: &str| {
        let model = dir.path().join(format!("model-{device}"));
        let out = dir.path().join(format!("denoised-{device}"));
        let (config, model_arg) = (config.to_str().unwrap(), model.to_str().unwrap());
        assert_success(&sppkit(&["train", "--config", config, "--out", model_arg, "--device", device], &[]));
        let denoise = ["denoise", "--model", model_arg, "--input", input.to_str().unwrap()];
        assert_success(&sppkit(&[&denoise[..], &["--out", out.to_str().unwrap(), "--device", device]].concat(), &[]));
        let image = |frame| eval::read_exr_rgb(&out.join(frames::file_name(frame))).unwrap();
        let frames: Vec<f64> = (0..4).flat_map(|frame| image(frame).rgb).flatten().map(f64::from).collect();
        let curves = std::fs::read_to_string(model.join("curves.csv")).unwrap();
        let trained_on = curves.lines().next().unwrap().to_string();
        let backend = if device == "wgpu" { "Wgpu" } else { "Flex" };
        assert!(trained_on.starts_with("# from epoch 1: ") && trained_on.contains(backend), "{trained_on}");
        (curve_column(&model, "loss"), curve_column(&model, "val_psnr"), frames)
    };
    let (gpu_loss, gpu_psnr, gpu_frames) = run("wgpu");
    let (cpu_loss, cpu_psnr, cpu_frames) = run("cpu");
    eprintln!("loss wgpu {gpu_loss:?} cpu {cpu_loss:?}; validation PSNR wgpu {gpu_psnr:?} cpu {cpu_psnr:?}");
    for (gpu, cpu) in gpu_loss.iter().zip(&cpu_loss) {
        assert!(((gpu - cpu) / cpu).abs() < 1e-4, "loss {gpu} on wgpu vs {cpu} on the CPU");
    }
    for (gpu, cpu) in gpu_psnr.iter().zip(&cpu_psnr) {
        assert!((gpu - cpu).abs() < 1e-3, "validation PSNR {gpu} on wgpu vs {cpu} on the CPU");
    }
    let worst = gpu_frames.iter().zip(&cpu_frames).map(|(g, c)| (g - c).abs() / c.abs().max(1e-2)).fold(0.0, f64::max);
    assert!(worst < 1e-3, "denoised frames differ by up to {worst} relative");
}

/// The Python that runs the cross-checks: `$PYTHON`, or python3.
fn python() -> String {
    std::env::var("PYTHON").unwrap_or_else(|_| "python3".into())
}

#[test]
fn specialize_fine_tunes_on_noisy_copies_resumes_and_scores_without_a_reference() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("specialized");
    // Run as an installed binary is: a copy, from another folder, with no
    // --base, so that it must find its base model without the checkout.
    let installed = dir.path().join("bin").join("sppkit");
    std::fs::create_dir_all(installed.parent().unwrap()).unwrap();
    std::fs::copy(env!("CARGO_BIN_EXE_sppkit"), &installed).unwrap();
    let scene = repo().join("scenes/courtyard");
    let (scene, out_str) = (scene.to_str().unwrap(), out.to_str().unwrap());
    let args = |steps: &str| {
        let mut args = vec!["specialize", "--scene", scene, "--out", out_str, "--frames", "0..12", "--steps", steps];
        args.extend(["--width", "64", "--height", "64", "--guides-spp", "2", "--reference-spp", "8"]);
        args.extend(["--method", "fine-tune"]);
        args.into_iter().map(String::from).collect::<Vec<_>>()
    };
    let run = |args: &[String]| {
        Command::new(&installed).args(args).arg("--quiet").current_dir(dir.path()).output().expect("sppkit runs")
    };
    let read = |name: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(out.join("eval").join(name)).unwrap()).unwrap()
    };
    // Two steps from the base may or may not beat the noisy input; the
    // command's verdict must be what the noisy-target errors say, and a model
    // no better than its input is a failure, after the summary is written.
    let assert_honest = |output: &Output| {
        let error = |name: &str| noisy_target_error(&out, name);
        let summary = String::from_utf8_lossy(&output.stdout);
        if error("specialized") >= error("input") {
            assert_failure_mentioning(output, "no better than its noisy input");
            assert!(summary.contains("**The specialised model does not improve on its noisy input"), "{summary}");
        } else {
            assert_success(output);
            assert!(!summary.contains("does not improve"), "{summary}");
        }
    };
    let first = run(&args("2"));
    assert_honest(&first);
    let summary = String::from_utf8_lossy(&first.stdout).into_owned();
    for row in ["| No denoising (noisy input) |", "| Base model |", "| Specialised model (the base fine-tuned) |"] {
        assert!(summary.contains(row), "{row} in {summary}");
    }
    assert_eq!(summary, std::fs::read_to_string(out.join("summary.md")).unwrap());
    // Every render has its own seed: the copies' noise is independent.
    let settings: toml::Value = toml::from_str(&std::fs::read_to_string(out.join("specialize.toml")).unwrap()).unwrap();
    let seeds: Vec<i64> = settings["seeds"]
        .as_table()
        .unwrap()
        .iter()
        .filter(|(k, _)| *k != "training")
        .map(|(_, v)| v.as_integer().unwrap())
        .collect();
    let distinct: std::collections::BTreeSet<_> = seeds.iter().collect();
    assert_eq!(distinct.len(), seeds.len(), "{seeds:?}");
    // The last fifth of the frames is held out of training and scored.
    assert_eq!(settings["validation_frames"].as_str(), Some("10..12"));
    let config = denoise::TrainConfig::load(&out.join("train.toml")).unwrap();
    assert_eq!(config.init_from.as_deref(), Some(out.join("base-model").as_path()));
    let shipped = repo().join("models/base/checkpoints/epoch-0030.bpk");
    assert!(
        std::fs::read(shipped).unwrap() == std::fs::read(out.join("base-model/checkpoints/epoch-0030.bpk")).unwrap(),
        "the base model it started from is the shipped one"
    );
    assert_eq!(config.pairs[0].target_kind, dataset::TargetKind::Noisy);
    assert_eq!(dataset::Dataset::open(&out.join("data/train-a")).unwrap().manifest.frames, 0..10);
    assert_eq!(frames::list(&out.join("denoised")).unwrap().len(), 12, "the whole sequence is denoised");

    // The noisy-target error of the input is twice the noise variance; its
    // estimate of the clean error is the variance, here against the 8 spp
    // reference's error (which adds an eighth of it).
    let input = read("input-noisy-target.json");
    let variance = input["target_variance"].as_f64().unwrap();
    assert!((input["error"].as_f64().unwrap() - 2.0 * variance).abs() < 1e-9 * variance.max(1.0));
    let against_reference = read("input-reference-linear.json")["error"].as_f64().unwrap();
    assert!(
        (variance - against_reference).abs() < 0.5 * against_reference,
        "estimated clean error of the input {variance} vs {against_reference} against the reference"
    );

    // A rerun finds every stage done and changes nothing.
    let checkpoint = out.join("model/checkpoints/epoch-0001.bpk");
    let written = std::fs::metadata(&checkpoint).unwrap().modified().unwrap();
    let second = run(&args("2"));
    assert_honest(&second);
    assert_eq!(std::fs::metadata(&checkpoint).unwrap().modified().unwrap(), written);
    assert_eq!(String::from_utf8_lossy(&second.stdout), summary);
    // A train.toml edited by hand is not trained over without a word.
    let train_toml = out.join("train.toml");
    let original = std::fs::read_to_string(&train_toml).unwrap();
    std::fs::write(&train_toml, original.replace("learning_rate = 0.0003", "learning_rate = 0.001")).unwrap();
    let edited = run(&args("2"));
    assert_failure_mentioning(&edited, "differs from the training configuration");
    assert_failure_mentioning(&edited, "schedule.learning_rate");
    assert_eq!(std::fs::metadata(&checkpoint).unwrap().modified().unwrap(), written, "the model is kept");
    std::fs::write(&train_toml, original).unwrap();
    // A stage marked done whose files are not all there runs again.
    let lost = out.join("denoised").join(frames::file_name(3));
    std::fs::remove_file(&lost).unwrap();
    let repaired = run(&args("2"));
    assert_honest(&repaired);
    assert!(stderr(&repaired).contains("its files are not all there; running it again"), "{}", stderr(&repaired));
    assert!(lost.is_file(), "the lost frame is denoised again");
    // Other settings into the same folder are refused, naming the settings file.
    let other_steps = run(&args("3"));
    assert_failure_mentioning(&other_steps, "specialize.toml");
    assert_failure_mentioning(&other_steps, "steps: saved 2, given 3");
    let mut ramped = args("2");
    ramped.push("--no-ramp-up".into());
    assert_failure_mentioning(&run(&ramped), "ramp_up: saved true, given false");
    assert!(checkpoint.exists());
    // A folder of the user's is never written into.
    let users = dir.path().join("users");
    std::fs::create_dir(&users).unwrap();
    std::fs::write(users.join("notes.txt"), "mine").unwrap();
    let mut into_users = args("2");
    into_users[4] = users.display().to_string();
    assert_failure_mentioning(&run(&into_users), "was not made by `sppkit specialize`");
    assert_eq!(std::fs::read_dir(&users).unwrap().count(), 1);
    // Too few frames left to train on once the validation frames are held out.
    let mut short = args("2");
    short[6] = "0..7".into();
    short[4] = dir.path().join("short").display().to_string();
    assert_failure_mentioning(&run(&short), "--frames 0..7 leaves 6 frames to train on");
}

/// A camera of one key does not move: specialize takes 48 frames of it
/// (each frame's noise is its own) and holds the last of them out.
#[test]
fn specialize_gives_a_camera_that_does_not_move_frames_to_train_on() {
    let dir = tempfile::tempdir().unwrap();
    let key = |frame: u64| {
        format!("[[key]]\nframe = {frame}\nposition = [0.278, 0.273, -0.8]\nlook_at = [0.278, 0.273, 0.0]\n")
    };
    let camera = dir.path().join("still.toml");
    std::fs::write(&camera, format!("fov_y_deg = 39.3\n{}", key(0))).unwrap();
    let scene = repo().join("scenes/cornell-box");
    let specialize = |camera: &Path, out: &Path, extra: &[&str]| {
        let (scene, camera, out) = (scene.to_str().unwrap(), camera.to_str().unwrap(), out.to_str().unwrap());
        let mut args = vec!["specialize", "--scene", scene, "--camera", camera, "--out", out];
        args.extend_from_slice(extra);
        sppkit(&args, &[])
    };
    let out = dir.path().join("specialized");
    let small = ["--steps", "1", "--width", "64", "--height", "64", "--guides-spp", "1", "--method", "fine-tune"];
    let output = specialize(&camera, &out, &small);
    // One step may or may not improve on the input; the command says which.
    if !output.status.success() {
        assert_failure_mentioning(&output, "no better than its noisy input");
    }
    let settings: toml::Value = toml::from_str(&std::fs::read_to_string(out.join("specialize.toml")).unwrap()).unwrap();
    assert_eq!(settings["frames"].as_str(), Some("0..48"));
    assert_eq!(settings["validation_frames"].as_str(), Some("39..48"));
    assert_eq!(frames::list(&out.join("denoised")).unwrap().len(), 48);
    // A key at the last frame number a u32 holds is refused before anything runs.
    let far = dir.path().join("far.toml");
    std::fs::write(&far, format!("fov_y_deg = 39.3\n{}{}", key(0), key(u64::from(u32::MAX)))).unwrap();
    let far_out = dir.path().join("far");
    assert_failure_mentioning(&specialize(&far, &far_out, &[]), "reach past frame 999999");
    assert!(!far_out.exists(), "nothing was written");
    // So is a bad light, base model or device: the corrected command then runs in that folder.
    let missing = dir.path().join("missing.toml");
    let missing = missing.to_str().unwrap();
    for (flag, value, says) in [
        ("--environment", missing, "--environment"),
        ("--base", missing, "no base model there"),
        ("--device", "abacus", "--device"),
    ] {
        assert_failure_mentioning(&specialize(&camera, &far_out, &[flag, value]), says);
        assert!(!far_out.exists(), "{flag}: nothing was written");
    }
}

#[test]
fn half_precision_training_is_refused_on_the_cpu_before_any_data_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("half.toml");
    std::fs::write(
        &config,
        "seed = 1\nloss = \"hdr\"\nepochs = 1\nbatches_per_epoch = 1\n\
         [schedule]\nlearning_rate = 0.0003\nramp_up = true\n\
         [network]\nprecision = \"f16\"\n\
         [[pairs]]\ninput = \"missing-input\"\ntarget = \"missing-target\"\ntarget_kind = \"noisy\"\n",
    )
    .unwrap();
    let model = dir.path().join("model");
    let out = sppkit(
        &["train", "--config", config.to_str().unwrap(), "--out", model.to_str().unwrap(), "--device", "cpu"],
        &[],
    );
    assert_failure_mentioning(&out, "network.precision F16 runs on the GPU backends");
    assert!(!model.exists(), "nothing was written");
}

#[test]
fn an_aovs_only_render_writes_the_full_renders_albedo_and_normal_and_guides_but_never_colours_a_data_set() {
    let dir = tempfile::tempdir().unwrap();
    let (full, guides) = (dir.path().join("full"), dir.path().join("guides"));
    let scene = repo().join("scenes/courtyard");
    assert_success(&render(&scene, &full, 4, 9, "0..2", &[]));
    assert_success(&render(&scene, &guides, 4, 9, "0..2", &["--aovs-only"]));
    for frame in 0..2 {
        let ((a, a_info), (b, b_info)) = (read_frame(&full, frame), read_frame(&guides, frame));
        assert_eq!(
            (a.albedo == b.albedo, a.normal == b.normal, a.depth == b.depth),
            (true, true, true),
            "frame {frame}"
        );
        assert!(a.color.iter().flatten().any(|&v| v > 0.0) && b.color.iter().flatten().all(|&v| v == 0.0));
        assert_eq!((a_info.aovs_only, b_info.aovs_only), (false, true));
    }
    // Rendering into a folder of full frames with --aovs-only is refused, naming the difference.
    assert_failure_mentioning(
        &render(&scene, &full, 4, 9, "0..2", &["--aovs-only"]),
        "colour traced vs albedo and normal only",
    );
    let (full_str, guides_str) = (full.to_str().unwrap(), guides.to_str().unwrap());
    let data = dir.path().join("data");
    let refused = sppkit(&["dataset", "build", "--frames", guides_str, "--out", data.to_str().unwrap()], &[]);
    assert_failure_mentioning(&refused, "was rendered with --aovs-only");
    assert!(!data.exists());
    let build = ["dataset", "build", "--frames", full_str, "--guides", guides_str, "--out", data.to_str().unwrap()];
    assert_success(&sppkit(&build, &[]));
    let manifest = dataset::Dataset::open(&data).unwrap().manifest;
    assert_eq!(manifest.guides.map(|g| (g.spp, g.seed)), Some((4, 9)));
}

#[test]
fn diffuse_materials_are_the_lambertian_renderer_and_never_mixed_with_full_ones() {
    let dir = tempfile::tempdir().unwrap();
    let (full, diffuse) = (dir.path().join("full"), dir.path().join("diffuse"));
    // The Cornell box is Lambertian: both readings give the same pixels.
    assert_success(&render(&cornell_box(), &full, 4, 5, "0..1", &[]));
    assert_success(&render(&cornell_box(), &diffuse, 4, 5, "0..1", &["--materials", "diffuse"]));
    let ((a, a_info), (b, b_info)) = (read_frame(&full, 0), read_frame(&diffuse, 0));
    assert_eq!(a, b);
    assert_eq!((a_info.materials, b_info.materials), (frames::Materials::Full, frames::Materials::Diffuse));
    assert_failure_mentioning(
        &render(&cornell_box(), &full, 4, 5, "0..1", &["--materials", "diffuse"]),
        "full vs diffuse materials",
    );
    // The classroom's varnish and metal change its pixels, not its albedo.
    let (glossy, matte) = (dir.path().join("glossy"), dir.path().join("matte"));
    let classroom = repo().join("scenes/classroom");
    assert_success(&render(&classroom, &glossy, 4, 5, "0..1", &[]));
    assert_success(&render(&classroom, &matte, 4, 5, "0..1", &["--materials", "diffuse"]));
    let ((a, _), (b, _)) = (read_frame(&glossy, 0), read_frame(&matte, 0));
    assert_eq!(a.albedo, b.albedo);
    assert_ne!(a.color, b.color);
    assert_failure_mentioning(&render(&classroom, &glossy, 4, 5, "0..1", &["--materials", "shiny"]), "--materials");
}

/// The mean noisy-target error that `specialize` into `out` scored for `name`.
fn noisy_target_error(out: &Path, name: &str) -> f64 {
    let path = out.join("eval").join(format!("{name}-noisy-target.json"));
    serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(path).unwrap()).unwrap()["error"]
        .as_f64()
        .unwrap()
}

fn has_pyoidn() -> bool {
    Command::new(python()).args(["-c", "import numpy, pyoidn"]).output().is_ok_and(|o| o.status.success())
}

fn read_npy(path: &Path) -> Vec<f32> {
    let array = dataset::npy::MappedArray::open(path).unwrap();
    (0..array.frames()).flat_map(|frame| array.frame(frame)).collect()
}

#[test]
fn specialize_scores_oidn_beside_the_models_with_the_outputs_pyoidn_gives() {
    if !has_pyoidn() {
        return skip("python3 with numpy and pyoidn is not installed (pip install -r bench/requirements.txt)");
    }
    let dir = tempfile::tempdir().unwrap();
    let scene = repo().join("scenes/courtyard");
    let specialize = |out: &Path, envs: &[(&str, &str)]| {
        let (scene, out) = (scene.to_str().unwrap(), out.to_str().unwrap());
        let mut args = vec!["specialize", "--scene", scene, "--out", out, "--frames", "0..12", "--steps", "2"];
        args.extend(["--width", "64", "--height", "64", "--guides-spp", "2", "--reference-spp", "8"]);
        sppkit(&args, envs)
    };
    let out = dir.path().join("with-oidn");
    let run = specialize(&out, &[]);
    assert_success(&run);
    assert!(stderr(&run).contains("OIDN 2."), "{}", stderr(&run));
    let summary = String::from_utf8_lossy(&run.stdout).into_owned();
    assert!(summary.contains("| OIDN 2.") && summary.contains("than OIDN's"), "{summary}");
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("data/validation-a-oidn/oidn.json")).unwrap()).unwrap();
    assert_eq!(record["clean_guides"], true, "the guides come from their own render");

    // The same frames through pyoidn, as a Python user would run OIDN: the
    // same radiance, but for the negative values sppkit sets to zero.
    let theirs = dir.path().join("pyoidn");
    let script = repo().join("bench/oidn_denoise.py");
    let validation = out.join("data/validation-a");
    let python_run = Command::new(python())
        .args([script.to_str().unwrap(), "--input", validation.to_str().unwrap(), "--out", theirs.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(python_run.status.success(), "{}", String::from_utf8_lossy(&python_run.stderr));
    let (ours, theirs) =
        (read_npy(&out.join("data/validation-a-oidn/prefiltered.npy")), read_npy(&theirs.join("outputs.npy")));
    assert_eq!(ours.len(), theirs.len());
    let worst = ours.iter().zip(&theirs).map(|(a, b)| (a - b.max(0.0)).abs() / (1.0 + b.abs())).fold(0f32, f32::max);
    assert!(worst < 1e-5, "sppkit's OIDN output differs from pyoidn's by {worst} (relative)");
    let (oidn_error, input_error) = (noisy_target_error(&out, "oidn"), noisy_target_error(&out, "input"));
    assert!(oidn_error < input_error, "OIDN {oidn_error} vs the input {input_error}");

    // Without OIDN (no python3 on the PATH, none installed) specialize
    // still runs, and says which path it took.
    let empty = dir.path().join("empty-path");
    std::fs::create_dir(&empty).unwrap();
    let without = dir.path().join("without-oidn");
    let run = specialize(&without, &[("PATH", empty.to_str().unwrap())]);
    // (Two steps of fine-tuning need not beat the input; that verdict is
    // the other specialize test's.)
    assert!(stderr(&run).contains("scoring sppkit's models only"), "{}", stderr(&run));
    let summary = std::fs::read_to_string(without.join("summary.md")).unwrap();
    assert!(summary.contains("| Base model |") && !summary.contains("OIDN"), "{summary}");
    // A library named by SPPKIT_OIDN that is none is an error naming it.
    let fake = dir.path().join("libOpenImageDenoise.so.2");
    std::fs::write(&fake, "not a library").unwrap();
    let refused = specialize(&dir.path().join("fake"), &[("SPPKIT_OIDN", fake.to_str().unwrap())]);
    assert_failure_mentioning(&refused, "SPPKIT_OIDN");
    assert!(!dir.path().join("fake").exists(), "nothing written before the check");
}

#[test]
fn specialize_beats_the_noisy_input_on_every_shipped_scene() {
    if !has_pyoidn() {
        return skip("python3 with numpy and pyoidn is not installed (pip install -r bench/requirements.txt)");
    }
    let dir = tempfile::tempdir().unwrap();
    for scene in ["atrium", "classroom", "cornell-box", "courtyard"] {
        let out = dir.path().join(scene);
        let scene_path = repo().join("scenes").join(scene);
        let (scene_path, out_str) = (scene_path.to_str().unwrap(), out.to_str().unwrap());
        let mut args = vec!["specialize", "--scene", scene_path, "--out", out_str, "--frames", "0..12"];
        args.extend(["--steps", "2", "--width", "64", "--height", "64", "--guides-spp", "4"]);
        let run = sppkit(&args, &[]);
        // Success is the command's own verdict that the model beats its input.
        assert_success(&run);
        let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
        assert!(summary.contains("is lower than the noisy input's"), "{scene}: {summary}");
        let error = |name: &str| noisy_target_error(&out, name);
        assert!(error("specialized") < error("input"), "{scene}: {summary}");
    }
}

#[test]
fn export_and_pipeline_makefile_never_write_through_a_fifo_a_symlink_or_a_device() {
    let dir = tempfile::tempdir().unwrap();
    let users = dir.path().join("users.txt");
    std::fs::write(&users, "mine").unwrap();
    let link = dir.path().join("link.safetensors");
    std::os::unix::fs::symlink(&users, &link).unwrap();
    let fifo = dir.path().join("fifo");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let model = repo().join("models/base");
    let pipeline = repo().join("pipelines/demo.toml");
    for target in [&link, &fifo, &PathBuf::from("/dev/null")] {
        let target_str = target.to_str().unwrap();
        let export = sppkit(&["export", "--model", model.to_str().unwrap(), "--out", target_str], &[]);
        assert_failure_mentioning(&export, "not a regular file");
        let makefile =
            sppkit(&["pipeline", "makefile", "--pipeline", pipeline.to_str().unwrap(), "--out", target_str], &[]);
        assert_failure_mentioning(&makefile, "not a regular file");
    }
    assert!(link.symlink_metadata().unwrap().file_type().is_symlink());
    assert!(std::os::unix::fs::FileTypeExt::is_fifo(&fifo.symlink_metadata().unwrap().file_type()));
    assert_eq!(std::fs::read_to_string(&users).unwrap(), "mine");
}

/// `denoise --out` and `eval --frames-out` write only into a new or empty
/// folder, or one they wrote before: never over a render's frames or a
/// user's files. What they write is radiance, so never negative.
#[test]
fn denoised_frames_replace_nothing_they_did_not_make_and_are_never_negative() {
    let dir = tempfile::tempdir().unwrap();
    let input = courtyard_dataset(dir.path(), "input", (1, 3), "0..2", None, None);
    let target = courtyard_dataset(dir.path(), "target", (1, 4), "0..2", None, None);
    let model = repo().join("models/base");
    let (model, input_str, target_str) = (model.to_str().unwrap(), input.to_str().unwrap(), target.to_str().unwrap());
    let denoise_into =
        |out: &Path| sppkit(&["denoise", "--model", model, "--input", input_str, "--out", out.to_str().unwrap()], &[]);
    let render_frames = dir.path().join("input-frames");
    let rendered = std::fs::read(render_frames.join("frame_00000.exr")).unwrap();
    assert_failure_mentioning(&denoise_into(&render_frames), "was not written by `sppkit denoise`");
    let scores = dir.path().join("scores.json");
    let (scores, frames_out) = (scores.to_str().unwrap(), render_frames.to_str().unwrap());
    let eval_args = ["eval", "--model", model, "--input", input_str, "--target", target_str, "--out", scores];
    let evaluated = sppkit(&[&eval_args[..], &["--frames-out", frames_out]].concat(), &[]);
    assert_failure_mentioning(&evaluated, "was not written by `sppkit denoise`");
    assert_eq!(std::fs::read(render_frames.join("frame_00000.exr")).unwrap(), rendered, "the render's frame is kept");
    let users = dir.path().join("users");
    std::fs::create_dir(&users).unwrap();
    std::fs::write(users.join("frame_00000.exr"), "mine").unwrap();
    assert_failure_mentioning(&denoise_into(&users), "was not written by `sppkit denoise`");
    assert_eq!(std::fs::read_to_string(users.join("frame_00000.exr")).unwrap(), "mine");
    // Its own folder it may write again.
    let denoised = dir.path().join("denoised");
    for _ in 0..2 {
        assert_success(&denoise_into(&denoised));
    }
    for (_, frame) in frames::list(&denoised).unwrap() {
        let exr = frames::ExrChannels::read(&frame).unwrap();
        for channel in ["R", "G", "B"] {
            assert!(
                exr.channel(channel).unwrap().iter().all(|v| *v >= 0.0),
                "negative radiance in {}",
                frame.display()
            );
        }
    }
}

/// `train --out` a user's non-empty folder is refused, and a restart after a
/// changed configuration removes only what training wrote.
#[test]
fn training_writes_into_no_users_folder_and_a_restart_removes_only_its_own_files() {
    let dir = tempfile::tempdir().unwrap();
    let input = courtyard_dataset(dir.path(), "input", (1, 3), "0..7", None, None);
    let target = courtyard_dataset(dir.path(), "target", (1, 4), "0..7", None, None);
    let config = |seed: u32| {
        let path = dir.path().join(format!("train-{seed}.toml"));
        std::fs::write(
            &path,
            format!(
                "seed = {seed}\nloss = \"hdr\"\nepochs = 1\nbatches_per_epoch = 1\n[schedule]\nlearning_rate = 0.0003\n\
                 ramp_up = true\n[batch]\ncrop = 64\nframes = 7\nsize = 1\n\
                 [[pairs]]\ninput = {input:?}\ntarget = {target:?}\ntarget_kind = \"noisy\"\n"
            ),
        )
        .unwrap();
        path
    };
    let users = dir.path().join("users");
    std::fs::create_dir(&users).unwrap();
    std::fs::write(users.join("notes.txt"), "mine").unwrap();
    let train = |config: &Path, out: &Path, restart: bool| {
        let mut args = vec!["train", "--config", config.to_str().unwrap(), "--out", out.to_str().unwrap()];
        if restart {
            args.push("--restart-if-changed");
        }
        sppkit(&args, &[])
    };
    assert_failure_mentioning(&train(&config(1), &users, false), "training did not write (notes.txt)");
    assert!(!users.join("config.toml").exists());
    let model = dir.path().join("model");
    assert_success(&train(&config(1), &model, false));
    std::fs::write(model.join("notes.txt"), "mine too").unwrap();
    assert_failure_mentioning(&train(&config(2), &model, true), "still holds files training did not write (notes.txt)");
    assert_eq!(std::fs::read_to_string(model.join("notes.txt")).unwrap(), "mine too", "a user's file is kept");
    assert!(!model.join("config.toml").exists() && !model.join("checkpoints").exists());
    std::fs::remove_file(model.join("notes.txt")).unwrap();
    assert_success(&train(&config(2), &model, true));
    assert!(std::fs::read_to_string(model.join("config.toml")).unwrap().contains("seed = 2"));
}

/// `export --out` inside its own model folder would replace a checkpoint;
/// a specialize folder given as the model is named as such; `specialize
/// --out` a file says so.
#[test]
fn export_writes_over_no_file_of_its_model_and_commands_name_the_folder_they_need() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model");
    std::fs::create_dir_all(model.join("checkpoints")).unwrap();
    for file in ["config.toml", "latest", "checkpoints/SHA256SUMS", "checkpoints/epoch-0030.bpk"] {
        std::fs::copy(repo().join("models/base").join(file), model.join(file)).unwrap();
    }
    let checkpoint = model.join("checkpoints/epoch-0030.bpk");
    let before = std::fs::read(&checkpoint).unwrap();
    let (model_arg, checkpoint_arg) = (model.to_str().unwrap(), checkpoint.to_str().unwrap());
    assert_failure_mentioning(
        &sppkit(&["export", "--model", model_arg, "--out", checkpoint_arg], &[]),
        "inside the model folder",
    );
    assert!(std::fs::read(&checkpoint).unwrap() == before, "the checkpoint is kept");
    let specialized = dir.path().join("specialized");
    std::fs::create_dir(&specialized).unwrap();
    std::fs::write(specialized.join("specialize.toml"), "").unwrap();
    let out = dir.path().join("out.safetensors");
    assert_failure_mentioning(
        &sppkit(&["export", "--model", specialized.to_str().unwrap(), "--out", out.to_str().unwrap()], &[]),
        "its model is",
    );
    let file = dir.path().join("a-file");
    std::fs::write(&file, "mine").unwrap();
    let scene = repo().join("scenes/cornell-box");
    assert_failure_mentioning(
        &sppkit(&["specialize", "--scene", scene.to_str().unwrap(), "--out", file.to_str().unwrap()], &[]),
        "is a file, not a folder",
    );
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "mine");
}

/// `report` on a pipeline never run names the steps it still needs, not a
/// file it could not read.
#[test]
fn a_report_of_a_pipeline_never_run_names_the_steps_not_done() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(repo().join("pipelines/demo.toml")).unwrap();
    let pipeline = dir.path().join("demo.toml");
    let out = dir.path().join("demo");
    let relocated = text.replacen("out = \"out/demo\"", &format!("out = {:?}", out.to_str().unwrap()), 1);
    assert_ne!(relocated, text, "the demo pipeline names its out folder");
    std::fs::write(&pipeline, relocated).unwrap();
    let report = dir.path().join("report");
    let output = sppkit(&["report", "--pipeline", pipeline.to_str().unwrap(), "--out", report.to_str().unwrap()], &[]);
    assert_failure_mentioning(&output, "have none yet (render ");
    assert!(!report.exists(), "nothing was written");
}
