//! Data sets built from real renders, read back every way they can be read.

use std::path::{Path, PathBuf};
use std::process::Command;

use dataset::{Buffer, BuildOptions, Crop, Dataset, Pair, TargetKind};
use frames::{Frame, FrameInfo};
use render::{ExistingFrames, RenderSettings, SequenceJob};

fn cornell_box() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/cornell-box")
}

/// Renders frames 3..3+count of the Cornell box into `out`.
fn render_frames(out: &Path, width: u32, height: u32, seed: u64, count: u32) {
    let scene = scene::Scene::load(&cornell_box()).unwrap();
    let camera_path = scene.camera_path();
    let job = SequenceJob {
        scene: &scene,
        camera_path: &camera_path,
        camera_name: "camera.toml".into(),
        settings: RenderSettings {
            width,
            height,
            spp: 2,
            seed,
            max_bounces: 1,
            aovs_only: false,
            materials: Default::default(),
            masking: Default::default(),
        },
        frames: 3..3 + count,
        out_dir: out.to_path_buf(),
        existing: ExistingFrames::Replace,
        lockstep: None,
    };
    render::render_sequence(&job, &progress::Silent).unwrap();
}

fn options() -> BuildOptions {
    BuildOptions { demodulation_epsilon: 0.01, allow_nonfinite: false, frame_range: None, guides: None }
}

fn bits(values: &[f32]) -> Vec<u32> {
    values.iter().map(|v| v.to_bits()).collect()
}

#[test]
fn packed_frames_read_back_bit_for_bit_whole_and_cropped() {
    let dir = tempfile::tempdir().unwrap();
    let (frames, out) = (dir.path().join("frames"), dir.path().join("ds"));
    render_frames(&frames, 20, 12, 7, 4);
    let report = dataset::build(&frames, &out, &options(), &progress::Silent).unwrap();
    assert_eq!(report.manifest.frames, 3..7);
    assert_eq!((report.manifest.spp, report.manifest.seed), (2, 7));
    assert!(!dir.path().join("ds.partial").exists());

    let dataset = Dataset::open(&out).unwrap();
    let full = Crop { frames: 0..4, rows: 0..12, columns: 0..20 };
    let color = dataset.read_crop(Buffer::Color, &full).unwrap();
    let albedo = dataset.read_crop(Buffer::Albedo, &full).unwrap();
    let normal = dataset.read_crop(Buffer::Normal, &full).unwrap();
    let frame_len = 12 * 20 * 3;
    for (index, frame_number) in (3..7).enumerate() {
        let (frame, _) = Frame::read(&frames.join(format!("frame_{frame_number:05}.exr"))).unwrap();
        let range = index * frame_len..(index + 1) * frame_len;
        assert_eq!(bits(&color[range.clone()]), bits(frame.color.as_flattened()));
        assert_eq!(bits(&albedo[range.clone()]), bits(frame.albedo.as_flattened()));
        assert_eq!(bits(&normal[range]), bits(frame.normal.as_flattened()));
    }

    // A crop through the memory map equals the same box cut from the full read.
    let crop = Crop { frames: 1..3, rows: 4..9, columns: 7..18 };
    let cropped = dataset.read_crop(Buffer::Color, &crop).unwrap();
    let expected: Vec<f32> = crop
        .frames
        .clone()
        .flat_map(|t| crop.rows.clone().map(move |y| (t, y)))
        .flat_map(|(t, y)| crop.columns.clone().map(move |x| (t, y, x)))
        .flat_map(|(t, y, x)| (0..3).map(move |c| ((t * 12 + y) * 20 + x) * 3 + c))
        .map(|i| color[i])
        .collect();
    assert_eq!(bits(&cropped), bits(&expected));

    // De-modulated reads are the de-modulation of the stored values.
    let demodulated = dataset.read_crop(Buffer::DemodulatedColor, &crop).unwrap();
    let albedo_crop = dataset.read_crop(Buffer::Albedo, &crop).unwrap();
    for ((d, c), a) in demodulated.iter().zip(&cropped).zip(&albedo_crop) {
        assert_eq!(d.to_bits(), dataset::modulation::demodulate(*c, *a, 0.01).to_bits());
    }
    assert!(dataset.read_crop(Buffer::Color, &Crop { frames: 0..5, rows: 0..1, columns: 0..1 }).is_err());
}

#[test]
fn numpy_reads_the_arrays_with_their_shape_and_values() {
    let python = Command::new("python3").args(["-c", "import numpy"]).status();
    if !matches!(python, Ok(status) if status.success()) {
        testing::skip("python3 with numpy is not installed (pip install numpy)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (frames, out) = (dir.path().join("frames"), dir.path().join("ds"));
    render_frames(&frames, 9, 5, 1, 2);
    dataset::build(&frames, &out, &options(), &progress::Silent).unwrap();
    let script = "import json, sys, numpy as np\n\
                  result = {}\n\
                  for name in ('color', 'albedo', 'normal'):\n\
                  \x20   a = np.load(f'{sys.argv[1]}/{name}.npy', mmap_mode='r')\n\
                  \x20   assert a.dtype == np.dtype('<f4') and a.flags['C_CONTIGUOUS'], a.dtype\n\
                  \x20   result[name] = {'shape': list(a.shape), 'values': [float(v) for v in a[1, 3, 7]]}\n\
                  print(json.dumps(result))\n";
    let output = Command::new("python3").args(["-c", script, out.to_str().unwrap()]).output().unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let result: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    let dataset = Dataset::open(&out).unwrap();
    for (name, buffer) in [("color", Buffer::Color), ("albedo", Buffer::Albedo), ("normal", Buffer::Normal)] {
        assert_eq!(result[name]["shape"], serde_json::json!([2, 5, 9, 3]));
        let ours = dataset.read_crop(buffer, &Crop { frames: 1..2, rows: 3..4, columns: 7..8 }).unwrap();
        let theirs: Vec<f32> =
            result[name]["values"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
        assert_eq!(bits(&ours), bits(&theirs), "{name}");
    }
}

#[test]
fn frame_folders_with_gaps_mixed_sizes_or_settings_are_refused_and_nothing_is_left() {
    let dir = tempfile::tempdir().unwrap();
    let (frames, out) = (dir.path().join("frames"), dir.path().join("ds"));
    render_frames(&frames, 8, 6, 1, 3);
    // An existing data set survives a failed rebuild.
    dataset::build(&frames, &out, &options(), &progress::Silent).unwrap();
    let manifest_before = std::fs::read(out.join("manifest.json")).unwrap();

    std::fs::remove_file(frames.join("frame_00004.exr")).unwrap();
    let err = dataset::build(&frames, &out, &options(), &progress::Silent).unwrap_err().to_string();
    assert!(err.contains("frame_00005.exr") && err.contains("frame 4 is missing"), "{err}");
    assert_eq!(std::fs::read(out.join("manifest.json")).unwrap(), manifest_before);

    let mixed = dir.path().join("mixed");
    render_frames(&mixed, 8, 6, 1, 1);
    let other = dir.path().join("other");
    render_frames(&other, 10, 6, 1, 2);
    std::fs::copy(other.join("frame_00004.exr"), mixed.join("frame_00004.exr")).unwrap();
    let err = dataset::build(&mixed, &dir.path().join("ds2"), &options(), &progress::Silent).unwrap_err().to_string();
    assert!(err.contains("frame_00004.exr") && err.contains("resolution 10x6 vs 8x6"), "{err}");

    let seeds = dir.path().join("seeds");
    render_frames(&seeds, 8, 6, 1, 1);
    let reseeded = dir.path().join("reseeded");
    render_frames(&reseeded, 8, 6, 2, 2);
    std::fs::copy(reseeded.join("frame_00004.exr"), seeds.join("frame_00004.exr")).unwrap();
    let err = dataset::build(&seeds, &dir.path().join("ds3"), &options(), &progress::Silent).unwrap_err().to_string();
    assert!(err.contains("seed 2 vs 1"), "{err}");
    for name in ["ds2", "ds2.partial", "ds3", "ds3.partial"] {
        assert!(!dir.path().join(name).exists(), "{name} was left behind");
    }
    let err = dataset::build(&dir.path().join("nowhere"), &out, &options(), &progress::Silent).unwrap_err().to_string();
    assert!(err.contains("nowhere"), "{err}");
}

#[test]
fn non_finite_colour_is_refused_with_its_position_unless_allowed() {
    let dir = tempfile::tempdir().unwrap();
    let (frames, out) = (dir.path().join("frames"), dir.path().join("ds"));
    render_frames(&frames, 8, 6, 1, 2);
    let path = frames.join("frame_00004.exr");
    let (mut frame, info): (Frame, FrameInfo) = Frame::read(&path).unwrap();
    frame.color[2 * 8 + 5][1] = f32::NAN;
    frame.color[3 * 8][0] = f32::INFINITY;
    frame.write(&path, &info).unwrap();
    let err = dataset::build(&frames, &out, &options(), &progress::Silent).unwrap_err().to_string();
    assert!(err.contains("2 NaN or infinite") && err.contains("frame 4 pixel (5, 2) channel 1"), "{err}");
    assert!(!out.exists());
    let report =
        dataset::build(&frames, &out, &BuildOptions { allow_nonfinite: true, ..options() }, &progress::Silent).unwrap();
    assert_eq!(report.manifest.nonfinite_values, 2);
    let stats = dataset::stats::color_statistics(&Dataset::open(&out).unwrap());
    assert_eq!(stats.nonfinite, 2);
    assert!(stats.max.is_finite());
}

#[test]
fn damaged_arrays_and_manifests_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let (frames, out) = (dir.path().join("frames"), dir.path().join("ds"));
    render_frames(&frames, 8, 6, 1, 2);
    dataset::build(&frames, &out, &options(), &progress::Silent).unwrap();

    let albedo = out.join("albedo.npy");
    let bytes = std::fs::read(&albedo).unwrap();
    std::fs::write(&albedo, &bytes[..bytes.len() - 4]).unwrap();
    let err = Dataset::open(&out).err().unwrap().to_string();
    assert!(err.contains("albedo.npy") && err.contains("truncated"), "{err}");

    // The same array as float64: a wrong dtype.
    let header_end = bytes.len() - 2 * 6 * 8 * 3 * 4;
    let mut wrong = bytes[..header_end].to_vec();
    let dtype = wrong.windows(3).position(|w| w == b"<f4").expect("the header names its dtype");
    wrong[dtype + 2] = b'8';
    wrong.extend(std::iter::repeat_n(0u8, 2 * 6 * 8 * 3 * 8));
    std::fs::write(&albedo, wrong).unwrap();
    let err = Dataset::open(&out).err().unwrap().to_string();
    assert!(err.contains("albedo.npy") && err.contains("<f8"), "{err}");
    std::fs::write(&albedo, &bytes).unwrap();
    Dataset::open(&out).unwrap();

    let manifest_path = out.join("manifest.json");
    let manifest = std::fs::read_to_string(&manifest_path).unwrap();
    std::fs::write(&manifest_path, manifest.replace("\"width\": 8", "\"width\": 9")).unwrap();
    let err = Dataset::open(&out).err().unwrap().to_string();
    assert!(err.contains("color.npy") && err.contains("manifest"), "{err}");
    std::fs::write(&manifest_path, "{ not json").unwrap();
    let err = Dataset::open(&out).err().unwrap().to_string();
    assert!(err.contains("manifest.json"), "{err}");
}

#[test]
fn pairs_must_show_the_same_frames_and_noisy_pairs_need_independent_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let build = |name: &str, width: u32, seed: u64| {
        let frames = dir.path().join(format!("{name}-frames"));
        render_frames(&frames, width, 6, seed, 2);
        let out = dir.path().join(name);
        dataset::build(&frames, &out, &options(), &progress::Silent).unwrap();
        out
    };
    let (a, b, same_seed, wide) = (build("a", 8, 1), build("b", 8, 2), build("c", 8, 1), build("d", 10, 2));
    let open = |path: &Path| Dataset::open(path).unwrap();
    assert!(Pair::new(open(&a), open(&b), TargetKind::Noisy).is_ok());
    let err = Pair::new(open(&a), open(&same_seed), TargetKind::Noisy).err().unwrap().to_string();
    assert!(err.contains("share seed 1"), "{err}");
    assert!(Pair::new(open(&a), open(&same_seed), TargetKind::Clean).is_ok());
    let err = Pair::new(open(&a), open(&wide), TargetKind::Clean).err().unwrap().to_string();
    assert!(err.contains("resolution 8x6 vs 10x6"), "{err}");
}

#[test]
fn rebuilding_from_the_same_frames_leaves_the_data_set_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let (frames, out) = (dir.path().join("frames"), dir.path().join("data"));
    render_frames(&frames, 8, 8, 1, 2);
    let first = dataset::build(&frames, &out, &options(), &progress::Silent).unwrap();
    assert!(!first.unchanged);
    let manifest = out.join("manifest.json");
    let written = std::fs::metadata(&manifest).unwrap().modified().unwrap();
    std::thread::sleep(std::time::Duration::from_millis(20));
    let again = dataset::build(&frames, &out, &options(), &progress::Silent).unwrap();
    assert!(again.unchanged);
    assert_eq!(std::fs::metadata(&manifest).unwrap().modified().unwrap(), written);
    assert!(!dir.path().join("data.partial").exists());
    // Other frames (another seed) do replace it.
    render_frames(&frames, 8, 8, 2, 2);
    let other = dataset::build(&frames, &out, &options(), &progress::Silent).unwrap();
    assert!(!other.unchanged);
    assert_eq!(dataset::Dataset::open(&out).unwrap().manifest.seed, 2);
}
