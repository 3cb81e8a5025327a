//! Each sppkit command as typed options: what the command line parses its
//! flags into, what the pipelines' steps and `specialize` are made of, and
//! what the Makefile and Slurm writers turn back into a command line
//! ([`Command::argv`]). Running one reports through a [`Progress`]: its bar,
//! and the lines the user reads.

use std::ops::Range;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use progress::Progress;

use crate::frame_range::FrameRange;

/// `sppkit render`: a camera-animated sequence, one EXR file per frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Render {
    pub scene: PathBuf,
    /// Overrides the scene's own camera path.
    pub camera: Option<PathBuf>,
    pub width: u32,
    pub height: u32,
    pub spp: u32,
    pub seed: u64,
    pub frames: Range<u32>,
    pub out: PathBuf,
    pub max_bounces: u32,
    pub aovs_only: bool,
    pub materials: render::Materials,
    pub masking: render::Masking,
    /// Overrides the scene folder's own scene.toml.
    pub environment: Option<PathBuf>,
    pub camera_name: Option<String>,
    pub fps: f32,
    /// Also packs the frames into this data set once they are all rendered.
    pub dataset: Option<PathBuf>,
    pub existing: render::ExistingFrames,
    /// How the paths are traced side by side; `None` takes the processor's widest.
    pub lockstep: Option<render::Lockstep>,
}

/// The defaults of `render`'s optional flags.
pub const DEFAULT_MAX_BOUNCES: u32 = 1;
pub const DEFAULT_FPS: f32 = 24.0;

impl Render {
    /// A render of `frames` with every optional setting at its default.
    pub fn new(scene: &Path, (width, height): (u32, u32), spp: u32, seed: u64, frames: Range<u32>, out: &Path) -> Self {
        Self {
            scene: scene.to_path_buf(),
            camera: None,
            width,
            height,
            spp,
            seed,
            frames,
            out: out.to_path_buf(),
            max_bounces: DEFAULT_MAX_BOUNCES,
            aovs_only: false,
            materials: render::Materials::Full,
            masking: render::Masking::HeightCorrelated,
            environment: None,
            camera_name: None,
            fps: DEFAULT_FPS,
            dataset: None,
            existing: render::ExistingFrames::Keep,
            lockstep: None,
        }
    }

    pub fn run(&self, progress: &dyn Progress) -> Result<render::SequenceReport> {
        if !(self.fps > 0.0 && self.fps.is_finite()) {
            bail!("--fps must be a positive number, got {}", self.fps);
        }
        let gltf_options = scene::GltfOptions { fps: self.fps, camera_name: self.camera_name.clone() };
        let mut scene = scene::Scene::load_with(&self.scene, &gltf_options).context("cannot load the scene")?;
        if let Some(file) = &self.environment {
            scene.set_environment_file(file).context("cannot load the environment")?;
        }
        for warning in &scene.warnings {
            progress.say(&format!("warning: {warning}"));
        }
        let (camera_path, camera_name) =
            scene.camera_path_or(self.camera.as_deref()).context("cannot load the camera path")?;
        let job = render::SequenceJob {
            scene: &scene,
            camera_path: &camera_path,
            camera_name,
            settings: render::RenderSettings {
                width: self.width,
                height: self.height,
                spp: self.spp,
                seed: self.seed,
                max_bounces: self.max_bounces,
                aovs_only: self.aovs_only,
                materials: self.materials,
                masking: self.masking,
            },
            frames: self.frames.clone(),
            out_dir: self.out.clone(),
            existing: self.existing,
            lockstep: self.lockstep,
        };
        let report = render::render_sequence(&job, progress).map_err(|err| match err {
            render::RenderError::Mismatch { .. } => {
                anyhow::anyhow!("{err}; pass --update to replace such frames or --force to re-render all")
            }
            other => other.into(),
        })?;
        if !report.skipped.is_empty() {
            progress.say(&format!(
                "{} frames already rendered this way were kept (--force re-renders them)",
                report.skipped.len()
            ));
        }
        if !report.rendered.is_empty() {
            let seconds = report.render_time.as_secs_f64();
            progress.say(&format!(
                "rendered {} frames in {seconds:.2} s ({:.2} M paths/s, {:.2} M rays/s; BVH built in {:.3} s; {}{})",
                report.rendered.len(),
                report.paths as f64 / seconds / 1e6,
                report.rays as f64 / seconds / 1e6,
                report.bvh_build_time.as_secs_f64(),
                report.lockstep.map_or("no lanes".into(), |lockstep| lockstep.to_string()),
                peak_memory_mib().map(|mib| format!("; peak memory {mib:.0} MiB")).unwrap_or_default()
            ));
        }
        if report.nonfinite_samples > 0 {
            progress.say(&format!(
                "warning: {} NaN or infinite samples were left out of the pixel averages",
                report.nonfinite_samples
            ));
        }
        if let Some(data_set) = &self.dataset {
            let build =
                DatasetBuild { frame_range: Some(self.frames.clone()), ..DatasetBuild::new(&self.out, data_set) };
            build.build(progress)?;
            progress.say(&format!("packed {} into {}", self.out.display(), data_set.display()));
        }
        Ok(report)
    }

    /// The command line, with `frames` written as given (a Slurm job's
    /// shard is `$start..$end`).
    fn argv_with_frames(&self, frames: &str) -> Vec<String> {
        let mut argv = words(&["render", "--quiet"]);
        match self.existing {
            render::ExistingFrames::Keep => {}
            render::ExistingFrames::Update => argv.push("--update".into()),
            render::ExistingFrames::Replace => argv.push("--force".into()),
        }
        push_path(&mut argv, "--scene", &self.scene);
        if let Some(camera) = &self.camera {
            push_path(&mut argv, "--camera", camera);
        }
        if self.aovs_only {
            argv.push("--aovs-only".into());
        }
        for (flag, value) in [("--width", self.width), ("--height", self.height), ("--max-bounces", self.max_bounces)] {
            push(&mut argv, flag, value);
        }
        push(&mut argv, "--spp", self.spp);
        push(&mut argv, "--seed", self.seed);
        push(&mut argv, "--frames", frames);
        push_path(&mut argv, "--out", &self.out);
        if self.materials != render::Materials::Full {
            push(&mut argv, "--materials", self.materials.as_str());
        }
        if self.masking != render::Masking::HeightCorrelated {
            push(&mut argv, "--masking", self.masking.as_str());
        }
        if let Some(environment) = &self.environment {
            push_path(&mut argv, "--environment", environment);
        }
        if let Some(name) = &self.camera_name {
            push(&mut argv, "--camera-name", name);
        }
        if self.fps != DEFAULT_FPS {
            push(&mut argv, "--fps", self.fps);
        }
        if let Some(data_set) = &self.dataset {
            push_path(&mut argv, "--dataset", data_set);
        }
        if let Some(lockstep) = self.lockstep {
            push(&mut argv, "--lockstep", lockstep.name());
        }
        argv
    }
}

/// Peak resident memory of this process, where the OS reports it (Linux).
fn peak_memory_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|line| line.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// `sppkit dataset build`: a folder of frames packed into a data set.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetBuild {
    pub frames: PathBuf,
    pub out: PathBuf,
    pub epsilon: f32,
    pub allow_nonfinite: bool,
    /// Only these frames of the folder.
    pub frame_range: Option<Range<u32>>,
    /// Albedo and normal from this frame folder instead.
    pub guides: Option<PathBuf>,
}

impl DatasetBuild {
    /// The frames of `frames` packed into `out`, with the default settings.
    pub fn new(frames: &Path, out: &Path) -> Self {
        Self {
            frames: frames.to_path_buf(),
            out: out.to_path_buf(),
            epsilon: dataset::modulation::DEFAULT_EPSILON,
            allow_nonfinite: false,
            frame_range: None,
            guides: None,
        }
    }

    fn build(&self, progress: &dyn Progress) -> Result<dataset::BuildReport> {
        let options = dataset::BuildOptions {
            demodulation_epsilon: self.epsilon,
            allow_nonfinite: self.allow_nonfinite,
            frame_range: self.frame_range.clone(),
            guides: self.guides.clone(),
        };
        dataset::build(&self.frames, &self.out, &options, progress).context("cannot build the data set")
    }

    pub fn run(&self, progress: &dyn Progress) -> Result<dataset::BuildReport> {
        let start = std::time::Instant::now();
        let report = self.build(progress)?;
        let seconds = start.elapsed().as_secs_f64();
        let manifest = &report.manifest;
        if report.unchanged {
            progress.say(&format!(
                "{}: unchanged (the frames are the ones it was built from); kept as it was",
                self.out.display()
            ));
            return Ok(report);
        }
        progress.say(&format!(
            "packed frames {}..{} ({}x{}, {} spp, seed {}) into {} in {seconds:.2} s ({:.0} MB/s written)",
            manifest.frames.start,
            manifest.frames.end,
            manifest.width,
            manifest.height,
            manifest.spp,
            manifest.seed,
            self.out.display(),
            report.bytes_written as f64 / seconds / 1e6
        ));
        if manifest.nonfinite_values > 0 {
            progress.say(&format!(
                "warning: packed {} NaN or infinite colour values (--allow-nonfinite)",
                manifest.nonfinite_values
            ));
        }
        Ok(report)
    }

    fn argv(&self) -> Vec<String> {
        let mut argv = words(&["dataset", "build", "--quiet"]);
        push_path(&mut argv, "--frames", &self.frames);
        if let Some(range) = &self.frame_range {
            push(&mut argv, "--range", FrameRange(range.clone()));
        }
        if let Some(guides) = &self.guides {
            push_path(&mut argv, "--guides", guides);
        }
        push_path(&mut argv, "--out", &self.out);
        if self.epsilon != dataset::modulation::DEFAULT_EPSILON {
            push(&mut argv, "--epsilon", self.epsilon);
        }
        if self.allow_nonfinite {
            argv.push("--allow-nonfinite".into());
        }
        argv
    }
}

/// `sppkit dataset stats`: the study's Table 1 of some data sets.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetStats {
    pub datasets: Vec<PathBuf>,
    /// Also writes stats.md, stats.csv and a histogram per data set here.
    pub out: Option<PathBuf>,
}

impl DatasetStats {
    /// The table as markdown (written into `out` too, where given).
    pub fn run(&self) -> Result<String> {
        if let Some(out) = &self.out {
            std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        }
        let mut table = dataset::stats::Table::default();
        for path in &self.datasets {
            let dataset = dataset::Dataset::open(path).context("cannot open the data set")?;
            let stats = dataset::stats::color_statistics(&dataset);
            if let Some(out) = &self.out {
                let name = path.file_name().unwrap_or_default().to_string_lossy();
                let title = format!("{name}: {} spp, {} frames", dataset.manifest.spp, dataset.manifest.frame_count());
                dataset::plot::histogram_png(&stats, &title, &out.join(format!("histogram-{name}.png")))?;
            }
            table.rows.push(dataset::stats::TableRow::new(&path.display().to_string(), &dataset, &stats));
        }
        let markdown = table.markdown();
        if let Some(out) = &self.out {
            files::write(&out.join("stats.md"), &markdown)?;
            files::write(&out.join("stats.csv"), table.csv())?;
        }
        Ok(markdown)
    }

    fn argv(&self) -> Vec<String> {
        let mut argv = words(&["dataset", "stats"]);
        argv.extend(self.datasets.iter().map(|d| d.display().to_string()));
        if let Some(out) = &self.out {
            push_path(&mut argv, "--out", out);
        }
        argv
    }
}

/// The device a command runs the network on, by `--device` name, said on
/// `progress` (`auto` picks one).
fn open_device(name: &str, progress: &dyn Progress) -> Result<denoise::Device> {
    let (found, device) = denoise::device(name).map_err(|message| anyhow::anyhow!("--device: {message}"))?;
    progress.say(&format!("device: {found}{}", if name == "auto" { " (auto)" } else { "" }));
    Ok(device)
}

/// `--device`'s default.
pub const DEFAULT_DEVICE: &str = "auto";

/// `sppkit train`: trains (or resumes training) the denoiser.
#[derive(Clone, Debug, PartialEq)]
pub struct Train {
    pub config: PathBuf,
    pub out: PathBuf,
    pub device: String,
    /// Deletes a model folder trained with another configuration and starts over.
    pub restart_if_changed: bool,
}

impl Train {
    pub fn run(&self, progress: &dyn Progress) -> Result<denoise::TrainSummary> {
        let config = denoise::TrainConfig::load(&self.config)?;
        if self.restart_if_changed && denoise::ModelDir::new(&self.out).remove_if_trained_otherwise(&config)? {
            progress.say(&format!("{}: trained with another configuration; started over", self.out.display()));
        }
        let device = open_device(&self.device, progress)?.autodiff();
        let summary = denoise::train(&config, &self.out, &device, progress, |record| {
            let validation = record.validation.map_or(String::new(), |s| {
                format!(
                    ", validation PSNR {:.2} dB, RMSE {:.5}, SSIM {:.4}",
                    s.psnr,
                    s.rmse,
                    s.ssim.unwrap_or(f64::NAN)
                )
            });
            progress.say(&format!(
                "epoch {}/{}: loss {:.5}, learning rate {:.3e}{validation} ({:.1} s)",
                record.epoch, config.epochs, record.loss, record.learning_rate, record.seconds
            ));
            std::ops::ControlFlow::Continue(())
        })?;
        progress.say(&match (summary.resumed_from, summary.epochs.is_empty()) {
            (Some(epoch), true) => format!("{}: already trained ({epoch} epochs)", self.out.display()),
            (Some(epoch), false) => format!("resumed after epoch {epoch}; {} epochs trained", summary.epochs.len()),
            (None, _) => format!("{} epochs trained into {}", summary.epochs.len(), self.out.display()),
        });
        Ok(summary)
    }

    fn argv(&self) -> Vec<String> {
        let mut argv = words(&["train", "--quiet"]);
        if self.restart_if_changed {
            argv.push("--restart-if-changed".into());
        }
        push_path(&mut argv, "--config", &self.config);
        push_path(&mut argv, "--out", &self.out);
        if self.device != DEFAULT_DEVICE {
            push(&mut argv, "--device", &self.device);
        }
        argv
    }
}

/// `sppkit denoise`: a data set through a trained model, to EXR frames.
#[derive(Clone, Debug, PartialEq)]
pub struct Denoise {
    pub model: PathBuf,
    pub input: PathBuf,
    pub out: PathBuf,
    pub device: String,
}

impl Denoise {
    /// The number of frames denoised.
    pub fn run(&self, progress: &dyn Progress) -> Result<usize> {
        let device = open_device(&self.device, progress)?;
        let model = denoise::TrainedModel::load(&self.model, &device)?;
        let count = denoise::denoise_dataset(&model, &self.input, &self.out, &device, progress)?;
        progress.say(&format!("{count} frames denoised into {}", self.out.display()));
        Ok(count)
    }

    fn argv(&self) -> Vec<String> {
        let mut argv = words(&["denoise", "--quiet"]);
        push_path(&mut argv, "--model", &self.model);
        push_path(&mut argv, "--input", &self.input);
        push_path(&mut argv, "--out", &self.out);
        if self.device != DEFAULT_DEVICE {
            push(&mut argv, "--device", &self.device);
        }
        argv
    }
}

/// What `sppkit eval` scores on a data set.
#[derive(Clone, Debug, PartialEq)]
pub enum Scored {
    /// The input itself: no denoising.
    Input,
    /// A trained model's output, also written as frames where `frames_out` is given.
    Model { dir: PathBuf, frames_out: Option<PathBuf> },
    /// Another denoiser's output: radiance, float32 `[frames, height, width, 3]` in .npy.
    Outputs(PathBuf),
}

/// `sppkit eval`: per-frame and mean scores against a reference, or against
/// a noisy copy.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluate {
    pub scored: Scored,
    pub input: PathBuf,
    pub target: PathBuf,
    /// Scores against a noisy copy (`--noisy-target`) instead of a reference.
    pub noisy_target: bool,
    pub out: PathBuf,
    pub device: String,
}

impl Evaluate {
    pub fn run(&self, progress: &dyn Progress) -> Result<()> {
        let scoring = if self.noisy_target { eval::Scoring::NoisyCopy } else { eval::Scoring::Reference };
        let scored = match &self.scored {
            Scored::Input => eval::evaluate_input(&self.input, &self.target, scoring)?,
            Scored::Outputs(outputs) => eval::evaluate_array(&self.input, &self.target, outputs, scoring)?,
            Scored::Model { dir, frames_out } => {
                let device = open_device(&self.device, progress)?;
                let model = denoise::TrainedModel::load(dir, &device)?;
                let pair = eval::open_validation_pair(&self.input, &self.target, scoring.target_kind())?;
                denoise::evaluate_model(&model, &pair, scoring, frames_out.as_deref(), &device, progress)?
            }
        };
        if let Some(parent) = self.out.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
        }
        files::write(&self.out, scored.to_json())?;
        progress.say(&scored.summary());
        Ok(())
    }

    fn argv(&self) -> Vec<String> {
        let mut argv = words(&["eval"]);
        if matches!(self.scored, Scored::Model { .. }) {
            argv.push("--quiet".into());
        }
        match &self.scored {
            Scored::Input | Scored::Outputs(_) => {}
            Scored::Model { dir, .. } => push_path(&mut argv, "--model", dir),
        }
        push_path(&mut argv, "--input", &self.input);
        push_path(&mut argv, "--target", &self.target);
        if self.noisy_target {
            argv.push("--noisy-target".into());
        }
        match &self.scored {
            Scored::Model { frames_out: Some(frames), .. } => push_path(&mut argv, "--frames-out", frames),
            Scored::Outputs(outputs) => push_path(&mut argv, "--outputs", outputs),
            _ => {}
        }
        push_path(&mut argv, "--out", &self.out);
        if self.device != DEFAULT_DEVICE {
            push(&mut argv, "--device", &self.device);
        }
        argv
    }
}

/// `sppkit export`: a trained model's weights as safetensors.
#[derive(Clone, Debug, PartialEq)]
pub struct Export {
    pub model: PathBuf,
    pub out: PathBuf,
}

impl Export {
    pub fn run(&self, progress: &dyn Progress) -> Result<()> {
        let model = denoise::TrainedModel::load(&self.model, &denoise::Device::flex())?;
        // The model's own files (a checkpoint, its config) are never written over.
        let out_folder = self.out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        if let (Ok(folder), Ok(model_root)) = (out_folder.canonicalize(), self.model.canonicalize())
            && folder.starts_with(&model_root)
        {
            bail!(
                "{}: --out lies inside the model folder {}; write it elsewhere",
                self.out.display(),
                self.model.display()
            );
        }
        let count = denoise::export::export_safetensors(&model, &self.out)?;
        progress.say(&format!(
            "{count} tensors of {} (epoch {}) written to {}",
            self.model.display(),
            model.epoch,
            self.out.display()
        ));
        Ok(())
    }
}

/// `sppkit dataset oidn`: Intel Open Image Denoise's output of every frame
/// of a data set (albedo and normal guides, high quality), as a data set of
/// its own: what a refinement of OIDN trains on and is scored against.
#[derive(Clone, Debug, PartialEq)]
pub struct Prefilter {
    pub input: PathBuf,
    pub out: PathBuf,
}

/// OIDN's setting for final frames, as a user would run it.
pub const OIDN_QUALITY: oidn::Quality = oidn::Quality::High;

impl Prefilter {
    pub fn run(&self, progress: &dyn Progress) -> Result<()> {
        let oidn = crate::oidn_library::find()?
            .map_err(|why| anyhow::anyhow!("Open Image Denoise {why} ({})", crate::oidn_library::HOW_TO_INSTALL))?;
        let input = dataset::Dataset::open(&self.input)?;
        let denoised = progress::Counter::start(progress, input.manifest.frame_count() as u64, "frames");
        let record = oidn::prefilter_dataset(&oidn, &input, &self.out, OIDN_QUALITY, |_| denoised.advance())?;
        drop(denoised);
        progress.say(&format!(
            "{} frames denoised by {} ({}) into {}",
            input.manifest.frame_count(),
            record.denoiser,
            record.quality,
            self.out.display()
        ));
        Ok(())
    }

    fn argv(&self) -> Vec<String> {
        let mut argv = words(&["dataset", "oidn", "--quiet"]);
        push_path(&mut argv, "--input", &self.input);
        push_path(&mut argv, "--out", &self.out);
        argv
    }
}

/// `sppkit dataset accumulate`: a data set's colour accumulated along the
/// camera's motion ([`temporal`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Accumulate {
    pub input: PathBuf,
    /// The scene and the camera path the data set was rendered with (the
    /// scene's own where `camera` is absent).
    pub scene: PathBuf,
    pub camera: Option<PathBuf>,
    /// The environment it was rendered under, where not the scene's own.
    pub environment: Option<PathBuf>,
    pub settings: temporal::Settings,
    pub out: PathBuf,
}

impl Accumulate {
    pub fn run(&self, progress: &dyn Progress) -> Result<dataset::Accumulation> {
        let input = dataset::Dataset::open(&self.input)?;
        let mut scene =
            scene::Scene::load_with(&self.scene, &scene::GltfOptions::default()).context("cannot load the scene")?;
        if let Some(file) = &self.environment {
            scene.set_environment_file(file).context("cannot load the environment")?;
        }
        if scene.digest()? != input.manifest.scene_digest {
            bail!(
                "{}: was rendered from scene {} (or its files changed since), not from {}{}",
                self.input.join(dataset::MANIFEST).display(),
                input.manifest.scene,
                self.scene.display(),
                if self.environment.is_none() { " (give --environment if it was rendered with one)" } else { "" }
            );
        }
        let (camera_path, _) = scene.camera_path_or(self.camera.as_deref()).context("cannot load the camera path")?;
        let accumulation = temporal::accumulate(&input, &camera_path, &self.out, self.settings, progress)?;
        progress.say(&format!(
            "{} frames accumulated over up to {} frames either side ({:.1} frames a pixel on average) into {}",
            input.manifest.frame_count(),
            accumulation.window,
            accumulation.mean_samples,
            self.out.display()
        ));
        Ok(accumulation)
    }

    fn argv(&self) -> Vec<String> {
        let mut argv = words(&["dataset", "accumulate", "--quiet"]);
        push_path(&mut argv, "--input", &self.input);
        push_path(&mut argv, "--scene", &self.scene);
        if let Some(camera) = &self.camera {
            push_path(&mut argv, "--camera", camera);
        }
        if let Some(environment) = &self.environment {
            push_path(&mut argv, "--environment", environment);
        }
        push(&mut argv, "--window", self.settings.window);
        push_path(&mut argv, "--out", &self.out);
        argv
    }
}

/// `sppkit report`: a pipeline's tables and figures.
#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    pub pipeline: PathBuf,
    pub out: PathBuf,
}

impl Report {
    pub fn run(&self, progress: &dyn Progress) -> Result<()> {
        let pipeline = crate::pipeline::Pipeline::load(&self.pipeline)?;
        let steps = pipeline.steps(&self.pipeline)?;
        let missing: Vec<&str> = steps
            .iter()
            .filter(|step| step.name != "report" && !step.target.exists())
            .map(|s| s.name.as_str())
            .collect();
        if !missing.is_empty() {
            bail!(
                "{}: the report reads every step's results, and {} of {} steps have none yet ({}); run the \
                 pipeline first (`make PROFILE=NAME`, or `sppkit pipeline slurm`)",
                self.pipeline.display(),
                missing.len(),
                steps.len() - 1,
                missing.join(", ")
            );
        }
        let written = crate::report::write(&pipeline, &self.out)?;
        progress.say(&format!("report written to {}", written.display()));
        Ok(())
    }

    fn argv(&self) -> Vec<String> {
        let mut argv = words(&["report"]);
        push_path(&mut argv, "--pipeline", &self.pipeline);
        push_path(&mut argv, "--out", &self.out);
        argv
    }
}

/// `sppkit pipeline mark-complete`: the mark that a step's folder is done.
#[derive(Clone, Debug, PartialEq)]
pub struct MarkComplete {
    pub folder: PathBuf,
}

impl MarkComplete {
    fn argv(&self) -> Vec<String> {
        let mut argv = words(&["pipeline", "mark-complete"]);
        push_path(&mut argv, "--folder", &self.folder);
        argv
    }
}

/// A sppkit command a step runs.
#[derive(Clone, Debug, PartialEq)]
pub enum Command {
    Render(Render),
    DatasetBuild(DatasetBuild),
    DatasetStats(DatasetStats),
    Train(Train),
    Denoise(Denoise),
    Evaluate(Evaluate),
    Prefilter(Prefilter),
    Accumulate(Accumulate),
    Report(Report),
    MarkComplete(MarkComplete),
}

impl Command {
    /// Its arguments after the program's name, as the command line reads them.
    pub fn argv(&self) -> Vec<String> {
        match self {
            Command::Render(render) => render.argv_with_frames(&FrameRange(render.frames.clone()).to_string()),
            Command::DatasetBuild(build) => build.argv(),
            Command::DatasetStats(stats) => stats.argv(),
            Command::Train(train) => train.argv(),
            Command::Denoise(denoise) => denoise.argv(),
            Command::Evaluate(evaluate) => evaluate.argv(),
            Command::Prefilter(prefilter) => prefilter.argv(),
            Command::Accumulate(accumulate) => accumulate.argv(),
            Command::Report(report) => report.argv(),
            Command::MarkComplete(mark) => mark.argv(),
        }
    }

    /// [`Self::argv`] of a render with its frames written as `frames` (a
    /// shard's range, as shell text); `None` for other commands.
    pub fn render_argv_with_frames(&self, frames: &str) -> Option<Vec<String>> {
        match self {
            Command::Render(render) => Some(render.argv_with_frames(frames)),
            _ => None,
        }
    }

    /// Runs it in this process.
    pub fn run(&self, progress: &dyn Progress) -> Result<()> {
        match self {
            Command::Render(render) => render.run(progress).map(drop),
            Command::DatasetBuild(build) => build.run(progress).map(drop),
            Command::DatasetStats(stats) => stats.run().map(drop),
            Command::Train(train) => train.run(progress).map(drop),
            Command::Denoise(denoise) => denoise.run(progress).map(drop),
            Command::Evaluate(evaluate) => evaluate.run(progress),
            Command::Prefilter(prefilter) => prefilter.run(progress),
            Command::Accumulate(accumulate) => accumulate.run(progress).map(drop),
            Command::Report(report) => report.run(progress),
            Command::MarkComplete(mark) => crate::stage::mark_complete(&mark.folder),
        }
    }
}

fn words(list: &[&str]) -> Vec<String> {
    list.iter().map(|word| word.to_string()).collect()
}

fn push(argv: &mut Vec<String>, flag: &str, value: impl std::fmt::Display) {
    argv.push(flag.into());
    argv.push(value.to_string());
}

fn push_path(argv: &mut Vec<String>, flag: &str, path: &Path) {
    push(argv, flag, path.display());
}
