mod common;

use std::ops::ControlFlow;
use std::path::Path;

use burn::tensor::Device;
use common::{Pixel, hash01, write_dataset};
use dataset::TargetKind;
use dataset::batches::{BatchOrder, BatchShape};
use denoise::config::{PairConfig, ValidationConfig};
use denoise::schedule::Schedule;
use denoise::{Loss, NetworkConfig, OutputInit, TrainConfig, TrainedModel, train};

fn smooth(t: usize, y: usize, x: usize, c: usize) -> f32 {
    0.5 + 0.4 * ((x as f32 * 0.3 + t as f32 * 0.2 + c as f32).sin() * (y as f32 * 0.25).cos())
}

/// A noisy input and its clean target, which is what the input averages to.
fn write_pair(dir: &Path, width: usize, height: usize, frames: usize) {
    let albedo = [0.8, 0.6, 0.4];
    let normal = [0.0, 0.0, 1.0];
    write_dataset(&dir.join("input"), frames, width, height, 1, |t, y, x| Pixel {
        color: [0, 1, 2].map(|c| smooth(t, y, x, c) * 2.0 * hash01(t, y * 1000 + x, c, 9) * albedo[c]),
        albedo,
        normal,
    });
    write_dataset(&dir.join("target"), frames, width, height, 2, |t, y, x| Pixel {
        color: [0, 1, 2].map(|c| smooth(t, y, x, c) * albedo[c]),
        albedo,
        normal,
    });
}

fn config(dir: &Path, loss: Loss, epochs: u32) -> TrainConfig {
    TrainConfig {
        seed: 17,
        loss,
        epochs,
        batches_per_epoch: 8,
        init_from: None,
        schedule: Schedule::study(1e-2, false),
        network: NetworkConfig { encoder_widths: vec![8, 8], bottleneck_width: 8, ..NetworkConfig::default() },
        batch: BatchShape { crop: 16, frames: 3, size: 2, order: BatchOrder::Independent },
        validation: Some(ValidationConfig { input: dir.join("input"), target: dir.join("target"), frames: Some(2) }),
        pairs: vec![PairConfig {
            input: dir.join("input"),
            target: dir.join("target"),
            target_kind: TargetKind::Clean,
        }],
    }
}

fn quiet() -> progress::Silent {
    progress::Silent
}

#[test]
fn a_tiny_model_overfits_a_tiny_sequence() {
    let dir = tempfile::tempdir().unwrap();
    write_pair(dir.path(), 16, 16, 4);
    let device = Device::flex().autodiff();
    // The study's He-initialised output layer, so that the loss starts far
    // from where training takes it (a target-mean start is already near the
    // best constant output).
    let mut config = config(dir.path(), Loss::L2, 30);
    config.network.output_init = OutputInit::He;
    let summary = train(&config, &dir.path().join("model"), &device, &quiet(), |_| ControlFlow::Continue(())).unwrap();
    let first = summary.epochs.first().unwrap().loss;
    let last = summary.epochs.last().unwrap().loss;
    let losses: Vec<f64> = summary.epochs.iter().map(|e| e.loss).collect();
    // From the He-initialised output to the level of a small network on a
    // 16x16 sequence (the real-data check is the command line's test that 100
    // steps beat the noisy input).
    assert!(last * 5.0 < first, "loss went from {first} to {last}: {losses:?}");
    let validation = summary.epochs.last().unwrap().validation.unwrap();
    let initial = summary.epochs.first().unwrap().validation.unwrap();
    assert!(validation.psnr > initial.psnr, "validation PSNR {} -> {}", initial.psnr, validation.psnr);
}

#[test]
fn an_interrupted_run_resumes_to_the_same_weights() {
    let dir = tempfile::tempdir().unwrap();
    write_pair(dir.path(), 32, 32, 5);
    let mut config = config(dir.path(), Loss::Hdr, 4);
    // Sequential batches carry the recurrent state from batch to batch.
    config.batch.order = BatchOrder::Sequential;
    let device = Device::flex().autodiff();
    let whole = dir.path().join("whole");
    let resumed = dir.path().join("resumed");
    train(&config, &whole, &device, &quiet(), |_| ControlFlow::Continue(())).unwrap();
    let interrupted = train(&config, &resumed, &device, &quiet(), |record| {
        if record.epoch == 2 { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    })
    .unwrap();
    assert_eq!(interrupted.epochs.len(), 2);
    let rest = train(&config, &resumed, &device, &quiet(), |_| ControlFlow::Continue(())).unwrap();
    assert_eq!(rest.resumed_from, Some(2));
    assert_eq!(rest.epochs.iter().map(|e| e.epoch).collect::<Vec<_>>(), [3, 4]);

    // Parameter ids differ between runs, so compare what the weights compute.
    let output = |model: &Path| -> Vec<f32> {
        let trained = TrainedModel::load(model, &Device::flex()).unwrap();
        assert_eq!(trained.epoch, 4);
        let input = dataset::Dataset::open(&dir.path().join("input")).unwrap();
        let mut sequence = trained.sequence(&input, 0..2, &Device::flex());
        let mut values = Vec::new();
        while let Some(frame) = sequence.next_frame() {
            values.extend(frame.unwrap().1.rgb.into_iter().flatten());
        }
        values
    };
    let (a, b) = (output(&whole), output(&resumed));
    assert!(a == b, "resumed training computed other weights: first outputs {:?} vs {:?}", &a[..4], &b[..4]);
    let curves = |model: &Path| -> Vec<String> {
        let text = std::fs::read_to_string(model.join("curves.csv")).unwrap();
        // Everything but the seconds column (and the device line, kept whole).
        text.lines().map(|l| l.rsplit_once(',').map_or(l, |(kept, _seconds)| kept).to_string()).collect()
    };
    assert_eq!(curves(&whole), curves(&resumed));
    assert_eq!(curves(&whole).len(), 6);
    assert_eq!(curves(&whole)[0], "# from epoch 1: Flex(Cpu)", "a run resumed on the same device is one run");

    // A finished run does nothing when run again.
    let again = train(&config, &whole, &device, &quiet(), |_| ControlFlow::Continue(())).unwrap();
    assert!(again.epochs.is_empty());
}

#[test]
fn resuming_with_another_configuration_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    write_pair(dir.path(), 16, 16, 3);
    let device = Device::flex().autodiff();
    let model = dir.path().join("model");
    train(&config(dir.path(), Loss::L1, 1), &model, &device, &quiet(), |_| ControlFlow::Continue(())).unwrap();
    let err = train(&config(dir.path(), Loss::L2, 1), &model, &device, &quiet(), |_| ControlFlow::Continue(()))
        .err()
        .expect("a changed loss must not resume")
        .to_string();
    assert!(err.contains("another configuration"), "{err}");
    assert!(err.contains("loss: saved \"l1\", given \"l2\""), "{err}");
    assert_eq!(err.matches(", given ").count(), 1, "only the key that differs: {err}");
}

#[test]
fn validation_frames_beyond_the_data_set_or_zero_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    write_pair(dir.path(), 16, 16, 3);
    let device = Device::flex().autodiff();
    let run = |frames: usize| {
        let mut config = config(dir.path(), Loss::L1, 1);
        config.validation.as_mut().unwrap().frames = Some(frames);
        train(&config, &dir.path().join(format!("model-{frames}")), &device, &quiet(), |_| ControlFlow::Continue(()))
            .err()
            .map(|err| err.to_string())
    };
    let beyond = run(4).expect("4 validation frames of a 3-frame data set");
    assert!(beyond.contains("validation.frames is 4 but this data set has 3 frames"), "{beyond}");
    assert!(!dir.path().join("model-4").exists(), "a refused run leaves no model folder");
    let zero = run(0).expect("zero validation frames");
    assert!(zero.contains("validation.frames must be at least 1"), "{zero}");
    assert_eq!(run(3), None, "every frame is allowed");
}

#[test]
fn init_from_starts_from_another_models_weights() {
    let dir = tempfile::tempdir().unwrap();
    write_pair(dir.path(), 16, 16, 3);
    let device = Device::flex().autodiff();
    let pretrained = dir.path().join("pretrained");
    train(&config(dir.path(), Loss::L1, 3), &pretrained, &device, &quiet(), |_| ControlFlow::Continue(())).unwrap();
    let mut finetune = config(dir.path(), Loss::Hdr, 1);
    finetune.init_from = Some(pretrained.clone());
    finetune.seed = 99;
    let tuned = dir.path().join("tuned");
    let from_pretrained = train(&finetune, &tuned, &device, &quiet(), |_| ControlFlow::Continue(())).unwrap();
    finetune.init_from = None;
    let from_scratch =
        train(&finetune, &dir.path().join("scratch"), &device, &quiet(), |_| ControlFlow::Continue(())).unwrap();
    let psnr = |s: &denoise::training::TrainSummary| s.epochs[0].validation.unwrap().psnr;
    assert!(psnr(&from_pretrained) > psnr(&from_scratch), "{} vs {}", psnr(&from_pretrained), psnr(&from_scratch));

    let mut other_network = config(dir.path(), Loss::Hdr, 1);
    other_network.init_from = Some(pretrained);
    other_network.network.encoder_widths = vec![8, 12];
    let err = train(&other_network, &dir.path().join("bad"), &device, &quiet(), |_| ControlFlow::Continue(()))
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("init_from's network"), "{err}");
}

#[test]
fn denoising_keeps_any_resolution_and_remodulates_by_the_input_albedo() {
    let dir = tempfile::tempdir().unwrap();
    write_pair(dir.path(), 16, 16, 3);
    let device = Device::flex().autodiff();
    let model = dir.path().join("model");
    train(&config(dir.path(), Loss::L1, 1), &model, &device, &quiet(), |_| ControlFlow::Continue(())).unwrap();
    let trained = TrainedModel::load(&model, &Device::flex()).unwrap();
    assert_eq!(trained.epoch, 1);

    // Two odd-sized sequences (not multiples of the network's 4) with the same
    // de-modulated colour but different albedos: the network sees the same
    // input, so the outputs differ exactly by the ratio of (albedo + eps).
    let eps = dataset::modulation::DEFAULT_EPSILON;
    let (bright, dark) = ([0.8f32, 0.6, 0.4], [0.2f32, 0.3, 0.1]);
    let write = |name: &str, albedo: [f32; 3]| {
        write_dataset(&dir.path().join(name), 2, 37, 21, 1, |t, y, x| Pixel {
            color: [0, 1, 2].map(|c| smooth(t, y, x, c) * hash01(t, y * 1000 + x, c, 5) * (albedo[c] + eps)),
            albedo,
            normal: [0.0, 0.0, 1.0],
        });
    };
    write("bright", bright);
    write("dark", dark);
    let out = |name: &str| {
        let frames = dir.path().join(format!("{name}-frames"));
        let count =
            denoise::denoise_dataset(&trained, &dir.path().join(name), &frames, &Device::flex(), &quiet()).unwrap();
        assert_eq!(count, 2);
        ["frame_00000.exr", "frame_00001.exr"].map(|f| eval::read_exr_rgb(&frames.join(f)).unwrap())
    };
    for (a, b) in out("bright").iter().zip(&out("dark")) {
        assert_eq!((a.width, a.height), (37, 21));
        for (p, q) in a.rgb.iter().zip(&b.rgb) {
            for c in 0..3 {
                let ratio = (bright[c] + eps) / (dark[c] + eps);
                assert!((p[c] - q[c] * ratio).abs() <= 1e-4 * p[c].abs().max(1e-3), "{} vs {} x {ratio}", p[c], q[c]);
            }
        }
    }
}

#[test]
fn a_model_folder_without_checkpoints_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let err = TrainedModel::load(dir.path(), &Device::flex()).err().unwrap().to_string();
    assert!(err.contains("no config.toml"), "{err}");
}

#[test]
fn a_damaged_checkpoint_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    write_pair(dir.path(), 16, 16, 3);
    let device = Device::flex().autodiff();
    let model = dir.path().join("model");
    train(&config(dir.path(), Loss::L1, 2), &model, &device, &quiet(), |_| ControlFlow::Continue(())).unwrap();
    let sums = std::fs::read_to_string(model.join("checkpoints/SHA256SUMS")).unwrap();
    let names: Vec<&str> = sums.lines().map(|line| line.split_once("  ").unwrap().1).collect();
    // Every epoch's weights, and the optimizer state of the last epoch only.
    assert_eq!(names, ["epoch-0001.bpk", "epoch-0002.bpk", "optimizer-epoch-0002.bpk"]);
    TrainedModel::load(&model, &Device::flex()).unwrap();

    let weights = model.join("checkpoints/epoch-0002.bpk");
    let mut bytes = std::fs::read(&weights).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x10;
    std::fs::write(&weights, &bytes).unwrap();
    let err = TrainedModel::load(&model, &Device::flex()).err().expect("a flipped bit must not load").to_string();
    assert!(err.contains("epoch-0002.bpk") && err.contains("does not match its SHA-256"), "{err}");
    let err = train(&config(dir.path(), Loss::L1, 2), &model, &device, &quiet(), |_| ControlFlow::Continue(()))
        .err()
        .expect("resuming from a damaged checkpoint must fail")
        .to_string();
    assert!(err.contains("does not match its SHA-256"), "{err}");
}

#[test]
fn a_batch_larger_than_the_machines_memory_is_refused_with_the_figure() {
    if !cfg!(target_os = "linux") {
        testing::skip("the available memory is read from Linux's /proc/meminfo");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    write_pair(dir.path(), 16, 16, 3);
    let mut config = config(dir.path(), Loss::L1, 1);
    config.network = NetworkConfig::default();
    config.batch = BatchShape { crop: 128, frames: 7, size: 100_000, order: BatchOrder::Independent };
    let model = dir.path().join("model");
    let err = train(&config, &model, &Device::flex().autodiff(), &quiet(), |_| ControlFlow::Continue(()))
        .err()
        .expect("100000 crops of 7 frames of 128x128 do not fit")
        .to_string();
    assert!(err.contains("batch: 100000 crops x 7 frames of 128x128, with a network of"), "{err}");
    assert!(err.contains("GiB available"), "{err}");
    assert!(!model.exists(), "a refused run leaves no model folder");

    // A small batch, but a network whose weights and Adam state alone do not fit.
    config.batch = BatchShape { crop: 32, frames: 1, size: 1, order: BatchOrder::Independent };
    config.network.encoder_widths = vec![60_000; 5];
    let err = config.validate().unwrap_err();
    assert!(err.contains("with a network of"), "{err}");
    config.network.encoder_widths = vec![8; 17];
    assert!(config.validate().unwrap_err().contains("17 levels; at most 16"));
    config.network.encoder_widths = vec![100_000];
    assert!(config.validate().unwrap_err().contains("width 100000 is more than the 65536"));
}

/// A copy of the data set `source` whose `prefiltered.npy` is `scale` times
/// the clean target's colour: a prefilter that is off by a known factor.
fn write_prefiltered(dir: &Path, source: &Path, clean: &Path, scale: f32) {
    std::fs::create_dir_all(dir).unwrap();
    for name in dataset::ARRAYS {
        std::fs::copy(source.join(name), dir.join(name)).unwrap();
    }
    let clean = dataset::npy::MappedArray::open(&clean.join("color.npy")).unwrap();
    let [frames, height, width, _] = clean.shape;
    let shape = [frames as u64, height as u64, width as u64, 3];
    let mut writer = dataset::npy::ArrayWriter::create(&dir.join(dataset::PREFILTERED_ARRAY), shape).unwrap();
    for t in 0..frames {
        writer.write_frame(&clean.frame(t).iter().map(|v| v * scale).collect::<Vec<_>>()).unwrap();
    }
    writer.finish().unwrap();
    let mut manifest = dataset::Manifest::load(&source.join(dataset::MANIFEST)).unwrap();
    manifest.prefiltered =
        Some(dataset::Prefiltered { denoiser: "the clean image, scaled".into(), settings: "".into() });
    std::fs::write(dir.join(dataset::MANIFEST), serde_json::to_string_pretty(&manifest).unwrap()).unwrap();
}

#[test]
fn a_refining_network_starts_as_its_prefilter_and_learns_to_correct_it() {
    let dir = tempfile::tempdir().unwrap();
    write_pair(dir.path(), 16, 16, 4);
    let prefiltered = dir.path().join("prefiltered");
    write_prefiltered(&prefiltered, &dir.path().join("input"), &dir.path().join("target"), 0.6);
    let mut config = config(dir.path(), Loss::L2, 40);
    config.network.features = denoise::Features::PrefilteredColorNormalAlbedo;
    config.network.output_init = OutputInit::Zero;
    // A rate at which no step takes the factor past its bound of 2, where the
    // clamp would hold it with no gradient.
    config.schedule = Schedule::study(1e-3, false);
    config.pairs[0].input = prefiltered.clone();
    config.validation.as_mut().unwrap().input = prefiltered.clone();
    config.validate().unwrap();

    // Untrained, it returns the prefiltered radiance: exp(0) times it, undone
    // from the network input's x^0.2 and re-modulated (a few ulps off).
    let device = Device::flex();
    let network = config.network.init(config.seed, &device);
    let data = dataset::Dataset::open(&prefiltered).unwrap();
    let mut sequence = denoise::SequenceDenoiser::new(&network, &config.network, config.loss, &data, 0..4, &device);
    let expected = dataset::npy::MappedArray::open(&prefiltered.join(dataset::PREFILTERED_ARRAY)).unwrap();
    while let Some(frame) = sequence.next_frame() {
        let (index, image) = frame.unwrap();
        for (output, expected) in image.rgb.iter().flatten().zip(expected.frame(index)) {
            assert!((output - expected).abs() <= 1e-5 * expected.abs().max(1e-3), "{output} vs {expected}");
        }
    }

    // Trained on clean targets, it undoes the prefilter's factor of 0.6.
    let summary =
        train(&config, &dir.path().join("model"), &device.autodiff(), &quiet(), |_| ControlFlow::Continue(())).unwrap();
    let (first, last) = (summary.epochs.first().unwrap(), summary.epochs.last().unwrap());
    let (initial, trained) = (first.validation.unwrap().psnr, last.validation.unwrap().psnr);
    assert!(last.loss * 4.0 < first.loss, "loss {} -> {}", first.loss, last.loss);
    assert!(trained > initial + 3.0, "validation PSNR {initial} -> {trained}");
    // A refining network without its zero start, or a zero start without
    // refining, is refused.
    let mut unrefined = config.clone();
    unrefined.network.output_init = OutputInit::He;
    assert!(unrefined.validate().unwrap_err().contains("go together"));
}
