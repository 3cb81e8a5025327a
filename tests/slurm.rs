//! `sppkit pipeline slurm` on a real Slurm: the demo pipeline, submitted as
//! jobs, cancelled midway through a render and submitted again, makes the
//! files `make` makes. Skipped, saying so, where no Slurm answers; .ci/run
//! starts a single-node one with bench/slurm-local.sh.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant, SystemTime};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn sppkit(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sppkit")).args(args).current_dir(repo()).output().unwrap()
}

#[track_caller]
fn assert_success(output: &Output) {
    assert!(
        output.status.success(),
        "failed: {}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
}

fn slurm_answers() -> bool {
    Command::new("sinfo").arg("--noheader").output().is_ok_and(|o| o.status.success() && !o.stdout.is_empty())
}

/// The demo pipeline writing into `dir/NAME`; returns its file and its output folder.
fn demo_copy(dir: &Path, name: &str) -> (PathBuf, PathBuf) {
    let text = std::fs::read_to_string(repo().join("pipelines/demo.toml")).unwrap();
    let out = dir.join(name);
    assert!(text.contains("out = \"out/demo\""));
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text.replace("out = \"out/demo\"", &format!("out = \"{}\"", out.display()))).unwrap();
    (path, out)
}

/// Job ids of the last submission, from `OUT/slurm/jobs.tsv`.
fn submitted_jobs(out: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(out.join("slurm/jobs.tsv")).unwrap_or_default();
    text.lines()
        .filter_map(|line| line.split_once('\t'))
        .flat_map(|(_, ids)| ids.split_whitespace())
        .map(str::to_string)
        .collect()
}

fn queued(jobs: &[String]) -> bool {
    let output = Command::new("squeue").args(["--noheader", "--format=%F"]).output().unwrap();
    String::from_utf8_lossy(&output.stdout).lines().any(|id| jobs.iter().any(|job| job == id.trim()))
}

#[track_caller]
fn wait_for(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < limit, "waited {limit:?} for {what}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn files_under(root: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let mut folders = vec![root.to_path_buf()];
    while let Some(folder) = folders.pop() {
        for entry in std::fs::read_dir(&folder).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() { folders.push(path) } else { found.push(path.strip_prefix(root).unwrap().to_path_buf()) }
        }
    }
    found.sort();
    found
}

/// What must be equal between two runs of a file both made: text with the
/// run's folder named the same, curves without their timing column, reports
/// without OIDN's timing.
fn comparable(path: &Path, bytes: Vec<u8>, out: &Path) -> Vec<u8> {
    let name = path.file_name().unwrap().to_string_lossy();
    if name == "complete" {
        // The files a folder holds; their sizes vary with what the comparison
        // leaves out (a checkpoint's parameter ids, curves.csv's timings).
        let listing = String::from_utf8(bytes).unwrap();
        let files: Vec<&str> = listing.lines().filter_map(|line| line.split_once(' ').map(|(_, file)| file)).collect();
        return files.join("\n").into_bytes();
    }
    let text_like = ["json", "toml", "md", "html", "csv"].iter().any(|ext| name.ends_with(&format!(".{ext}")));
    if !text_like {
        return bytes;
    }
    let text = String::from_utf8(bytes).unwrap().replace(&out.display().to_string(), "OUT");
    let lines = text.lines().filter(|line| !line.contains("ms/frame"));
    let lines: Vec<String> = if name == "curves.csv" {
        lines.map(|line| line.rsplit_once(',').map_or(line, |(kept, _seconds)| kept).to_string()).collect()
    } else {
        lines.map(str::to_string).collect()
    };
    lines.join("\n").into_bytes()
}

#[test]
fn the_demo_pipeline_on_slurm_cancelled_midway_and_resubmitted_makes_what_make_makes() {
    if !slurm_answers() {
        testing::skip("no Slurm answers (`sinfo`); bench/slurm-local.sh starts one, as .ci/run does");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let cluster = dir.path().join("cluster.toml");
    std::fs::write(&cluster, "frames_per_task = 4\n").unwrap();
    let (pipeline, out) = demo_copy(dir.path(), "slurm");
    let submit = || {
        sppkit(&["pipeline", "slurm", "--pipeline", pipeline.to_str().unwrap(), "--cluster", cluster.to_str().unwrap()])
    };

    assert_success(&submit());
    // Cancel every job once the reference render has written its first frame,
    // which leaves that render part done.
    let reference = out.join("frames/classroom-ref");
    wait_for("the first reference frame", Duration::from_secs(600), || reference.join("frame_00000.exr").exists());
    let jobs = submitted_jobs(&out);
    assert_success(&Command::new("scancel").args(&jobs).output().unwrap());
    wait_for("the cancelled jobs to leave the queue", Duration::from_secs(120), || !queued(&jobs));
    assert!(!reference.join("complete").exists(), "cancelled before the render finished");
    let kept: Vec<(PathBuf, SystemTime)> = std::fs::read_dir(&reference)
        .unwrap()
        .map(|entry| entry.unwrap().path())
        .filter(|path| path.extension().is_some_and(|e| e == "exr") && !path.to_string_lossy().contains(".partial"))
        .map(|path| (path.clone(), path.metadata().unwrap().modified().unwrap()))
        .collect();
    assert!(!kept.is_empty());

    let status = sppkit(&["pipeline", "status", "--pipeline", pipeline.to_str().unwrap()]);
    assert_success(&status);
    let status = String::from_utf8_lossy(&status.stdout).to_string();
    let line = status.lines().find(|line| line.starts_with("render classroom-ref:")).unwrap();
    assert!(line.contains("not done") && line.contains("failed or cancelled"), "{status}");
    assert_success(&submit());

    // Meanwhile, the same pipeline through make.
    let (make_pipeline, make_out) = demo_copy(dir.path(), "make");
    let makefile = dir.path().join("make.mk");
    assert_success(&sppkit(&[
        "pipeline",
        "makefile",
        "--pipeline",
        make_pipeline.to_str().unwrap(),
        "--out",
        makefile.to_str().unwrap(),
    ]));
    let report = make_out.join("report/report.md");
    let make = Command::new("make")
        .args(["-f", makefile.to_str().unwrap(), &format!("SPPKIT={}", env!("CARGO_BIN_EXE_sppkit")), "PYTHON=python3"])
        .arg(&report)
        .current_dir(repo())
        .output()
        .unwrap();
    assert_success(&make);

    let jobs = submitted_jobs(&out);
    wait_for("the resubmitted jobs", Duration::from_secs(1800), || !queued(&jobs));
    let status = sppkit(&["pipeline", "status", "--pipeline", pipeline.to_str().unwrap()]);
    let status = String::from_utf8_lossy(&status.stdout).to_string();
    assert!(out.join("report/report.md").exists(), "the Slurm run did not finish:\n{status}");
    assert!(status.lines().all(|line| line.ends_with(": done")), "{status}");
    for (path, modified) in &kept {
        assert_eq!(path.metadata().unwrap().modified().unwrap(), *modified, "{} was rendered again", path.display());
    }

    // Checkpoints hold burn's random parameter ids, so models are compared by
    // their curves and their evaluation; timings, locks and job files differ.
    let skipped = |path: &Path| {
        let name = path.to_string_lossy();
        name.starts_with("slurm/")
            || [".lock", ".bpk", "SHA256SUMS", "timing.json"].iter().any(|end| name.ends_with(end))
    };
    let made = files_under(&make_out);
    assert!(made.iter().filter(|p| p.extension().is_some_and(|e| e == "exr")).count() > 100);
    for file in made.iter().filter(|path| !skipped(path)) {
        let slurm_file = out.join(file);
        assert!(slurm_file.exists(), "the Slurm run made no {}", file.display());
        let expected = comparable(file, std::fs::read(make_out.join(file)).unwrap(), &make_out);
        let got = comparable(file, std::fs::read(&slurm_file).unwrap(), &out);
        assert!(expected == got, "{} differs between make and Slurm", file.display());
    }
}
