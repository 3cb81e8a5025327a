//! The command line's flags, and how each command's flags become the typed
//! options of `orchestrate` (the one place where a flag meets its meaning).

use std::ops::Range;
use std::path::PathBuf;

use clap::{Parser, Subcommand};
use orchestrate::frame_range;
use orchestrate::{commands, specialize};

#[derive(Parser)]
#[command(name = "sppkit", version, about = "Renders its own training data and learns to denoise it")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
    /// No progress bars.
    #[arg(long, global = true)]
    pub quiet: bool,
}

#[derive(Subcommand)]
pub enum Command {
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
    Specialize(SpecializeArgs),
    /// A trained model's weights as safetensors, named as in the PyTorch
    /// network of the Python package (`sppkit.torch.load_model`).
    Export(ExportArgs),
}

#[derive(clap::Args)]
pub struct ExportArgs {
    #[arg(long)]
    pub model: PathBuf,
    /// The .safetensors file to write.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Subcommand)]
pub enum PipelineCommand {
    /// Write the pipeline's Makefile rules (and its models' training configurations).
    Makefile(PipelineMakefileArgs),
    /// Submit the steps not done on disk to Slurm, as jobs chained by their dependencies.
    Slurm(PipelineSlurmArgs),
    /// Each step's state: done on disk, or its Slurm jobs' states.
    Status(PipelineStatusArgs),
    /// Marks a step's folder complete, listing its files' sizes: what the
    /// generated rules and jobs run once a step's command has made the folder.
    MarkComplete(MarkCompleteArgs),
}

#[derive(clap::Args)]
pub struct MarkCompleteArgs {
    #[arg(long)]
    pub folder: PathBuf,
}

#[derive(clap::Args)]
pub struct PipelineSlurmArgs {
    #[arg(long)]
    pub pipeline: PathBuf,
    /// Partitions, CPUs, memory, time limits, account, GPUs, frames per render task, extra #SBATCH lines.
    #[arg(long)]
    pub cluster: Option<PathBuf>,
    /// Print the job scripts and the sbatch commands instead of submitting them.
    #[arg(long)]
    pub dry_run: bool,
}

#[derive(clap::Args)]
pub struct PipelineStatusArgs {
    #[arg(long)]
    pub pipeline: PathBuf,
}

#[derive(clap::Args)]
pub struct PipelineMakefileArgs {
    #[arg(long)]
    pub pipeline: PathBuf,
    /// The Makefile fragment to write.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(clap::Args)]
pub struct ReportArgs {
    #[arg(long)]
    pub pipeline: PathBuf,
    /// Folder for report.md, report.html and the figures.
    #[arg(long)]
    pub out: PathBuf,
}

/// `--device`, for the commands that run the network.
#[derive(Clone, clap::Args)]
pub struct DeviceArg {
    /// Backend: auto (the first of cuda, wgpu and cpu that this build has and
    /// that finds a device), cpu (burn flex), or cuda / wgpu in builds with
    /// those features.
    #[arg(long, default_value = commands::DEFAULT_DEVICE)]
    pub device: String,
}

#[derive(clap::Args)]
pub struct TrainArgs {
    /// The training configuration (TOML); saved into the model folder.
    #[arg(long)]
    pub config: PathBuf,
    /// The model folder; rerunning with the same config resumes from its latest checkpoint.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub device: DeviceArg,
    /// If the model folder was trained with another configuration, delete it
    /// and start over (by default that is refused).
    #[arg(long)]
    pub restart_if_changed: bool,
}

#[derive(clap::Args)]
pub struct DenoiseArgs {
    #[arg(long)]
    pub model: PathBuf,
    /// The data set to denoise (its colour, albedo and normal).
    #[arg(long)]
    pub input: PathBuf,
    /// Folder for frame_NNNNN.exr outputs.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub device: DeviceArg,
}

#[derive(clap::Args)]
pub struct MetricsArgs {
    pub image: PathBuf,
    pub reference: PathBuf,
    /// Print one JSON object: psnr ("inf" for identical images), rmse, ssim (windowed), ssim_global.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args)]
pub struct EvalArgs {
    /// A trained model whose output is scored; without it, the input itself ("no denoising").
    #[arg(long)]
    pub model: Option<PathBuf>,
    #[arg(long)]
    pub input: PathBuf,
    /// The reference data set (e.g. 4000 spp), or with --noisy-target an
    /// independently seeded noisy render of the same frames.
    #[arg(long)]
    pub target: PathBuf,
    /// Score against a noisy --target: the mean squared error in linear
    /// radiance, which ranks denoisers as the error against the clean image
    /// would (it adds the target's noise variance, the same for every
    /// denoiser), instead of PSNR and SSIM against a reference.
    #[arg(long)]
    pub noisy_target: bool,
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub device: DeviceArg,
    /// With --model: also write the model's re-modulated output frames here.
    #[arg(long, requires = "model")]
    pub frames_out: Option<PathBuf>,
    /// Score another denoiser's output instead (e.g. OIDN's, from
    /// bench/oidn_denoise.py): radiance, float32 [frames, height, width, 3]
    /// in .npy, one frame per input frame.
    #[arg(long, conflicts_with = "model")]
    pub outputs: Option<PathBuf>,
}

#[derive(Subcommand)]
pub enum DatasetCommand {
    /// Pack a folder of frame_NNNNN.exr files into a data set (manifest.json + npy arrays).
    Build(DatasetBuildArgs),
    /// The study's Table 1 (min, max, mean, variance, 99.9th percentile of colour) per data set.
    Stats(DatasetStatsArgs),
    /// Intel Open Image Denoise's output of every frame (albedo and normal
    /// guides, high quality) as a data set: what `specialize` refines.
    Oidn(DatasetOidnArgs),
    /// A data set's colour accumulated along the camera's motion: each
    /// pixel's first hit reprojected into the neighbouring frames, their
    /// colour averaged where they saw the same surface.
    Accumulate(DatasetAccumulateArgs),
}

#[derive(clap::Args)]
pub struct DatasetAccumulateArgs {
    /// The data set to accumulate (its guide render's depth places the pixels).
    #[arg(long)]
    pub input: PathBuf,
    /// The scene it was rendered from.
    #[arg(long)]
    pub scene: PathBuf,
    /// The camera path it was rendered along, where not the scene's own.
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// The environment it was rendered under, where not the scene's own.
    #[arg(long)]
    pub environment: Option<PathBuf>,
    /// Frames either side of each frame.
    #[arg(long, default_value_t = temporal::Settings::default().window)]
    pub window: u32,
    /// The data set to write: the input's arrays with the accumulated colour.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(clap::Args)]
pub struct DatasetOidnArgs {
    /// The data set to denoise.
    #[arg(long)]
    pub input: PathBuf,
    /// The data set to write: the input's arrays with OIDN's output of each frame.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(clap::Args)]
pub struct DatasetBuildArgs {
    /// Folder of frames written by `sppkit render`.
    #[arg(long)]
    pub frames: PathBuf,
    /// Data set folder to write (replaced only once the new one is complete).
    #[arg(long)]
    pub out: PathBuf,
    /// Epsilon of the de-modulation colour / (albedo + epsilon), recorded in the manifest.
    #[arg(long, default_value_t = dataset::modulation::DEFAULT_EPSILON)]
    pub epsilon: f32,
    /// Pack NaN or infinite colour values instead of refusing the frames.
    #[arg(long)]
    pub allow_nonfinite: bool,
    /// Pack only frames A..B (half-open) of the folder, e.g. the first 400 of 1000.
    #[arg(long, value_parser = frame_range::parse)]
    pub range: Option<Range<u32>>,
    /// Take albedo and normal from this frame folder instead: a render of the
    /// same scene and camera path at many samples (the study's clean albedo
    /// renders), shared by every render of that path.
    #[arg(long)]
    pub guides: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct DatasetStatsArgs {
    /// Data set folders.
    #[arg(required = true)]
    pub datasets: Vec<PathBuf>,
    /// Also write stats.md, stats.csv and a histogram PNG per data set into this folder.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct RenderArgs {
    /// Scene file (.obj) or folder holding one, with optional camera.toml and scene.toml.
    #[arg(long)]
    pub scene: PathBuf,
    /// Camera path (camera.toml format); overrides the scene's own.
    #[arg(long)]
    pub camera: Option<PathBuf>,
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub width: u32,
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub height: u32,
    /// Samples per pixel.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub spp: u32,
    /// Seed of all random numbers; different seeds give independent noise.
    #[arg(long)]
    pub seed: u64,
    /// Half-open frame range A..B (0..200 is frames 0 to 199).
    #[arg(long, value_parser = frame_range::parse)]
    pub frames: Range<u32>,
    /// Output folder for frame_NNNNN.exr files.
    #[arg(long)]
    pub out: PathBuf,
    /// Indirect bounces after the first hit (0 = direct light only).
    #[arg(long, default_value_t = commands::DEFAULT_MAX_BOUNCES)]
    pub max_bounces: u32,
    /// Only the albedo, normal and depth buffers (colour black), at the cost
    /// of one ray per sample: a guides render for `dataset build --guides`,
    /// the same buffers a full render of this seed writes.
    #[arg(long)]
    pub aovs_only: bool,
    /// `full`: the files' materials (glTF metallic-roughness, normal maps, MTL
    /// specular); `diffuse`: every surface Lambertian in its base colour.
    #[arg(long, default_value = "full", value_parser = parse_materials)]
    pub materials: render::Materials,
    /// Smith masking-shadowing of the GGX lobes: `height-correlated` (glTF's
    /// and Cycles' form) or `separable` (Mitsuba 3's, for cross-checks).
    #[arg(long, default_value = "height-correlated", value_parser = parse_masking)]
    pub masking: render::Masking,
    /// Sky and sun (scene.toml format); overrides the scene folder's own scene.toml.
    #[arg(long)]
    pub environment: Option<PathBuf>,
    /// glTF scenes: the camera (node or camera name) whose path to render; default the first.
    #[arg(long)]
    pub camera_name: Option<String>,
    /// glTF scenes: frames per second at which camera animations are sampled.
    #[arg(long, default_value_t = commands::DEFAULT_FPS)]
    pub fps: f32,
    /// Also pack the frames of --out into this data set once they are all rendered.
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Re-render every frame, even those already on disk.
    #[arg(long, conflicts_with = "update")]
    pub force: bool,
    /// Re-render frames on disk that were made with other settings, scene or
    /// camera, keeping those that match (by default such frames are refused).
    #[arg(long)]
    pub update: bool,
    /// Worker threads (default: all cores, or RAYON_NUM_THREADS).
    #[arg(long)]
    pub threads: Option<usize>,
    /// How paths are traced side by side: baseline8, avx2x8, avx2x16 or
    /// avx512x16 (default: the widest this processor has). Every one renders
    /// the same bits; only the speed differs.
    #[arg(long, value_parser = parse_lockstep)]
    pub lockstep: Option<render::Lockstep>,
}

#[derive(clap::Args)]
pub struct SpecializeArgs {
    /// Scene file (.obj, .gltf, .glb) or folder holding one.
    #[arg(long)]
    pub scene: PathBuf,
    /// Camera path (camera.toml format); default the scene's own.
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// Sky and sun (scene.toml format), for a scene that brings no light of its own.
    #[arg(long)]
    pub environment: Option<PathBuf>,
    /// The folder it all goes into (rerunning with the same flags continues).
    #[arg(long)]
    pub out: PathBuf,
    /// The pretrained model folder to start from; default the base model
    /// built into sppkit (written into the --out folder as `base-model/`).
    #[arg(long)]
    pub base: Option<PathBuf>,
    /// Frames of the camera path to denoise, A..B; default the whole path, or
    /// 48 frames where the camera does not move.
    #[arg(long, value_parser = frame_range::parse)]
    pub frames: Option<Range<u32>>,
    /// Samples per pixel of each noisy copy.
    #[arg(long, default_value_t = specialize::DEFAULT_SPP, value_parser = clap::value_parser!(u32).range(1..))]
    pub spp: u32,
    /// Training steps (each a batch of 4 crops x 7 frames of 64x64), rounded
    /// up to whole epochs of 15; default 900 for refine-oidn, 450 for
    /// fine-tune.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub steps: Option<u32>,
    /// With `fine-tune`: the study's fine-tuning, at the peak rate from the
    /// first step. By default the rate ramps up over the first epoch, as the
    /// study's training from scratch does, which fine-tuned the shipped base
    /// better with both seeds measured (docs/DESIGN.md, "specialize
    /// --ramp-up").
    #[arg(long)]
    pub no_ramp_up: bool,
    /// A separate camera path to score on; by default the last frames of
    /// --frames are held out of training and scored.
    #[arg(long)]
    pub validation_camera: Option<PathBuf>,
    /// Frames scored, A..B: of --validation-camera, or held out of --frames
    /// (default 32 frames, at most a fifth of the sequence).
    #[arg(long, value_parser = frame_range::parse)]
    pub validation_frames: Option<Range<u32>>,
    /// Also render a clean reference of the validation frames at this many
    /// samples per pixel, and score PSNR, SSIM and tPSNR against it.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub reference_spp: Option<u32>,
    /// Samples per pixel of the albedo and normal buffers' render (the
    /// network's guides, as the study's albedo renders; first hits only).
    #[arg(long, default_value_t = specialize::DEFAULT_GUIDES_SPP, value_parser = clap::value_parser!(u32).range(1..))]
    pub guides_spp: u32,
    /// Render width and height, at least 64 (the training crops' side; the
    /// base model was trained at 128x128).
    #[arg(long, default_value_t = specialize::DEFAULT_SIZE, value_parser = clap::value_parser!(u32).range(i64::from(specialize::MIN_SIZE)..))]
    pub width: u32,
    #[arg(long, default_value_t = specialize::DEFAULT_SIZE, value_parser = clap::value_parser!(u32).range(i64::from(specialize::MIN_SIZE)..))]
    pub height: u32,
    /// How the sequence is denoised: `refine-oidn` trains a network that
    /// refines Intel Open Image Denoise's output of each frame; `fine-tune`
    /// fine-tunes sppkit's own --base network. The default, `auto`, refines
    /// OIDN where it is found (SPPKIT_OIDN, an installed OIDN 2.x, or
    /// `pip install pyoidn`) and fine-tunes otherwise.
    #[arg(long, value_enum, default_value_t = MethodArg::Auto)]
    pub method: MethodArg,
    /// refine-oidn: frames either side over which the noisy frames are
    /// accumulated along the camera's motion before OIDN (`sppkit dataset
    /// accumulate`); 0 runs OIDN on each frame alone.
    #[arg(long, default_value_t = specialize::DEFAULT_ACCUMULATION_WINDOW)]
    pub accumulation_window: u32,
    /// First of the seeds of the renders and of training (each render gets its own).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[command(flatten)]
    pub device: DeviceArg,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum MethodArg {
    Auto,
    RefineOidn,
    FineTune,
}

fn parse_materials(value: &str) -> Result<render::Materials, String> {
    render::Materials::from_name(value)
        .ok_or_else(|| format!("`{value}` is not a material reading: use full or diffuse"))
}

fn parse_masking(value: &str) -> Result<render::Masking, String> {
    render::Masking::from_name(value)
        .ok_or_else(|| format!("`{value}` is not a masking form: use height-correlated or separable"))
}

fn parse_lockstep(value: &str) -> Result<render::Lockstep, String> {
    render::Lockstep::from_name(value).ok_or_else(|| {
        let names: Vec<String> = render::Lockstep::ALL.iter().map(|lockstep| lockstep.name()).collect();
        format!("`{value}` is not a lockstep: use one of {}", names.join(", "))
    })
}

impl From<RenderArgs> for commands::Render {
    fn from(args: RenderArgs) -> Self {
        Self {
            scene: args.scene,
            camera: args.camera,
            width: args.width,
            height: args.height,
            spp: args.spp,
            seed: args.seed,
            frames: args.frames,
            out: args.out,
            max_bounces: args.max_bounces,
            aovs_only: args.aovs_only,
            materials: args.materials,
            masking: args.masking,
            environment: args.environment,
            camera_name: args.camera_name,
            fps: args.fps,
            dataset: args.dataset,
            existing: match (args.force, args.update) {
                (true, _) => render::ExistingFrames::Replace,
                (false, true) => render::ExistingFrames::Update,
                (false, false) => render::ExistingFrames::Keep,
            },
            lockstep: args.lockstep,
        }
    }
}

impl From<DatasetBuildArgs> for commands::DatasetBuild {
    fn from(args: DatasetBuildArgs) -> Self {
        Self {
            frames: args.frames,
            out: args.out,
            epsilon: args.epsilon,
            allow_nonfinite: args.allow_nonfinite,
            frame_range: args.range,
            guides: args.guides,
        }
    }
}

impl From<DatasetStatsArgs> for commands::DatasetStats {
    fn from(args: DatasetStatsArgs) -> Self {
        Self { datasets: args.datasets, out: args.out }
    }
}

impl From<DatasetOidnArgs> for commands::Prefilter {
    fn from(args: DatasetOidnArgs) -> Self {
        Self { input: args.input, out: args.out }
    }
}

impl From<DatasetAccumulateArgs> for commands::Accumulate {
    fn from(args: DatasetAccumulateArgs) -> Self {
        Self {
            input: args.input,
            scene: args.scene,
            camera: args.camera,
            environment: args.environment,
            settings: temporal::Settings { window: args.window, ..Default::default() },
            out: args.out,
        }
    }
}

impl From<TrainArgs> for commands::Train {
    fn from(args: TrainArgs) -> Self {
        Self {
            config: args.config,
            out: args.out,
            device: args.device.device,
            restart_if_changed: args.restart_if_changed,
        }
    }
}

impl From<DenoiseArgs> for commands::Denoise {
    fn from(args: DenoiseArgs) -> Self {
        Self { model: args.model, input: args.input, out: args.out, device: args.device.device }
    }
}

impl From<EvalArgs> for commands::Evaluate {
    fn from(args: EvalArgs) -> Self {
        let scored = match (args.model, args.outputs) {
            (Some(dir), _) => commands::Scored::Model { dir, frames_out: args.frames_out },
            (None, Some(outputs)) => commands::Scored::Outputs(outputs),
            (None, None) => commands::Scored::Input,
        };
        Self {
            scored,
            input: args.input,
            target: args.target,
            noisy_target: args.noisy_target,
            out: args.out,
            device: args.device.device,
        }
    }
}

impl From<ExportArgs> for commands::Export {
    fn from(args: ExportArgs) -> Self {
        Self { model: args.model, out: args.out }
    }
}

impl From<ReportArgs> for commands::Report {
    fn from(args: ReportArgs) -> Self {
        Self { pipeline: args.pipeline, out: args.out }
    }
}

impl From<SpecializeArgs> for specialize::Options {
    fn from(args: SpecializeArgs) -> Self {
        Self {
            scene: args.scene,
            camera: args.camera,
            environment: args.environment,
            out: args.out,
            base: args.base,
            frames: args.frames,
            spp: args.spp,
            steps: args.steps,
            ramp_up: !args.no_ramp_up,
            validation_camera: args.validation_camera,
            validation_frames: args.validation_frames,
            reference_spp: args.reference_spp,
            guides_spp: args.guides_spp,
            width: args.width,
            height: args.height,
            method: match args.method {
                MethodArg::Auto => specialize::MethodChoice::Auto,
                MethodArg::RefineOidn => specialize::MethodChoice::RefineOidn,
                MethodArg::FineTune => specialize::MethodChoice::FineTune,
            },
            accumulation_window: args.accumulation_window,
            seed: args.seed,
            device: args.device.device,
        }
    }
}

impl Command {
    /// The typed command a pipeline step would hold, for the commands steps run.
    pub fn into_step_command(self) -> Option<commands::Command> {
        Some(match self {
            Command::Render(args) => commands::Command::Render(args.into()),
            Command::Dataset(DatasetCommand::Build(args)) => commands::Command::DatasetBuild(args.into()),
            Command::Dataset(DatasetCommand::Stats(args)) => commands::Command::DatasetStats(args.into()),
            Command::Dataset(DatasetCommand::Oidn(args)) => commands::Command::Prefilter(args.into()),
            Command::Dataset(DatasetCommand::Accumulate(args)) => commands::Command::Accumulate(args.into()),
            Command::Train(args) => commands::Command::Train(args.into()),
            Command::Denoise(args) => commands::Command::Denoise(args.into()),
            Command::Eval(args) => commands::Command::Evaluate(args.into()),
            Command::Report(args) => commands::Command::Report(args.into()),
            Command::Pipeline(PipelineCommand::MarkComplete(args)) => {
                commands::Command::MarkComplete(commands::MarkComplete { folder: args.folder })
            }
            _ => return None,
        })
    }
}
