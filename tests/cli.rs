//! End-to-end tests: the real `sppkit` executable run in a temporary folder.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use render::film::{Frame, FrameInfo};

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
    std::fs::write(out.join("frame_00002.exr.partial"), b"half a frame").unwrap();
    let output = render(&cornell_box(), &out, 2, 1, "0..3", &[]);
    assert_success(&output);
    assert!(stderr(&output).contains("2 frames already rendered"), "{}", stderr(&output));
    assert!(!out.join("frame_00002.exr.partial").exists());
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
        eprintln!("skipping: {} is absent (../shared is not checked out here)", path.display());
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
    assert_eq!(curves.lines().count(), 3, "{curves}");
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
