//! The `sppkit` command line: parses and validates flags into each stage's
//! options, calls the stage's library, and maps failures to an exit status
//! (2 for a wrong flag, as clap does; 1 for anything else).

use std::ops::Range;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};

mod frame_range;
mod oidn_library;
mod pipeline;
mod pipeline_report;
mod shipped_base;
mod slurm;
mod specialize;

#[derive(Parser)]
#[command(name = "sppkit", version, about = "Renders its own training data and learns to denoise it")]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// No progress bars.
    #[arg(long, global = true)]
    quiet: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Path-trace a camera-animated sequence to one EXR file per frame.
    Render(RenderArgs),
    /// Pack frames into data sets, and describe data sets.
    #[command(subcommand)]
    Dataset(DatasetCommand),
    /// PSNR, RMSE and SSIM of an EXR image against a reference, after Reinhard tonemapping.
    Metrics(MetricsArgs),
    /// Per-frame and mean metrics of a data set (or a model's output on it) against a reference data set.
    Eval(EvalArgs),
    /// Train (or resume training) the recurrent denoising autoencoder.
    Train(TrainArgs),
    /// Run a trained model over a whole data set; writes re-modulated EXR frames.
    Denoise(DenoiseArgs),
    /// Experiment pipelines (pipelines/*.toml).
    #[command(subcommand)]
    Pipeline(PipelineCommand),
    /// The study's tables and figures for a pipeline's results: report.md, report.html, PNGs.
    Report(ReportArgs),
    /// Fine-tune a pretrained denoiser to one scene from noisy renders alone
    /// (no clean render), denoise its sequence, and score the base and the
    /// specialised model on held-out frames.
    Specialize(specialize::SpecializeArgs),
    /// A trained model's weights as safetensors, named as in the PyTorch
    /// reference network (bench/sppkit_network.py).
    Export(ExportArgs),
}

#[derive(clap::Args)]
struct ExportArgs {
    #[arg(long)]
    model: PathBuf,
    /// The .safetensors file to write.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Subcommand)]
enum PipelineCommand {
    /// Write the pipeline's Makefile rules (and its models' training configurations).
    Makefile(PipelineMakefileArgs),
    /// Submit the steps not done on disk to Slurm, as jobs chained by their dependencies.
    Slurm(PipelineSlurmArgs),
    /// Each step's state: done on disk, or its Slurm jobs' states.
    Status(PipelineStatusArgs),
}

#[derive(clap::Args)]
struct PipelineSlurmArgs {
    #[arg(long)]
    pipeline: PathBuf,
    /// Partitions, CPUs, memory, time limits, account, GPUs, frames per render task, extra #SBATCH lines.
    #[arg(long)]
    cluster: Option<PathBuf>,
    /// Print the job scripts and the sbatch commands instead of submitting them.
    #[arg(long)]
    dry_run: bool,
}

#[derive(clap::Args)]
struct PipelineStatusArgs {
    #[arg(long)]
    pipeline: PathBuf,
}

#[derive(clap::Args)]
struct PipelineMakefileArgs {
    #[arg(long)]
    pipeline: PathBuf,
    /// The Makefile fragment to write.
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args)]
struct ReportArgs {
    #[arg(long)]
    pipeline: PathBuf,
    /// Folder for report.md, report.html and the figures.
    #[arg(long)]
    out: PathBuf,
}

/// `--device`, for the commands that run the network.
#[derive(clap::Args)]
struct DeviceArg {
    /// Backend: auto (the first of cuda, wgpu and cpu that this build has and
    /// that finds a device), cpu (burn flex), or cuda / wgpu in builds with
    /// those features.
    #[arg(long, default_value = "auto")]
    device: String,
}

impl DeviceArg {
    /// The device, said on the terminal (`auto` picks one).
    fn open(&self) -> Result<denoise::Device> {
        let (name, device) = denoise::device(&self.device).map_err(|message| anyhow::anyhow!("--device: {message}"))?;
        eprintln!("device: {name}{}", if self.device == "auto" { " (auto)" } else { "" });
        Ok(device)
    }
}

#[derive(clap::Args)]
struct TrainArgs {
    /// The training configuration (TOML); saved into the model folder.
    #[arg(long)]
    config: PathBuf,
    /// The model folder; rerunning with the same config resumes from its latest checkpoint.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    device: DeviceArg,
    /// If the model folder was trained with another configuration, delete it
    /// and start over (by default that is refused).
    #[arg(long)]
    restart_if_changed: bool,
}

#[derive(clap::Args)]
struct DenoiseArgs {
    #[arg(long)]
    model: PathBuf,
    /// The data set to denoise (its colour, albedo and normal).
    #[arg(long)]
    input: PathBuf,
    /// Folder for frame_NNNNN.exr outputs.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    device: DeviceArg,
}

#[derive(clap::Args)]
struct MetricsArgs {
    image: PathBuf,
    reference: PathBuf,
    /// Print one JSON object: psnr ("inf" for identical images), rmse, ssim (windowed), ssim_global.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct EvalArgs {
    /// A trained model whose output is scored; without it, the input itself ("no denoising").
    #[arg(long)]
    model: Option<PathBuf>,
    #[arg(long)]
    input: PathBuf,
    /// The reference data set (e.g. 4000 spp), or with --noisy-target an
    /// independently seeded noisy render of the same frames.
    #[arg(long)]
    target: PathBuf,
    /// Score against a noisy --target: the mean squared error in linear
    /// radiance, which ranks denoisers as the error against the clean image
    /// would (it adds the target's noise variance, the same for every
    /// denoiser), instead of PSNR and SSIM against a reference.
    #[arg(long)]
    noisy_target: bool,
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    device: DeviceArg,
    /// With --model: also write the model's re-modulated output frames here.
    #[arg(long, requires = "model")]
    frames_out: Option<PathBuf>,
    /// Score another denoiser's output instead (e.g. OIDN's, from
    /// bench/oidn_denoise.py): radiance, float32 [frames, height, width, 3]
    /// in .npy, one frame per input frame.
    #[arg(long, conflicts_with = "model")]
    outputs: Option<PathBuf>,
}

#[derive(Subcommand)]
enum DatasetCommand {
    /// Pack a folder of frame_NNNNN.exr files into a data set (manifest.json + npy arrays).
    Build(DatasetBuildArgs),
    /// The study's Table 1 (min, max, mean, variance, 99.9th percentile of colour) per data set.
    Stats(DatasetStatsArgs),
}

#[derive(clap::Args)]
struct DatasetBuildArgs {
    /// Folder of frames written by `sppkit render`.
    #[arg(long)]
    frames: PathBuf,
    /// Data set folder to write (replaced only once the new one is complete).
    #[arg(long)]
    out: PathBuf,
    /// Epsilon of the de-modulation colour / (albedo + epsilon), recorded in the manifest.
    #[arg(long, default_value_t = dataset::modulation::DEFAULT_EPSILON)]
    epsilon: f32,
    /// Pack NaN or infinite colour values instead of refusing the frames.
    #[arg(long)]
    allow_nonfinite: bool,
    /// Pack only frames A..B (half-open) of the folder, e.g. the first 400 of 1000.
    #[arg(long, value_parser = frame_range::parse)]
    range: Option<Range<u32>>,
    /// Take albedo and normal from this frame folder instead: a render of the
    /// same scene and camera path at many samples (the study's clean albedo
    /// renders), shared by every render of that path.
    #[arg(long)]
    guides: Option<PathBuf>,
}

#[derive(clap::Args)]
struct DatasetStatsArgs {
    /// Data set folders.
    #[arg(required = true)]
    datasets: Vec<PathBuf>,
    /// Also write stats.md, stats.csv and a histogram PNG per data set into this folder.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(clap::Args)]
struct RenderArgs {
    /// Scene file (.obj) or folder holding one, with optional camera.toml and scene.toml.
    #[arg(long)]
    scene: PathBuf,
    /// Camera path (camera.toml format); overrides the scene's own.
    #[arg(long)]
    camera: Option<PathBuf>,
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    width: u32,
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    height: u32,
    /// Samples per pixel.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    spp: u32,
    /// Seed of all random numbers; different seeds give independent noise.
    #[arg(long)]
    seed: u64,
    /// Half-open frame range A..B (0..200 is frames 0 to 199).
    #[arg(long, value_parser = frame_range::parse)]
    frames: Range<u32>,
    /// Output folder for frame_NNNNN.exr files.
    #[arg(long)]
    out: PathBuf,
    /// Indirect bounces after the first hit (0 = direct light only).
    #[arg(long, default_value_t = 1)]
    max_bounces: u32,
    /// Only the albedo, normal and depth buffers (colour black), at the cost
    /// of one ray per sample: a guides render for `dataset build --guides`,
    /// the same buffers a full render of this seed writes.
    #[arg(long)]
    aovs_only: bool,
    /// `full`: the files' materials (glTF metallic-roughness, normal maps, MTL
    /// specular); `diffuse`: every surface Lambertian in its base colour.
    #[arg(long, default_value = "full", value_parser = parse_materials)]
    materials: frames::Materials,
    /// Smith masking-shadowing of the GGX lobes: `height-correlated` (glTF's
    /// and Cycles' form) or `separable` (Mitsuba 3's, for cross-checks).
    #[arg(long, default_value = "height-correlated", value_parser = parse_masking)]
    masking: frames::Masking,
    /// Sky and sun (scene.toml format); overrides the scene folder's own scene.toml.
    #[arg(long)]
    environment: Option<PathBuf>,
    /// glTF scenes: the camera (node or camera name) whose path to render; default the first.
    #[arg(long)]
    camera_name: Option<String>,
    /// glTF scenes: frames per second at which camera animations are sampled.
    #[arg(long, default_value_t = 24.0)]
    fps: f32,
    /// Also pack the frames of --out into this data set once they are all rendered.
    #[arg(long)]
    dataset: Option<PathBuf>,
    /// Re-render every frame, even those already on disk.
    #[arg(long, conflicts_with = "update")]
    force: bool,
    /// Re-render frames on disk that were made with other settings, scene or
    /// camera, keeping those that match (by default such frames are refused).
    #[arg(long)]
    update: bool,
    /// Worker threads (default: all cores, or RAYON_NUM_THREADS).
    #[arg(long)]
    threads: Option<usize>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let outcome = match cli.command {
        Command::Render(args) => render(args, cli.quiet),
        Command::Dataset(DatasetCommand::Build(args)) => dataset_build(args, cli.quiet),
        Command::Dataset(DatasetCommand::Stats(args)) => dataset_stats(args),
        Command::Metrics(args) => metrics(args),
        Command::Eval(args) => evaluate(args, cli.quiet),
        Command::Train(args) => train(args, cli.quiet),
        Command::Denoise(args) => denoise(args, cli.quiet),
        Command::Pipeline(PipelineCommand::Makefile(args)) => pipeline_makefile(args),
        Command::Pipeline(PipelineCommand::Slurm(args)) => pipeline_slurm(args),
        Command::Pipeline(PipelineCommand::Status(args)) => pipeline_status(args),
        Command::Report(args) => report(args),
        Command::Specialize(args) => specialize::run(args, cli.quiet),
        Command::Export(args) => export(args),
    };
    match outcome {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

/// The most `--threads` a render accepts, per core.
const MAX_THREADS_PER_CORE: usize = 8;

fn render(args: RenderArgs, quiet: bool) -> Result<()> {
    if let Some(threads) = args.threads {
        // More threads than this only queue behind each other and cost a
        // stack each; a typo like 100000 would spend minutes starting them.
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let most = MAX_THREADS_PER_CORE * cores;
        if threads == 0 || threads > most {
            bail!(
                "--threads must be between 1 and {most} ({MAX_THREADS_PER_CORE} per core of this machine's {cores}), got {threads}"
            );
        }
        rayon::ThreadPoolBuilder::new().num_threads(threads).build_global().context("cannot start worker threads")?;
    }
    if !(args.fps > 0.0 && args.fps.is_finite()) {
        bail!("--fps must be a positive number, got {}", args.fps);
    }
    let gltf_options = scene::GltfOptions { fps: args.fps, camera_name: args.camera_name.clone() };
    let mut scene = scene::Scene::load_with(&args.scene, &gltf_options).context("cannot load the scene")?;
    if let Some(file) = &args.environment {
        scene.set_environment_file(file).context("cannot load the environment")?;
    }
    for warning in &scene.warnings {
        eprintln!("warning: {warning}");
    }
    let (camera_path, camera_name) = match &args.camera {
        Some(file) => {
            (scene::CameraPath::load(file).context("cannot load the camera path")?, file.display().to_string())
        }
        None => (scene.camera_path(), scene.camera_path_source()),
    };
    let job = render::SequenceJob {
        scene: &scene,
        camera_path: &camera_path,
        camera_name,
        settings: render::RenderSettings {
            width: args.width,
            height: args.height,
            spp: args.spp,
            seed: args.seed,
            max_bounces: args.max_bounces,
            aovs_only: args.aovs_only,
            materials: args.materials,
            masking: args.masking,
        },
        frames: args.frames,
        out_dir: args.out,
        existing: match (args.force, args.update) {
            (true, _) => render::ExistingFrames::Replace,
            (false, true) => render::ExistingFrames::Update,
            (false, false) => render::ExistingFrames::Keep,
        },
        show_progress: !quiet,
    };
    let report = render::render_sequence(&job).map_err(|err| match err {
        render::RenderError::Mismatch { .. } => {
            anyhow::anyhow!("{err}; pass --update to replace such frames or --force to re-render all")
        }
        other => other.into(),
    })?;
    if !report.skipped.is_empty() {
        eprintln!("{} frames already rendered this way were kept (--force re-renders them)", report.skipped.len());
    }
    if !report.rendered.is_empty() {
        let seconds = report.render_time.as_secs_f64();
        eprintln!(
            "rendered {} frames in {seconds:.2} s ({:.2} M paths/s, {:.2} M rays/s; BVH built in {:.3} s{})",
            report.rendered.len(),
            report.paths as f64 / seconds / 1e6,
            report.rays as f64 / seconds / 1e6,
            report.bvh_build_time.as_secs_f64(),
            peak_memory_mib().map(|mib| format!("; peak memory {mib:.0} MiB")).unwrap_or_default()
        );
    }
    if report.nonfinite_samples > 0 {
        eprintln!("warning: {} NaN or infinite samples were left out of the pixel averages", report.nonfinite_samples);
    }
    if let Some(data_set) = &args.dataset {
        let options = dataset::BuildOptions {
            demodulation_epsilon: dataset::modulation::DEFAULT_EPSILON,
            allow_nonfinite: false,
            show_progress: !quiet,
            frame_range: Some(job.frames.clone()),
            guides: None,
        };
        dataset::build(&job.out_dir, data_set, &options).context("cannot build the data set")?;
        eprintln!("packed {} into {}", job.out_dir.display(), data_set.display());
    }
    Ok(())
}

fn dataset_build(args: DatasetBuildArgs, quiet: bool) -> Result<()> {
    let options = dataset::BuildOptions {
        demodulation_epsilon: args.epsilon,
        allow_nonfinite: args.allow_nonfinite,
        show_progress: !quiet,
        frame_range: args.range.clone(),
        guides: args.guides.clone(),
    };
    let start = std::time::Instant::now();
    let report = dataset::build(&args.frames, &args.out, &options).context("cannot build the data set")?;
    let seconds = start.elapsed().as_secs_f64();
    let manifest = &report.manifest;
    if report.unchanged {
        eprintln!("{}: unchanged (the frames are the ones it was built from); kept as it was", args.out.display());
        return Ok(());
    }
    eprintln!(
        "packed frames {}..{} ({}x{}, {} spp, seed {}) into {} in {seconds:.2} s ({:.0} MB/s written)",
        manifest.frames.start,
        manifest.frames.end,
        manifest.width,
        manifest.height,
        manifest.spp,
        manifest.seed,
        args.out.display(),
        report.bytes_written as f64 / seconds / 1e6
    );
    if manifest.nonfinite_values > 0 {
        eprintln!("warning: packed {} NaN or infinite colour values (--allow-nonfinite)", manifest.nonfinite_values);
    }
    Ok(())
}

fn dataset_stats(args: DatasetStatsArgs) -> Result<()> {
    if let Some(out) = &args.out {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    }
    let mut table = dataset::stats::Table::default();
    for path in &args.datasets {
        let dataset = dataset::Dataset::open(path).context("cannot open the data set")?;
        let stats = dataset::stats::color_statistics(&dataset);
        if let Some(out) = &args.out {
            let name = path.file_name().unwrap_or_default().to_string_lossy();
            let title = format!("{name}: {} spp, {} frames", dataset.manifest.spp, dataset.manifest.frame_count());
            dataset::plot::histogram_png(&stats, &title, &out.join(format!("histogram-{name}.png")))?;
        }
        table.rows.push(dataset::stats::TableRow::new(&path.display().to_string(), &dataset, &stats));
    }
    let markdown = table.markdown();
    print!("{markdown}");
    if let Some(out) = &args.out {
        files::write(&out.join("stats.md"), &markdown)?;
        files::write(&out.join("stats.csv"), table.csv())?;
    }
    Ok(())
}

fn metrics(args: MetricsArgs) -> Result<()> {
    let image = eval::read_exr_rgb(&args.image)?;
    let reference = eval::read_exr_rgb(&args.reference)?;
    eval::check_same_size(&image, &reference, &args.image, &args.reference)?;
    eval::check_finite(&image, &args.image)?;
    eval::check_finite(&reference, &args.reference)?;
    let scores = eval::metrics::score(&image, &reference);
    if args.json {
        println!("{}", serde_json::to_string(&eval::ReportedScores::from(scores))?);
    } else {
        let ssim = scores.ssim.map_or("n/a (image smaller than the 11x11 window)".to_string(), |s| format!("{s:.6}"));
        println!(
            "PSNR {:.4} dB\nRMSE {:.6}\nSSIM {ssim}\nSSIM (global) {:.6}",
            scores.psnr, scores.rmse, scores.ssim_global
        );
    }
    Ok(())
}

fn bar(quiet: bool, template: &str) -> indicatif::ProgressBar {
    if quiet {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(indicatif::ProgressStyle::with_template(template).expect("a valid template"));
    bar
}

fn pipeline_makefile(args: PipelineMakefileArgs) -> Result<()> {
    let pipeline = pipeline::Pipeline::load(&args.pipeline)?;
    let text = pipeline.makefile(&args.pipeline)?;
    check_recipes(&text).with_context(|| format!("{}: a generated rule is wrong", args.pipeline.display()))?;
    if let Some(parent) = args.out.parent() {
        std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
    }
    Ok(files::write(&args.out, &text)?)
}

fn pipeline_slurm(args: PipelineSlurmArgs) -> Result<()> {
    let pipeline = pipeline::Pipeline::load(&args.pipeline)?;
    let cluster = args.cluster.as_deref().map(slurm::Cluster::load).transpose()?.unwrap_or_default();
    if !args.dry_run {
        pipeline.write_configs()?;
    }
    let steps = pipeline.steps(&args.pipeline)?;
    check_recipes(&pipeline.makefile_of(&steps, &args.pipeline)?)
        .with_context(|| format!("{}: a generated command is wrong", args.pipeline.display()))?;
    let sppkit = std::env::current_exe().context("cannot find this program's path")?;
    let root = std::env::current_dir().context("cannot read the current folder")?;
    let jobs = slurm::plan(&pipeline, &steps, &cluster, &sppkit, &root);
    if jobs.is_empty() {
        eprintln!("every step of {} is done; nothing to submit", args.pipeline.display());
        return Ok(());
    }
    if args.dry_run {
        slurm::print_dry_run(&jobs);
        return Ok(());
    }
    let ids = slurm::submit(&pipeline, &jobs)?;
    for (job, id) in jobs.iter().zip(&ids) {
        eprintln!("{id}\t{}", job.name);
    }
    eprintln!(
        "{} jobs submitted; follow them with `squeue --me` and `sppkit pipeline status --pipeline {}`",
        ids.len(),
        args.pipeline.display()
    );
    Ok(())
}

fn pipeline_status(args: PipelineStatusArgs) -> Result<()> {
    let pipeline = pipeline::Pipeline::load(&args.pipeline)?;
    for (step, state) in slurm::status(&pipeline, &pipeline.steps(&args.pipeline)?) {
        println!("{step}: {state}");
    }
    Ok(())
}

/// Parses every `sppkit` command of the generated rules with this program's
/// own flag parser, so that a flag the pipeline writes wrongly fails here and
/// not at that step of a long `make`.
fn check_recipes(makefile: &str) -> Result<()> {
    for line in makefile.lines() {
        for (_, command) in line.match_indices("$(SPPKIT) ").map(|(at, _)| line.split_at(at)) {
            let words = command.split([';', '\\']).next().unwrap_or_default().split_whitespace();
            // Make's automatic variables stand for the rule's target.
            let words = words.map(|word| word.replace("$(@D)", "out").replace("$@", "out/target"));
            Cli::try_parse_from(std::iter::once("sppkit".to_string()).chain(words.skip(1)))
                .map_err(|err| anyhow::anyhow!("`{}`: {}", command.trim(), err.render().to_string().trim()))?;
        }
    }
    Ok(())
}

fn report(args: ReportArgs) -> Result<()> {
    let pipeline = pipeline::Pipeline::load(&args.pipeline)?;
    let steps = pipeline.steps(&args.pipeline)?;
    let missing: Vec<&str> =
        steps.iter().filter(|step| step.name != "report" && !step.target.exists()).map(|s| s.name.as_str()).collect();
    if !missing.is_empty() {
        bail!(
            "{}: the report reads every step's results, and {} of {} steps have none yet ({}); run the pipeline \
             first (`make PROFILE=NAME`, or `sppkit pipeline slurm`)",
            args.pipeline.display(),
            missing.len(),
            steps.len() - 1,
            missing.join(", ")
        );
    }
    let written = pipeline_report::write(&pipeline, &args.out)?;
    eprintln!("report written to {}", written.display());
    Ok(())
}

fn train(args: TrainArgs, quiet: bool) -> Result<()> {
    let config = denoise::TrainConfig::load(&args.config)?;
    if args.restart_if_changed && denoise::ModelDir::new(&args.out).remove_if_trained_otherwise(&config)? {
        eprintln!("{}: trained with another configuration; started over", args.out.display());
    }
    let device = args.device.open()?.autodiff();
    let progress = bar(quiet, "{msg} [{bar:30}] {pos}/{len} batches, {elapsed} (eta {eta})");
    let summary = denoise::train(&config, &args.out, &device, &progress, |record| {
        let validation = record.validation.map_or(String::new(), |s| {
            format!(", validation PSNR {:.2} dB, RMSE {:.5}, SSIM {:.4}", s.psnr, s.rmse, s.ssim.unwrap_or(f64::NAN))
        });
        progress.suspend(|| {
            eprintln!(
                "epoch {}/{}: loss {:.5}, learning rate {:.3e}{validation} ({:.1} s)",
                record.epoch, config.epochs, record.loss, record.learning_rate, record.seconds
            )
        });
        std::ops::ControlFlow::Continue(())
    })?;
    progress.finish_and_clear();
    match (summary.resumed_from, summary.epochs.is_empty()) {
        (Some(epoch), true) => eprintln!("{}: already trained ({epoch} epochs)", args.out.display()),
        (Some(epoch), false) => eprintln!("resumed after epoch {epoch}; {} epochs trained", summary.epochs.len()),
        (None, _) => eprintln!("{} epochs trained into {}", summary.epochs.len(), args.out.display()),
    }
    Ok(())
}

fn denoise(args: DenoiseArgs, quiet: bool) -> Result<()> {
    let device = args.device.open()?;
    let model = denoise::TrainedModel::load(&args.model, &device)?;
    let progress = bar(quiet, "denoising [{bar:30}] {pos}/{len} frames, {elapsed} (eta {eta})");
    let count = denoise::denoise_dataset(&model, &args.input, &args.out, &device, &progress)?;
    progress.finish_and_clear();
    eprintln!("{count} frames denoised into {}", args.out.display());
    Ok(())
}

fn evaluate(args: EvalArgs, quiet: bool) -> Result<()> {
    let scoring = if args.noisy_target { eval::Scoring::NoisyCopy } else { eval::Scoring::Reference };
    let scored = match (&args.model, &args.outputs) {
        (None, None) => eval::evaluate_input(&args.input, &args.target, scoring)?,
        (None, Some(outputs)) => eval::evaluate_array(&args.input, &args.target, outputs, scoring)?,
        (Some(model_dir), _) => {
            let device = args.device.open()?;
            let model = denoise::TrainedModel::load(model_dir, &device)?;
            let pair = eval::open_validation_pair(&args.input, &args.target, scoring.target_kind())?;
            let progress = bar(quiet, "evaluating [{bar:30}] {pos}/{len} frames, {elapsed} (eta {eta})");
            let scored =
                denoise::evaluate_model(&model, &pair, scoring, args.frames_out.as_deref(), &device, &progress)?;
            progress.finish_and_clear();
            scored
        }
    };
    files::write(&args.out, scored.to_json())?;
    eprintln!("{}", scored.summary());
    Ok(())
}

fn export(args: ExportArgs) -> Result<()> {
    let model = denoise::TrainedModel::load(&args.model, &denoise::Device::flex())?;
    // The model's own files (a checkpoint, its config) are never written over.
    let out_folder = args.out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
    if let (Ok(folder), Ok(model_root)) = (out_folder.canonicalize(), args.model.canonicalize()) {
        if folder.starts_with(&model_root) {
            bail!(
                "{}: --out lies inside the model folder {}; write it elsewhere",
                args.out.display(),
                args.model.display()
            );
        }
    }
    let count = denoise::export::export_safetensors(&model, &args.out)?;
    eprintln!("{count} tensors of {} (epoch {}) written to {}", args.model.display(), model.epoch, args.out.display());
    Ok(())
}

/// Peak resident memory of this process, where the OS reports it (Linux).
fn peak_memory_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|line| line.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

fn parse_materials(value: &str) -> Result<frames::Materials, String> {
    match value {
        "full" => Ok(frames::Materials::Full),
        "diffuse" => Ok(frames::Materials::Diffuse),
        _ => Err(format!("`{value}` is not a material reading: use full or diffuse")),
    }
}

fn parse_masking(value: &str) -> Result<frames::Masking, String> {
    match value {
        "height-correlated" => Ok(frames::Masking::HeightCorrelated),
        "separable" => Ok(frames::Masking::Separable),
        _ => Err(format!("`{value}` is not a masking form: use height-correlated or separable")),
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;

    #[test]
    fn every_command_of_every_shipped_pipeline_parses_with_the_command_line_parser() {
        for profile in ["demo", "quick", "study", "paper"] {
            let path = Path::new("pipelines").join(format!("{profile}.toml"));
            let mut pipeline = pipeline::Pipeline::load(&path).unwrap();
            let dir = tempfile::tempdir().unwrap();
            pipeline.out = dir.path().join(profile);
            let rules = pipeline.makefile(&path).unwrap();
            let commands = rules.matches("$(SPPKIT) ").count();
            let steps = pipeline.renders.len() + pipeline.datasets.len() + 2 * pipeline.models.len() + 4;
            assert_eq!(commands, steps, "{profile}: a command per render, data set, training and evaluation");
            check_recipes(&rules).unwrap_or_else(|err| panic!("{profile}: {err:#}"));
        }
        let wrong = "x:\n\t$(SPPKIT) render --scene s --width 8 --height 8 --spp 0 --seed 1 --frames 0..1 --out $@";
        let err = format!("{:#}", check_recipes(wrong).unwrap_err());
        assert!(err.contains("--spp") && err.contains("render --scene s"), "{err}");
        let misspelt = "\telse $(SPPKIT) eval --inputs a --target b --out $@; fi";
        assert!(format!("{:#}", check_recipes(misspelt).unwrap_err()).contains("--inputs"));
    }
}
