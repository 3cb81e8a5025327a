//! Data set throughput: packing EXR frames, and reading training crops.
//!
//!     cargo bench -p dataset --bench throughput -- [WORK_DIR] [--crop-gb 2]
//!
//! 1. Build: 100 frames of 256x256 are rendered (1 spp, Cornell box), then
//!    packed; reported as MB/s of npy data written (the EXR decode included).
//! 2. Crops: a data set of about `--crop-gb` GB (1024x1024 frames, synthetic
//!    values) is written, then batches of 4 crops of 7 frames x 128 x 128 are
//!    read at random positions, colour (de-modulated, so albedo too) and normal,
//!    as training reads them. "Cold" evicts the files from the page cache
//!    (posix_fadvise DONTNEED) before each batch; "warm" reads them cached.

use std::fs::File;
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::time::Instant;

use dataset::npy::ArrayWriter;
use dataset::{Buffer, BuildOptions, Crop, Dataset, Manifest};
use render::{ExistingFrames, RenderSettings, SequenceJob};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let crop_gb: f64 = args
        .iter()
        .position(|a| a == "--crop-gb")
        .map_or(2.0, |i| args[i + 1].parse().expect("--crop-gb takes a number"));
    let work = args.first().filter(|a| !a.starts_with("--")).map(PathBuf::from).unwrap_or_else(std::env::temp_dir);
    let work = work.join("sppkit-dataset-bench");
    std::fs::create_dir_all(&work).unwrap();

    build_throughput(&work);
    crop_reads(&work, crop_gb);
    std::fs::remove_dir_all(&work).unwrap();
}

fn build_throughput(work: &Path) {
    let frames = work.join("frames");
    let scene = scene::Scene::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/cornell-box")).unwrap();
    let camera_path = scene.camera_path();
    let job = SequenceJob {
        scene: &scene,
        camera_path: &camera_path,
        camera_name: "camera.toml".into(),
        settings: RenderSettings {
            width: 256,
            height: 256,
            spp: 1,
            seed: 1,
            max_bounces: 1,
            aovs_only: false,
            materials: Default::default(),
            masking: Default::default(),
        },
        frames: 0..100,
        out_dir: frames.clone(),
        existing: ExistingFrames::Keep,
        lockstep: None,
    };
    render::render_sequence(&job, &progress::Silent).unwrap();
    let options = BuildOptions { demodulation_epsilon: 0.01, allow_nonfinite: false, frame_range: None, guides: None };
    let start = Instant::now();
    let report = dataset::build(&frames, &work.join("built"), &options, &progress::Silent).unwrap();
    let seconds = start.elapsed().as_secs_f64();
    println!(
        "build: 100 frames 256x256 -> {:.1} MB of npy in {seconds:.2} s: {:.0} MB/s ({:.1} frames/s)",
        report.bytes_written as f64 / 1e6,
        report.bytes_written as f64 / 1e6 / seconds,
        100.0 / seconds
    );
}

fn crop_reads(work: &Path, gigabytes: f64) {
    let (height, width) = (1024usize, 1024usize);
    let frame_bytes = (height * width * 3 * 4) as f64;
    let frames = ((gigabytes * 1e9 / (3.0 * frame_bytes)).ceil() as usize).max(8);
    let folder = work.join("large");
    std::fs::create_dir_all(&folder).unwrap();
    let shape = [frames as u64, height as u64, width as u64, 3];
    let values: Vec<f32> = (0..height * width * 3).map(|i| (i % 977) as f32 / 977.0).collect();
    for name in ["color.npy", "albedo.npy", "normal.npy"] {
        let mut writer = ArrayWriter::create(&folder.join(name), shape).unwrap();
        for _ in 0..frames {
            writer.write_frame(&values).unwrap();
        }
        writer.finish().unwrap();
    }
    let manifest = Manifest {
        format_version: dataset::FORMAT_VERSION,
        scene: "synthetic".into(),
        scene_digest: String::new(),
        camera: String::new(),
        camera_digest: String::new(),
        spp: 1,
        seed: 0,
        max_bounces: 1,
        width,
        height,
        frames: 0..frames as u32,
        renderer: String::new(),
        demodulation_epsilon: 0.01,
        nonfinite_values: 0,
        source: String::new(),
        guides: None,
        prefiltered: None,
        accumulation: None,
    };
    std::fs::write(folder.join(dataset::MANIFEST), serde_json::to_string(&manifest).unwrap()).unwrap();
    let dataset = Dataset::open(&folder).unwrap();
    let total_gb = 3.0 * frames as f64 * frame_bytes / 1e9;

    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = |bound: usize| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state % bound as u64) as usize
    };
    for cold in [true, false] {
        let batches = if cold { 20 } else { 200 };
        let mut seconds = 0.0;
        for _ in 0..batches {
            if cold {
                evict(&folder);
            }
            let start = Instant::now();
            for _ in 0..4 {
                let (t, y, x) = (next(frames - 7), next(height - 128), next(width - 128));
                let crop = Crop { frames: t..t + 7, rows: y..y + 128, columns: x..x + 128 };
                std::hint::black_box(dataset.read_crop(Buffer::DemodulatedColor, &crop).unwrap());
                std::hint::black_box(dataset.read_crop(Buffer::Normal, &crop).unwrap());
            }
            seconds += start.elapsed().as_secs_f64();
        }
        println!(
            "crops ({}, {total_gb:.1} GB data set of {frames} frames 1024x1024): {:.1} batches/s of 4x7x128x128, {:.1} ms per batch",
            if cold { "cold" } else { "warm" },
            batches as f64 / seconds,
            1e3 * seconds / batches as f64
        );
    }
}

/// Drops the data set's pages from the page cache.
fn evict(folder: &Path) {
    for name in ["color.npy", "albedo.npy", "normal.npy"] {
        let file = File::open(folder.join(name)).unwrap();
        // Safety: a plain system call on an open descriptor.
        let result = unsafe { libc::posix_fadvise(file.as_raw_fd(), 0, 0, libc::POSIX_FADV_DONTNEED) };
        assert_eq!(result, 0, "posix_fadvise failed");
    }
}
