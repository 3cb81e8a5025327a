use std::path::{Path, PathBuf};

use dataset::npy::ArrayWriter;
use report::{Entry, ReportInput, StudyScores};

const SIZE: usize = 24;

fn write_dataset(dir: &Path, seed: u64, value: impl Fn(usize, usize, usize) -> f32) {
    std::fs::create_dir_all(dir).unwrap();
    let shape = [2, SIZE as u64, SIZE as u64, 3];
    for (name, buffer) in [("color.npy", 0), ("albedo.npy", 1), ("normal.npy", 2)] {
        let mut writer = ArrayWriter::create(&dir.join(name), shape).unwrap();
        for t in 0..2 {
            let values: Vec<f32> = (0..SIZE * SIZE * 3)
                .map(|i| match buffer {
                    0 => value(t, i / 3, i % 3),
                    1 => 0.5,
                    _ => 1.0,
                })
                .collect();
            writer.write_frame(&values).unwrap();
        }
        writer.finish().unwrap();
    }
    let manifest = dataset::Manifest {
        format_version: dataset::FORMAT_VERSION,
        scene: "synthetic".into(),
        scene_digest: "d".into(),
        camera: "c".into(),
        camera_digest: "c".into(),
        spp: 1,
        seed,
        max_bounces: 1,
        width: SIZE,
        height: SIZE,
        frames: 10..12,
        renderer: "test".into(),
        demodulation_epsilon: 0.01,
        nonfinite_values: 0,
        source: "synthetic".into(),
        guides: None,
        prefiltered: None,
        accumulation: None,
    };
    std::fs::write(dir.join(dataset::MANIFEST), serde_json::to_string(&manifest).unwrap()).unwrap();
}

fn write_frame(path: &Path, value: f32) {
    let n = SIZE * SIZE;
    let frame = frames::Frame {
        width: SIZE,
        height: SIZE,
        color: vec![[value; 3]; n],
        albedo: vec![[0.5; 3]; n],
        normal: vec![[0.0, 0.0, 1.0]; n],
        depth: vec![1.0; n],
    };
    let info = frames::FrameInfo {
        spp: 1,
        seed: 1,
        frame: 11,
        max_bounces: 1,
        aovs_only: false,
        materials: frames::Materials::Full,
        masking: frames::Masking::HeightCorrelated,
        scene: "s".into(),
        scene_digest: "d".into(),
        camera: "c".into(),
        camera_digest: "c".into(),
        nonfinite_samples: 0,
        renderer: "test".into(),
    };
    frame.write(path, &info).unwrap();
}

struct Fixture {
    _dir: tempfile::TempDir,
    root: PathBuf,
    input: ReportInput,
}

fn fixture() -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().to_path_buf();
    write_dataset(&root.join("noisy"), 1, |t, p, c| ((t * 7 + p * 3 + c) % 5) as f32 * 0.4);
    write_dataset(&root.join("reference"), 2, |_, _, _| 0.4);
    let table1 = root.join("table1");
    std::fs::create_dir_all(&table1).unwrap();
    std::fs::write(
        table1.join("stats.csv"),
        "dataset,spp,frames,min,max,mean,variance,p999,nonfinite\nout/x/data/noisy,1,2,0,1.6,0.8,0.32,1.6,0\n",
    )
    .unwrap();
    std::fs::write(
        root.join("none.json"),
        r#"{"input": "noisy", "target": "reference", "scored": "input (no denoising)", "frames": [],
            "mean": {"psnr": 12.3456, "rmse": 0.25, "ssim": 0.1, "ssim_global": 0.2}, "tpsnr": 11.0}"#,
    )
    .unwrap();
    std::fs::write(
        root.join("model.json"),
        r#"{"input": "noisy", "target": "reference", "scored": "model", "frames": [],
            "mean": {"psnr": "inf", "rmse": 0.0, "ssim": 1.0, "ssim_global": 1.0}, "tpsnr": "inf"}"#,
    )
    .unwrap();
    std::fs::write(
        root.join("curves.csv"),
        "epoch,loss,learning_rate,val_psnr,val_rmse,val_ssim,val_ssim_global,seconds\n1,2.0,0.001,20,0.1,0.5,0.6,1.0\n2,1.0,0.001,22,0.08,0.6,0.7,1.0\n",
    )
    .unwrap();
    std::fs::create_dir_all(root.join("denoised")).unwrap();
    write_frame(&root.join("denoised").join(frames::file_name(11)), 0.4);
    let input = ReportInput {
        title: "test report".into(),
        description: "a <synthetic> pipeline".into(),
        table1_dir: table1,
        entries: vec![
            Entry {
                name: "no-denoising".into(),
                label: "No denoising".into(),
                evaluation: root.join("none.json"),
                curves: None,
                denoised: None,
                study: None,
            },
            Entry {
                name: "perfect".into(),
                label: "Perfect model".into(),
                evaluation: root.join("model.json"),
                curves: Some(root.join("curves.csv")),
                denoised: Some(root.join("denoised")),
                study: Some(StudyScores { psnr: 28.75, rmse: 0.03708, ssim: 0.8262 }),
            },
        ],
        figures: vec![("Curves".into(), vec!["perfect".into()])],
        validation_input: root.join("noisy"),
        validation_target: root.join("reference"),
        figure_frame: 1,
        figure_crop: [4, 6, 12],
        findings: vec!["1. Something holds.".into()],
        table_notes: vec!["OIDN: skipped (a reason).".into()],
    };
    Fixture { _dir: dir, root, input }
}

#[test]
fn the_report_has_both_tables_the_figures_and_a_self_contained_page() {
    let fixture = fixture();
    let out = fixture.root.join("report");
    let md_path = report::write(&fixture.input, &out).unwrap();
    let md = std::fs::read_to_string(md_path).unwrap();
    assert!(md.contains("| No denoising | 12.35 | 0.25000 | 0.2000 | 0.1000 | 11.00 | – | – | – |"), "{md}");
    assert!(
        md.contains("| Perfect model | inf | 0.00000 | 1.0000 | 1.0000 | inf | 28.75 | 0.03708 | 0.8262 |"),
        "{md}"
    );
    assert!(md.contains("| noisy | 1 | 2 | 0.0000 | 1.6000 | 0.8000 | 0.3200 | 1.6000 |"), "{md}");
    assert!(md.contains("1. Something holds."));
    assert!(md.contains("OIDN: skipped (a reason)."), "notes under Table 2");
    for file in ["curves-1.png", "crop-input.png", "crop-perfect.png", "crop-reference.png"] {
        assert!(md.contains(&format!("({file})")), "{file} is linked");
        let image = image::open(out.join(file)).unwrap();
        if file.starts_with("crop") {
            assert_eq!((image.width(), image.height()), (12, 12));
        }
    }
    // The reference is flat 0.4 and so is the model's output: their crops are identical.
    assert_eq!(
        std::fs::read(out.join("crop-perfect.png")).unwrap(),
        std::fs::read(out.join("crop-reference.png")).unwrap()
    );
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("a &lt;synthetic&gt; pipeline"), "text is escaped");
    let sources: Vec<&str> = html.split("src=\"").skip(1).collect();
    assert_eq!(sources.len(), 4, "one curve figure and three crops");
    assert!(sources.iter().all(|s| s.starts_with("data:image/png;base64,")), "every image is embedded");
}

#[test]
fn a_missing_output_frame_or_a_bad_evaluation_is_an_error_naming_the_file() {
    let mut fixture = fixture();
    let out = fixture.root.join("report");
    std::fs::remove_file(fixture.root.join("denoised").join(frames::file_name(11))).unwrap();
    let err = report::write(&fixture.input, &out).unwrap_err().to_string();
    assert!(err.contains("frame_00011.exr"), "{err}");
    std::fs::write(fixture.root.join("model.json"), r#"{"mean": {"psnr": 1.0}}"#).unwrap();
    fixture.input.entries[1].denoised = None;
    let err = report::write(&fixture.input, &out).unwrap_err().to_string();
    assert!(err.contains("model.json") && err.contains("rmse"), "{err}");
}

#[test]
fn models_not_evaluated_yet_are_listed_not_fatal() {
    let mut fixture = fixture();
    fixture.input.entries[1].evaluation = fixture.root.join("not-yet.json");
    let out = fixture.root.join("report");
    let md = std::fs::read_to_string(report::write(&fixture.input, &out).unwrap()).unwrap();
    assert!(md.contains("Not evaluated yet: Perfect model."), "{md}");
    assert!(md.contains("| No denoising | 12.35 |"));
    assert!(!out.join("crop-perfect.png").exists());
}
