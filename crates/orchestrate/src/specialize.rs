//! `sppkit specialize`: the study's best recipe as one command. A model
//! pretrained on clean renders of other scenes is fine-tuned on pairs of
//! independently seeded noisy renders of the user's scene (Noise2Noise), with
//! no clean render of it; the scene's sequence is then denoised, and the base
//! and the specialised model are scored on held-out frames against a third
//! and fourth noisy copy (see `eval::noisy_target`), and against a clean
//! reference where `--reference-spp` asks for one.
//!
//! The work is a list of stages, each with the file that says it is done and
//! the files it needs, run in order like make's rules: a stage whose target
//! is newer than its inputs is skipped, so a rerun continues where an
//! interrupted one stopped (and the render and training stages themselves
//! resume inside).

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use progress::Progress;
use serde::{Deserialize, Serialize};

use crate::commands::{self, Command};
use crate::frame_range::FrameRange;
use crate::stage::{self, Action, Step, complete};

/// What `sppkit specialize` is asked, its flags typed (the command line's
/// help says what each means).
#[derive(Clone, Debug, PartialEq)]
pub struct Options {
    pub scene: PathBuf,
    pub camera: Option<PathBuf>,
    pub environment: Option<PathBuf>,
    /// The folder it all goes into (rerunning with the same options continues).
    pub out: PathBuf,
    /// The pretrained model folder to start from; `None`: the base model
    /// built into sppkit (written into `out` as `base-model/`).
    pub base: Option<PathBuf>,
    /// Default the whole camera path, or [`STILL_CAMERA_FRAMES`] frames
    /// where the camera does not move.
    pub frames: Option<Range<u32>>,
    pub spp: u32,
    /// Default [`REFINEMENT_STEPS`] for refine-oidn, [`FINE_TUNING_STEPS`] for fine-tune.
    pub steps: Option<u32>,
    /// Fine-tuning's rate ramps up over the first epoch (`false`: the study's
    /// fine-tuning, at the peak rate from the first step).
    pub ramp_up: bool,
    pub validation_camera: Option<PathBuf>,
    pub validation_frames: Option<Range<u32>>,
    pub reference_spp: Option<u32>,
    pub guides_spp: u32,
    pub width: u32,
    pub height: u32,
    pub method: MethodChoice,
    /// Frames either side over which refine-oidn accumulates the noisy
    /// frames along the camera's motion before OIDN; 0: OIDN on each frame.
    pub accumulation_window: u32,
    pub seed: u64,
    pub device: String,
}

/// The defaults of the options that have one.
pub const DEFAULT_SPP: u32 = 1;
/// See docs/DESIGN.md, "Accumulation along the camera's motion".
pub const DEFAULT_ACCUMULATION_WINDOW: u32 = 8;
pub const DEFAULT_GUIDES_SPP: u32 = 16;
/// Width and height; the base model was trained at 128x128.
pub const DEFAULT_SIZE: u32 = 128;
/// The least width and height: the training crops' side.
pub const MIN_SIZE: u32 = CROP as u32;

impl Options {
    /// Every option at its default, for `scene` into `out`.
    pub fn new(scene: &Path, out: &Path) -> Self {
        Self {
            scene: scene.to_path_buf(),
            camera: None,
            environment: None,
            out: out.to_path_buf(),
            base: None,
            frames: None,
            spp: DEFAULT_SPP,
            steps: None,
            ramp_up: true,
            validation_camera: None,
            validation_frames: None,
            reference_spp: None,
            guides_spp: DEFAULT_GUIDES_SPP,
            width: DEFAULT_SIZE,
            height: DEFAULT_SIZE,
            method: MethodChoice::Auto,
            accumulation_window: DEFAULT_ACCUMULATION_WINDOW,
            seed: 1,
            device: crate::commands::DEFAULT_DEVICE.into(),
        }
    }
}

/// How the sequence is to be denoised: `Auto` refines OIDN where it is
/// found and fine-tunes otherwise.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MethodChoice {
    Auto,
    RefineOidn,
    FineTune,
}

/// How the sequence is denoised (see `--method`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
enum Method {
    /// A network trained from zero on OIDN's output, the noisy colour and the
    /// guides, that starts as the identity on OIDN's output.
    RefineOidn,
    /// The study's recipe: sppkit's base network fine-tuned on noisy targets.
    #[default]
    FineTune,
}

/// The frames of a camera that does not move (a single key): 39 to train on
/// once the validation frames are held out.
pub const STILL_CAMERA_FRAMES: u32 = 48;

/// The study profile's batch of fine-tuning (pipelines/study.toml).
const CROP: usize = 64;
const BATCH_FRAMES: usize = 7;
const BATCH_SIZE: usize = 4;
/// The study's fine-tuning rate (its Table 2 models).
const LEARNING_RATE: f64 = 3e-4;
/// The study profile's fine-tuning steps.
pub const FINE_TUNING_STEPS: u32 = 450;
/// A refinement of OIDN's output: a network narrower than the base (it
/// corrects OIDN's output rather than denoising), at three times the rate,
/// trained for twice the steps in less time (docs/DESIGN.md, "Refining
/// OIDN, measured").
const REFINEMENT_LEARNING_RATE: f64 = 3e-4;
pub const REFINEMENT_STEPS: u32 = 900;
const REFINEMENT_WIDTHS: [usize; 5] = [16, 24, 32, 40, 48];
const VALIDATION_FRAMES: u32 = 32;
const STEPS_PER_EPOCH: u32 = 15;
/// Indirect bounces, as the shipped profiles render.
const MAX_BOUNCES: u32 = 1;

/// Everything the outputs depend on, resolved from the flags: `specialize.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Settings {
    scene: PathBuf,
    camera: Option<PathBuf>,
    environment: Option<PathBuf>,
    frames: FrameRange,
    validation_camera: Option<PathBuf>,
    validation_frames: FrameRange,
    width: u32,
    height: u32,
    spp: u32,
    guides_spp: u32,
    reference_spp: Option<u32>,
    steps: u32,
    /// Absent from folders specialised before the flag existed: the study's reading.
    #[serde(default)]
    ramp_up: bool,
    /// Absent from folders specialised before OIDN was an option: fine-tuning.
    #[serde(default)]
    method: Method,
    /// Absent from folders specialised before accumulation: OIDN on each frame.
    #[serde(default)]
    accumulation_window: u32,
    /// `None`: the base model built into sppkit.
    base: Option<PathBuf>,
    seeds: Seeds,
}

/// `path` made absolute with its links resolved where it exists (a missing
/// file is reported by the stage that reads it), so that the same scene named
/// from another folder, or by a relative and an absolute path, is the same
/// setting.
fn canonical(path: &Path) -> PathBuf {
    path.canonicalize().unwrap_or_else(|_| path.to_path_buf())
}

/// One seed per render, so that every noisy copy is independent of the others.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Seeds {
    training: u64,
    noisy_a: u64,
    noisy_b: u64,
    guides: u64,
    validation_a: u64,
    validation_b: u64,
    validation_guides: u64,
    reference: u64,
}

impl Seeds {
    fn from_first(seed: u64) -> Self {
        let nth = |n: u64| seed.wrapping_add(n);
        Self {
            training: seed,
            noisy_a: nth(0),
            noisy_b: nth(1),
            guides: nth(2),
            validation_a: nth(3),
            validation_b: nth(4),
            validation_guides: nth(5),
            reference: nth(6),
        }
    }
}

impl Settings {
    fn resolve(args: &Options, oidn_found: bool) -> Result<Self> {
        let method = match args.method {
            MethodChoice::Auto if oidn_found => Method::RefineOidn,
            MethodChoice::Auto | MethodChoice::FineTune => Method::FineTune,
            MethodChoice::RefineOidn if oidn_found => Method::RefineOidn,
            MethodChoice::RefineOidn => {
                bail!(
                    "--method refine-oidn needs Open Image Denoise, which was not found ({})",
                    crate::oidn_library::HOW_TO_INSTALL
                )
            }
        };
        let path_frames = |camera: Option<&Path>| -> Result<Range<u32>> {
            let path = match camera {
                Some(file) => scene::CameraPath::load(file).context("cannot load the camera path")?,
                None => scene::Scene::load(&args.scene).context("cannot load the scene")?.camera_path(),
            };
            let (first, last) = path.key_frames();
            // A camera that holds still still gets frames to train on: each
            // frame's noise is its own.
            let end = if first == last { first.saturating_add(STILL_CAMERA_FRAMES) } else { last.saturating_add(1) };
            crate::frame_range::bounded(first..end)
                .map_err(|message| anyhow::anyhow!("the camera path's keys: {message}; give --frames"))
        };
        let frames = match &args.frames {
            Some(frames) => frames.clone(),
            None => path_frames(args.camera.as_deref())?,
        };
        let validation_frames = match (&args.validation_frames, &args.validation_camera) {
            (Some(frames), _) => frames.clone(),
            (None, Some(camera)) => {
                let path = path_frames(Some(camera))?;
                path.start..path.end.min(path.start + VALIDATION_FRAMES)
            }
            (None, None) => {
                let held_out = VALIDATION_FRAMES.min(frames.len() as u32 / 5).max(1);
                frames.end - held_out..frames.end
            }
        };
        let settings = Self {
            scene: canonical(&args.scene),
            camera: args.camera.as_deref().map(canonical),
            environment: args.environment.as_deref().map(canonical),
            frames: FrameRange(frames),
            validation_camera: args.validation_camera.as_deref().map(canonical),
            validation_frames: FrameRange(validation_frames),
            width: args.width,
            height: args.height,
            spp: args.spp,
            guides_spp: args.guides_spp,
            reference_spp: args.reference_spp,
            steps: args.steps.unwrap_or(match method {
                Method::RefineOidn => REFINEMENT_STEPS,
                Method::FineTune => FINE_TUNING_STEPS,
            }),
            ramp_up: args.ramp_up,
            method,
            // Only a refinement reads OIDN's output of accumulated frames.
            accumulation_window: if method == Method::RefineOidn { args.accumulation_window } else { 0 },
            base: args.base.as_deref().map(canonical),
            seeds: Seeds::from_first(args.seed),
        };
        settings.check()?;
        Ok(settings)
    }

    /// The same settings with every input named by its canonical path, so
    /// that a folder recorded with relative paths continues when they name
    /// the same files (from the folder it was made in).
    fn with_canonical_paths(self) -> Self {
        let optional = |path: Option<PathBuf>| path.as_deref().map(canonical);
        Self {
            scene: canonical(&self.scene),
            camera: optional(self.camera),
            environment: optional(self.environment),
            validation_camera: optional(self.validation_camera),
            base: optional(self.base),
            ..self
        }
    }

    /// The base model's folder: --base, or where the built-in one is written.
    fn base(&self, layout: &Layout) -> PathBuf {
        self.base.clone().unwrap_or_else(|| layout.shipped_base())
    }

    fn check(&self) -> Result<()> {
        let (frames, validation) = (&self.frames.0, &self.validation_frames.0);
        if self.validation_camera.is_none() && (validation.start < frames.start || validation.end > frames.end) {
            bail!("--validation-frames {} must lie inside --frames {}", self.validation_frames, self.frames);
        }
        let training = self.training_frames();
        if training.len() < BATCH_FRAMES {
            bail!(
                "--frames {} leaves {} frames to train on once the validation frames {} are held out; a batch \
                 needs {BATCH_FRAMES} consecutive frames (give a longer --frames: a camera path's last key holds \
                 still after it, and each frame's noise is its own; or --validation-camera)",
                self.frames,
                training.len(),
                self.validation_frames
            );
        }
        Ok(())
    }

    /// The frames of --frames neither trained on nor scored: those on the
    /// shorter side of validation frames held out mid-sequence.
    fn frames_left_out(&self) -> Option<Range<u32>> {
        if self.validation_camera.is_some() {
            return None;
        }
        let (frames, validation, training) = (&self.frames.0, &self.validation_frames.0, self.training_frames());
        let left_out =
            if training.start == validation.end { frames.start..validation.start } else { validation.end..frames.end };
        (!left_out.is_empty()).then_some(left_out)
    }

    /// The frames trained on: --frames less the held-out validation frames,
    /// the longer of the runs before and after them (a data set is one run of
    /// frames).
    fn training_frames(&self) -> Range<u32> {
        let (frames, validation) = (&self.frames.0, &self.validation_frames.0);
        if self.validation_camera.is_some() {
            return frames.clone();
        }
        let (before, after) = (frames.start..validation.start, validation.end..frames.end);
        if after.len() >= before.len() { after } else { before }
    }
}

/// The work a stage does, for the estimate of the time left.
#[derive(Clone, Copy)]
enum Work {
    /// Camera paths traced.
    Paths(f64),
    /// Training steps (their batch is fixed).
    Steps(f64),
    /// Pixels run through the network.
    Pixels(f64),
    Nothing,
}

/// Which part of the run a stage belongs to, for the summary's split of the time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
enum Part {
    Renders,
    DataSets,
    Oidn,
    Accumulation,
    Training,
    Denoising,
    Scores,
}

impl Part {
    fn label(self) -> &'static str {
        match self {
            Part::Renders => "renders",
            Part::DataSets => "data sets",
            Part::Oidn => "OIDN",
            Part::Accumulation => "accumulation",
            Part::Training => "training",
            Part::Denoising => "denoising",
            Part::Scores => "scores",
        }
    }
}

/// The seconds each stage took when it last ran, by its target relative to
/// the folder (`stage-seconds.json`): a resumed run keeps the earlier ones.
#[derive(Debug, Default, Serialize, Deserialize)]
struct StageSeconds(std::collections::BTreeMap<String, (Part, f64)>);

impl StageSeconds {
    fn path(layout: &Layout) -> PathBuf {
        layout.root.join("stage-seconds.json")
    }

    /// What was recorded; nothing where the file is missing or unreadable
    /// (it only feeds the summary's time line).
    fn read(layout: &Layout) -> Self {
        files::read_text_if_exists(&Self::path(layout))
            .ok()
            .flatten()
            .and_then(|text| serde_json::from_str(&text).ok())
            .unwrap_or_default()
    }

    /// Seconds per part, in the order of the run.
    fn by_part(&self) -> std::collections::BTreeMap<Part, f64> {
        let mut parts = std::collections::BTreeMap::new();
        for &(part, seconds) in self.0.values() {
            *parts.entry(part).or_insert(0.0) += seconds;
        }
        parts
    }
}

/// Seconds per unit of work, as measured on 2 cores (README, "Figures"),
/// until a stage of the kind has run here.
struct Rates {
    per_path: f64,
    per_step: f64,
    per_pixel: f64,
}

impl Rates {
    fn seconds(&self, work: Work) -> f64 {
        match work {
            Work::Paths(n) => n * self.per_path,
            Work::Steps(n) => n * self.per_step,
            Work::Pixels(n) => n * self.per_pixel,
            Work::Nothing => 0.0,
        }
    }

    fn measured(&mut self, work: Work, seconds: f64) {
        match work {
            Work::Paths(n) if n > 0.0 => self.per_path = seconds / n,
            Work::Steps(n) if n > 0.0 => self.per_step = seconds / n,
            Work::Pixels(n) if n > 0.0 => self.per_pixel = seconds / n,
            _ => {}
        }
    }
}

/// A stage of a specialisation: a step, with what it is part of and how much
/// work it is, for the estimate of the time left and the summary's split.
struct Stage {
    step: Step,
    part: Part,
    work: Work,
}

/// The folders and files of a specialisation.
struct Layout {
    root: PathBuf,
}

impl Layout {
    fn frames(&self, render: &str) -> PathBuf {
        self.root.join("frames").join(render)
    }
    fn data(&self, name: &str) -> PathBuf {
        self.root.join("data").join(name)
    }
    fn manifest(&self, name: &str) -> PathBuf {
        self.data(name).join(dataset::MANIFEST)
    }
    fn eval(&self, name: &str) -> PathBuf {
        self.root.join("eval").join(format!("{name}.json"))
    }
    fn model(&self) -> PathBuf {
        self.root.join("model")
    }
    fn denoised(&self) -> PathBuf {
        self.root.join("denoised")
    }
    fn settings(&self) -> PathBuf {
        self.root.join("specialize.toml")
    }
    fn training_config(&self) -> PathBuf {
        self.root.join("train.toml")
    }
    /// Where the base model built into sppkit is written when no --base is given.
    fn shipped_base(&self) -> PathBuf {
        self.root.join("base-model")
    }
    /// The data set `name` with OIDN's output of its frames.
    fn prefiltered(&self, name: &str) -> PathBuf {
        self.data(&prefiltered_name(name))
    }
}

fn prefiltered_name(name: &str) -> String {
    format!("{name}-oidn")
}

fn accumulated_name(name: &str) -> String {
    format!("{name}-accumulated")
}

/// The data set a refinement reads for the noisy data set `name`: OIDN's
/// output of its frames, accumulated first where the settings say so.
fn refined_name(settings: &Settings, name: &str) -> String {
    match settings.accumulation_window {
        0 => prefiltered_name(name),
        _ => prefiltered_name(&accumulated_name(name)),
    }
}

/// What an evaluation scores on the validation frames.
enum Candidate {
    /// The noisy input itself.
    Input,
    Model(PathBuf),
    /// OIDN's outputs: a data set of [`oidn::prefilter_dataset`]'s.
    Prefiltered(PathBuf),
}

/// What a finished specialisation says.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// The scores as markdown (also in `OUT/summary.md`).
    pub summary: String,
    pub verdict: Verdict,
    pub summary_path: PathBuf,
}

/// Specialises as `options` say, continuing a folder made with the same
/// options, and scores the result.
pub fn run(options: &Options, progress: &dyn Progress) -> Result<Outcome> {
    let oidn = crate::oidn_library::find()?;
    let settings = Settings::resolve(options, oidn.is_ok())?;
    let layout = Layout { root: options.out.clone() };
    progress.say(&match (&oidn, settings.method) {
        (Ok(oidn), Method::RefineOidn) => format!(
            "denoising with a network that refines OIDN {}'s output ({}), trained on this scene's noisy renders",
            oidn.version(),
            oidn.path().display()
        ),
        (Ok(oidn), Method::FineTune) => format!(
            "fine-tuning sppkit's base network; OIDN {} ({}) is scored beside it",
            oidn.version(),
            oidn.path().display()
        ),
        (Err(why), _) => format!(
            "OIDN {why}: fine-tuning sppkit's base network, scoring sppkit's models only ({})",
            crate::oidn_library::HOW_TO_INSTALL
        ),
    });
    check_inputs(&settings, &options.device)?;
    if let Some(left_out) = settings.frames_left_out() {
        progress.say(&format!(
            "warning: --validation-frames {} lie inside --frames {}, and a data set is one run of frames, so \
             frames {} are neither trained on nor scored; hold out the last frames, or give --validation-camera",
            settings.validation_frames,
            settings.frames,
            FrameRange(left_out)
        ));
    }
    record_settings(&layout, &settings)?;
    // Written once the folder is known to be this command's.
    let base_folder = settings.base(&layout);
    if settings.base.is_none() {
        crate::shipped_base::write_into(&base_folder)?;
    }
    let base = denoise::ModelDir::new(&base_folder);
    let base_config = base
        .read_config()?
        .with_context(|| format!("{}: no base model there (pass --base MODEL_FOLDER)", base_folder.display()))?;
    let base_latest = base.latest()?.with_context(|| format!("{}: has no finished epoch", base_folder.display()))?;
    let config = training_config(&settings, &layout, &base_config);
    refuse_changed_training_config(&layout.training_config(), &config)?;
    stage::write_if_changed(&layout.training_config(), &toml::to_string(&config)?)?;

    let plan = Plan {
        settings: &settings,
        layout: &layout,
        scene_files: stage::scene_files(&settings.scene)?,
        oidn: oidn.as_ref().ok().map(|oidn| oidn.version().to_string()),
        device: options.device.clone(),
    };
    let stages = plan.stages(&config, &base_folder, base_latest);
    run_stages(stages, &layout, progress)?;
    let (summary, verdict) = summary(&settings, &layout)?;
    let summary_path = layout.root.join("summary.md");
    files::write(&summary_path, &summary)?;
    Ok(Outcome { summary, verdict, summary_path })
}

/// What the stages are built from.
struct Plan<'a> {
    settings: &'a Settings,
    layout: &'a Layout,
    scene_files: Vec<PathBuf>,
    /// OIDN's version, where it was found.
    oidn: Option<String>,
    device: String,
}

impl Plan<'_> {
    /// Every stage, in the order they run.
    fn stages(&self, config: &denoise::TrainConfig, base: &Path, base_epoch: u32) -> Vec<Stage> {
        let mut stages = self.renders();
        let sequence = self.datasets(&mut stages);
        self.oidn_outputs(&mut stages, sequence);
        stages.push(self.training(config, base, base_epoch));
        stages.push(self.denoising(sequence));
        self.scores(&mut stages, base);
        stages
    }

    fn pixels(&self) -> f64 {
        f64::from(self.settings.width) * f64::from(self.settings.height)
    }

    fn refines(&self) -> bool {
        self.settings.method == Method::RefineOidn
    }

    /// What the specialised model reads: the noisy data set `name`, or its
    /// OIDN copy (of its frames accumulated, where they are).
    fn model_input(&self, name: &str) -> String {
        if self.refines() { refined_name(self.settings, name) } else { name.to_string() }
    }

    fn render(&self, name: &str, camera: &Option<PathBuf>, frames: &FrameRange, spp: u32, seed: u64) -> Stage {
        self.render_of(name, camera, frames, spp, seed, false)
    }

    fn render_of(
        &self,
        name: &str,
        camera: &Option<PathBuf>,
        frames: &FrameRange,
        spp: u32,
        seed: u64,
        aovs_only: bool,
    ) -> Stage {
        let settings = self.settings;
        let dir = self.layout.frames(name);
        let render = commands::Render {
            camera: camera.clone(),
            aovs_only,
            environment: settings.environment.clone(),
            max_bounces: MAX_BOUNCES,
            existing: render::ExistingFrames::Update,
            ..commands::Render::new(
                &settings.scene,
                (settings.width, settings.height),
                spp,
                seed,
                frames.0.clone(),
                &dir,
            )
        };
        let mut inputs = self.scene_files.clone();
        inputs.extend(camera.iter().chain(&settings.environment).cloned());
        inputs.push(self.layout.settings());
        Stage {
            part: Part::Renders,
            // A guides render traces one ray a sample: 5.5 times as many samples
            // a second as full paths on the courtyard.
            work: Work::Paths(
                self.pixels() * f64::from(spp) * frames.0.len() as f64 / if aovs_only { 5.0 } else { 1.0 },
            ),
            step: Step {
                name: format!(
                    "render {name} (frames {frames}, {spp} spp, seed {seed}{})",
                    if aovs_only { ", albedo and normal only" } else { "" }
                ),
                target: complete(&dir),
                inputs,
                actions: vec![
                    Action::Sppkit(Command::Render(render)),
                    Action::Sppkit(Command::MarkComplete(commands::MarkComplete { folder: dir })),
                ],
                frames: None,
            },
        }
    }

    /// The noisy copies and the guides of the sequence, then of the
    /// validation frames (renders of their own path, or the held-out frames
    /// of the sequence's), and the reference where one is asked for.
    fn renders(&self) -> Vec<Stage> {
        let settings = self.settings;
        let (seeds, camera, frames) = (&settings.seeds, &settings.camera, &settings.frames);
        let mut stages = vec![
            self.render("noisy-a", camera, frames, settings.spp, seeds.noisy_a),
            self.render("noisy-b", camera, frames, settings.spp, seeds.noisy_b),
            self.render_of("guides", camera, frames, settings.guides_spp, seeds.guides, true),
        ];
        if let Some(validation_camera) = &settings.validation_camera {
            let (camera, frames) = (Some(validation_camera.clone()), &settings.validation_frames);
            stages.push(self.render("validation-a", &camera, frames, settings.spp, seeds.validation_a));
            stages.push(self.render("validation-b", &camera, frames, settings.spp, seeds.validation_b));
            let guides_seed = seeds.validation_guides;
            stages.push(self.render_of("validation-guides", &camera, frames, settings.guides_spp, guides_seed, true));
        }
        if let Some(spp) = settings.reference_spp {
            let camera = settings.validation_camera.clone().or(settings.camera.clone());
            stages.push(self.render("reference", &camera, &settings.validation_frames, spp, seeds.reference));
        }
        stages
    }

    fn dataset(&self, name: &str, render: &str, range: &FrameRange, guides: &str) -> Stage {
        let (frames, guides) = (self.layout.frames(render), self.layout.frames(guides));
        let build = commands::DatasetBuild {
            frame_range: Some(range.0.clone()),
            guides: Some(guides.clone()),
            ..commands::DatasetBuild::new(&frames, &self.layout.data(name))
        };
        Stage {
            part: Part::DataSets,
            work: Work::Nothing,
            step: Step {
                name: format!("data set {name} (frames {range} of {render})"),
                target: self.layout.manifest(name),
                inputs: vec![complete(&frames), complete(&guides)],
                actions: vec![Action::Sppkit(Command::DatasetBuild(build))],
                frames: None,
            },
        }
    }

    /// The training pairs, the sequence to denoise and the validation
    /// copies; returns the sequence's data set.
    fn datasets(&self, stages: &mut Vec<Stage>) -> &'static str {
        let settings = self.settings;
        let training_frames = FrameRange(settings.training_frames());
        stages.push(self.dataset("train-a", "noisy-a", &training_frames, "guides"));
        stages.push(self.dataset("train-b", "noisy-b", &training_frames, "guides"));
        // The whole sequence, for denoising: the training copy itself where no
        // frames are held out of it (at 1024x1024, 12 GB per 1000 frames not
        // written twice).
        let sequence = if training_frames == settings.frames {
            "train-a"
        } else {
            stages.push(self.dataset("sequence", "noisy-a", &settings.frames, "guides"));
            "sequence"
        };
        let (validation_a, validation_b, guides) = match &settings.validation_camera {
            Some(_) => ("validation-a", "validation-b", "validation-guides"),
            None => ("noisy-a", "noisy-b", "guides"),
        };
        let validation_frames = &settings.validation_frames;
        stages.push(self.dataset("validation-a", validation_a, validation_frames, guides));
        stages.push(self.dataset("validation-b", validation_b, validation_frames, guides));
        if settings.reference_spp.is_some() {
            stages.push(self.dataset("reference", "reference", validation_frames, "reference"));
        }
        sequence
    }

    /// OIDN's output of the frames the models see: of the validation frames
    /// to score it, and of the training frames and the sequence to refine it
    /// (of those frames accumulated along the camera's motion first, where
    /// the settings say so).
    fn oidn_outputs(&self, stages: &mut Vec<Stage>, sequence: &str) {
        let Some(version) = &self.oidn else { return };
        stages.push(self.prefilter("validation-a", version));
        if !self.refines() {
            return;
        }
        let mut names = vec!["train-a"];
        if sequence != "train-a" {
            names.push(sequence);
        }
        if self.settings.accumulation_window == 0 {
            stages.extend(names.into_iter().map(|name| self.prefilter(name, version)));
            return;
        }
        names.push("validation-a");
        for name in names {
            stages.push(self.accumulation(name));
            stages.push(self.prefilter(&accumulated_name(name), version));
        }
    }

    /// OIDN `version`'s output of the data set `name`.
    fn prefilter(&self, name: &str, version: &str) -> Stage {
        let prefilter = commands::Prefilter { input: self.layout.data(name), out: self.layout.prefiltered(name) };
        Stage {
            part: Part::Oidn,
            work: Work::Nothing,
            step: Step {
                name: format!("denoise data set {name} with OIDN {version}"),
                target: self.layout.manifest(&prefiltered_name(name)),
                inputs: vec![self.layout.manifest(name)],
                actions: vec![Action::Sppkit(Command::Prefilter(prefilter))],
                frames: None,
            },
        }
    }

    /// The data set `name` accumulated along the camera path it was rendered on.
    fn accumulation(&self, name: &str) -> Stage {
        let settings = self.settings;
        let camera = match name {
            "validation-a" => settings.validation_camera.clone().or(settings.camera.clone()),
            _ => settings.camera.clone(),
        };
        let accumulate = commands::Accumulate {
            input: self.layout.data(name),
            scene: settings.scene.clone(),
            camera,
            environment: settings.environment.clone(),
            settings: temporal::Settings { window: settings.accumulation_window, ..Default::default() },
            out: self.layout.data(&accumulated_name(name)),
        };
        Stage {
            part: Part::Accumulation,
            work: Work::Nothing,
            step: Step {
                name: format!("accumulate data set {name} over {} frames either side", settings.accumulation_window),
                target: self.layout.manifest(&accumulated_name(name)),
                inputs: vec![self.layout.manifest(name)],
                actions: vec![Action::Sppkit(Command::Accumulate(accumulate))],
                frames: None,
            },
        }
    }

    /// The specialised model; a finished model retrained (its data changed)
    /// starts afresh.
    fn training(&self, config: &denoise::TrainConfig, base: &Path, base_epoch: u32) -> Stage {
        let (layout, model) = (self.layout, self.layout.model());
        let mut inputs =
            vec![layout.training_config(), layout.manifest(&self.model_input("train-a")), layout.manifest("train-b")];
        if !self.refines() {
            inputs.push(base.join("latest"));
        }
        if let Some(validation) = &config.validation {
            inputs.extend([validation.input.join(dataset::MANIFEST), validation.target.join(dataset::MANIFEST)]);
        }
        let train = commands::Train {
            config: layout.training_config(),
            out: model.clone(),
            device: self.device.clone(),
            restart_if_changed: true,
        };
        let (epochs, steps) = (config.epochs, config.batches_per_epoch);
        Stage {
            part: Part::Training,
            work: Work::Steps(f64::from(epochs * steps)),
            step: Step {
                name: if self.refines() {
                    format!("train {} to refine OIDN's output ({epochs} epochs of {steps} steps)", model.display())
                } else {
                    format!(
                        "fine-tune {} ({epochs} epochs of {steps} steps from {}, epoch {base_epoch})",
                        model.display(),
                        base.display()
                    )
                },
                target: complete(&model),
                inputs,
                actions: vec![
                    Action::RestartIfDone,
                    Action::Sppkit(Command::Train(train)),
                    Action::Sppkit(Command::MarkComplete(commands::MarkComplete { folder: model })),
                ],
                frames: None,
            },
        }
    }

    fn denoising(&self, sequence: &str) -> Stage {
        let (layout, denoised) = (self.layout, self.layout.denoised());
        let input = self.model_input(sequence);
        let denoise = commands::Denoise {
            model: layout.model(),
            input: layout.data(&input),
            out: denoised.clone(),
            device: self.device.clone(),
        };
        Stage {
            part: Part::Denoising,
            work: Work::Pixels(self.pixels() * self.settings.frames.0.len() as f64),
            step: Step {
                name: format!("denoise frames {} into {}", self.settings.frames, denoised.display()),
                target: complete(&denoised),
                inputs: vec![complete(&layout.model()), layout.manifest(&input)],
                actions: vec![
                    Action::Sppkit(Command::Denoise(denoise)),
                    Action::Sppkit(Command::MarkComplete(commands::MarkComplete { folder: denoised })),
                ],
                frames: None,
            },
        }
    }

    fn evaluation(&self, name: &str, candidate: &Candidate, target: &str, noisy_target: bool) -> Stage {
        let layout = self.layout;
        let mut input = layout.data("validation-a");
        let mut inputs = vec![layout.manifest(target)];
        let scored = match candidate {
            Candidate::Input => commands::Scored::Input,
            Candidate::Model(dir) if dir == &layout.model() => {
                input = layout.data(&self.model_input("validation-a"));
                inputs.push(complete(dir));
                commands::Scored::Model { dir: dir.clone(), frames_out: None }
            }
            Candidate::Model(dir) => {
                inputs.push(dir.join("latest"));
                commands::Scored::Model { dir: dir.clone(), frames_out: None }
            }
            Candidate::Prefiltered(data) => {
                inputs.push(data.join(dataset::MANIFEST));
                commands::Scored::Outputs(data.join(dataset::PREFILTERED_ARRAY))
            }
        };
        inputs.push(input.join(dataset::MANIFEST));
        let work = match scored {
            commands::Scored::Model { .. } => {
                Work::Pixels(self.pixels() * self.settings.validation_frames.0.len() as f64)
            }
            _ => Work::Nothing,
        };
        let evaluate = commands::Evaluate {
            scored,
            input,
            target: layout.data(target),
            noisy_target,
            out: layout.eval(name),
            device: self.device.clone(),
        };
        Stage {
            part: Part::Scores,
            work,
            step: Step {
                name: format!("score {name}"),
                target: layout.eval(name),
                inputs,
                actions: vec![Action::Sppkit(Command::Evaluate(evaluate))],
                frames: None,
            },
        }
    }

    /// The input, the base (when fine-tuning), the specialised model and
    /// OIDN (where found), each against the second noisy copy, and against
    /// the reference where there is one.
    fn scores(&self, stages: &mut Vec<Stage>, base: &Path) {
        let mut candidates = vec![("input", Candidate::Input)];
        if !self.refines() {
            candidates.push(("base", Candidate::Model(base.to_path_buf())));
        }
        candidates.push(("specialized", Candidate::Model(self.layout.model())));
        if self.oidn.is_some() {
            candidates.push(("oidn", Candidate::Prefiltered(self.layout.prefiltered("validation-a"))));
            if self.refines() && self.settings.accumulation_window > 0 {
                let accumulated = self.layout.prefiltered(&accumulated_name("validation-a"));
                candidates.push(("oidn-accumulated", Candidate::Prefiltered(accumulated)));
            }
        }
        for (name, candidate) in &candidates {
            stages.push(self.evaluation(&format!("{name}-noisy-target"), candidate, "validation-b", true));
            if self.settings.reference_spp.is_some() {
                stages.push(self.evaluation(&format!("{name}-reference"), candidate, "reference", false));
                // The same error as the noisy-target one, against the
                // reference: what the estimate estimates.
                stages.push(self.evaluation(&format!("{name}-reference-linear"), candidate, "reference", true));
            }
        }
    }
}

/// Every input a stage will read, checked before anything is written: the
/// scene with its light, the camera paths, the base model and the device.
fn check_inputs(settings: &Settings, device: &str) -> Result<()> {
    let mut scene = scene::Scene::load(&settings.scene).context("cannot load the scene")?;
    if let Some(environment) = &settings.environment {
        scene.set_environment_file(environment).context("cannot load --environment")?;
    }
    for camera in [&settings.camera, &settings.validation_camera].into_iter().flatten() {
        scene::CameraPath::load(camera).with_context(|| format!("cannot load the camera path {}", camera.display()))?;
    }
    if let Some(base) = &settings.base {
        denoise::ModelDir::new(base)
            .read_config()?
            .with_context(|| format!("{}: no base model there (pass --base MODEL_FOLDER)", base.display()))?;
    }
    denoise::device(device).map_err(|message| anyhow::anyhow!("--device: {message}"))?;
    Ok(())
}

/// A train.toml that differs from what the settings give (edited by hand, or
/// naming the data sets by another path after the folder moved) is refused,
/// naming what differs: retraining over it would replace the model without
/// a word.
fn refuse_changed_training_config(path: &Path, config: &denoise::TrainConfig) -> Result<()> {
    let Some(text) = files::read_text_if_exists(path)? else { return Ok(()) };
    let saved: denoise::TrainConfig =
        toml::from_str(&text).with_context(|| format!("{}: not a training configuration", path.display()))?;
    if saved == *config {
        return Ok(());
    }
    bail!(
        "{}: differs from the training configuration this folder's specialize.toml gives, so its model would \
         be retrained; restore it (or move the folder back), or delete it and the model folder to retrain. \
         What differs:\n{}",
        path.display(),
        denoise::config::differences(&saved, config).join("\n")
    )
}

fn record_settings(layout: &Layout, settings: &Settings) -> Result<()> {
    if layout.root.exists() && !layout.root.is_dir() {
        bail!("{}: --out is a file, not a folder", layout.root.display());
    }
    let path = layout.settings();
    let text = toml::to_string(settings).context("serialising the settings")?;
    if let Some(saved) = files::read_text_if_exists(&path)? {
        // Compared as settings, not text, so that a folder made before a
        // setting was added (and so recorded without it) still continues.
        let recorded = toml::from_str::<Settings>(&saved)
            .with_context(|| format!("{}: not a specialize.toml", path.display()))?
            .with_canonical_paths();
        if &recorded != settings {
            bail!(
                "{}: this folder was specialised with other settings; use another --out, or delete it \
                 to start over. What differs:\n{}",
                path.display(),
                denoise::config::differences(&recorded, settings).join("\n")
            );
        }
        return Ok(());
    }
    // A user's own folder is never written into.
    let entries = std::fs::read_dir(&layout.root).map(|mut entries| entries.next().is_some());
    if entries.unwrap_or(false) {
        bail!(
            "{}: exists, is not empty and was not made by `sppkit specialize` (it has no specialize.toml); \
             choose another --out",
            layout.root.display()
        );
    }
    std::fs::create_dir_all(&layout.root).with_context(|| format!("cannot create {}", layout.root.display()))?;
    Ok(files::write(&path, text)?)
}

/// The training run of `settings.method`: a refinement of OIDN's output
/// trained from zero ([`refinement_config`]), or the study's fine-tuning of
/// the base ([`fine_tuning_config`]).
fn training_config(settings: &Settings, layout: &Layout, base: &denoise::TrainConfig) -> denoise::TrainConfig {
    match settings.method {
        Method::RefineOidn => refinement_config(settings, layout, base),
        Method::FineTune => fine_tuning_config(settings, layout, base),
    }
}

/// The study's fine-tuning of its "LHDR 4000 spp + 1 spp target" model:
/// L_HDR, ramped up over the first epoch (the peak rate from the first step with --no-ramp-up)
/// then its decay on the study's clock compressed to this run's epochs,
/// noisy targets.
fn fine_tuning_config(settings: &Settings, layout: &Layout, base: &denoise::TrainConfig) -> denoise::TrainConfig {
    let batches_per_epoch = STEPS_PER_EPOCH.min(settings.steps);
    let epochs = settings.steps.div_ceil(batches_per_epoch);
    denoise::TrainConfig {
        seed: settings.seeds.training,
        loss: denoise::Loss::Hdr,
        epochs,
        batches_per_epoch,
        init_from: Some(settings.base(layout)),
        schedule: denoise::schedule::Schedule {
            learning_rate: LEARNING_RATE,
            ramp_up: settings.ramp_up,
            ramp_up_epochs: denoise::schedule::STUDY_RAMP_UP_EPOCHS * f64::from(epochs) / 300.0,
            decay: denoise::schedule::Decay::InverseSquareRoot,
        },
        network: base.network.clone(),
        batch: dataset::batches::BatchShape {
            crop: CROP,
            frames: BATCH_FRAMES,
            size: BATCH_SIZE,
            ..Default::default()
        },
        // Curves need a clean reference; the noisy-target scores come after.
        validation: settings.reference_spp.map(|_| denoise::config::ValidationConfig {
            input: layout.data("validation-a"),
            target: layout.data("reference"),
            frames: None,
        }),
        pairs: vec![denoise::config::PairConfig {
            input: layout.data("train-a"),
            target: layout.data("train-b"),
            target_kind: dataset::TargetKind::Noisy,
        }],
    }
}

/// A network of the base's shape, narrower, that refines OIDN's output, from
/// an output layer of zeros (OIDN's output as it is) on L_HDR against the
/// second noisy copy, its rate falling from the peak to zero on a half cosine
/// over the run.
fn refinement_config(settings: &Settings, layout: &Layout, base: &denoise::TrainConfig) -> denoise::TrainConfig {
    let fine_tuning = fine_tuning_config(settings, layout, base);
    denoise::TrainConfig {
        init_from: None,
        schedule: denoise::schedule::Schedule {
            learning_rate: REFINEMENT_LEARNING_RATE,
            decay: denoise::schedule::Decay::Cosine { epochs: f64::from(fine_tuning.epochs) },
            ..fine_tuning.schedule
        },
        network: denoise::NetworkConfig {
            features: denoise::Features::PrefilteredColorNormalAlbedo,
            output_init: denoise::OutputInit::Zero,
            encoder_widths: REFINEMENT_WIDTHS.to_vec(),
            bottleneck_width: REFINEMENT_WIDTHS[REFINEMENT_WIDTHS.len() - 1],
            ..base.network.clone()
        },
        validation: fine_tuning.validation.map(|validation| denoise::config::ValidationConfig {
            input: layout.data(&refined_name(settings, "validation-a")),
            ..validation
        }),
        pairs: vec![denoise::config::PairConfig {
            input: layout.data(&refined_name(settings, "train-a")),
            target: layout.data("train-b"),
            target_kind: dataset::TargetKind::Noisy,
        }],
        ..fine_tuning
    }
}

/// Runs the stages not done, in order, saying before each how far along the
/// whole run is and about how long the rest will take.
fn run_stages(stages: Vec<Stage>, layout: &Layout, progress: &dyn Progress) -> Result<()> {
    let mut times = StageSeconds::read(layout);
    let steps: Vec<Step> = stages.iter().map(|stage| stage.step.clone()).collect();
    let done = stage::done_on_disk(&steps);
    // Measured on 2 cores: the renderer's paths/s on the shipped scenes, a
    // fine-tuning step of the batch above (the study profile's epochs of 15
    // steps take 11-18 s with validation), and inference at 128x128.
    let mut rates = Rates { per_path: 1.0 / 2.0e6, per_step: 0.8, per_pixel: 8e-6 };
    let started = Instant::now();
    let count = stages.len();
    let mut left: Vec<Work> = stages.iter().zip(&done).map(|(s, &d)| if d { Work::Nothing } else { s.work }).collect();
    for (index, (stage, is_done)) in stages.into_iter().zip(done).enumerate() {
        let (number, step) = (index + 1, &stage.step);
        if is_done {
            progress.detail(&format!("[{number}/{count}] {}: done", step.name));
            continue;
        }
        if step.target.exists() && !stage::intact(&step.target) {
            progress.say(&format!(
                "[{number}/{count}] {}: marked done, but its files are not all there; running it again",
                step.name
            ));
        }
        let remaining: f64 = left.iter().map(|&w| rates.seconds(w)).sum();
        progress.say(&format!(
            "[{number}/{count}] {} ({} elapsed, about {} left in all)",
            step.name,
            clock(started.elapsed().as_secs_f64()),
            clock(remaining)
        ));
        let stage_started = Instant::now();
        stage::run_step(step, progress).with_context(|| format!("stage {number} ({})", step.name))?;
        let seconds = stage_started.elapsed().as_secs_f64();
        rates.measured(stage.work, seconds);
        left[index] = Work::Nothing;
        let key = step.target.strip_prefix(&layout.root).unwrap_or(&step.target).display().to_string();
        times.0.insert(key, (stage.part, seconds));
        files::write(&StageSeconds::path(layout), serde_json::to_string_pretty(&times)? + "\n")?;
    }
    progress.say(&format!("all {count} stages done ({} this run)", clock(started.elapsed().as_secs_f64())));
    Ok(())
}

fn clock(seconds: f64) -> String {
    let seconds = seconds.round() as u64;
    if seconds >= 3600 {
        format!("{}h{:02}m", seconds / 3600, seconds / 60 % 60)
    } else {
        format!("{}m{:02}s", seconds / 60, seconds % 60)
    }
}

/// Whether the specialised model improves on its noisy input, by the
/// noisy-target errors of the held-out frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    Improves,
    /// Lower, but by less than the frames' spread resolves.
    Level,
    Worse,
}

/// The scores of the input, the base and the specialised model (and OIDN's,
/// where it ran), as markdown, and the verdict on the specialised model.
fn summary(settings: &Settings, layout: &Layout) -> Result<(String, Verdict)> {
    use std::fmt::Write as _;
    let mut text = String::new();
    writeln!(text, "# sppkit specialize: {}\n", settings.scene.display())?;
    let source = match &settings.validation_camera {
        Some(camera) => format!("frames {} of {}", settings.validation_frames, camera.display()),
        None => format!("frames {}, held out of training", settings.validation_frames),
    };
    writeln!(
        text,
        "Scored on {source}, {}x{} at {} spp. Noisy-target error: the mean squared error in linear radiance \
         against a second noisy copy (seed {}) of the frames the model denoised (seed {}). It equals the error \
         against the unknown clean image plus that copy's noise variance, which is the same for every model: it \
         ranks models without a clean render, and the estimate subtracts the variance measured from the two \
         copies. It does not measure what a tonemapped metric sees (PSNR, SSIM), nor temporal stability.\n",
        settings.width,
        settings.height,
        settings.spp,
        if settings.validation_camera.is_some() { settings.seeds.validation_b } else { settings.seeds.noisy_b },
        if settings.validation_camera.is_some() { settings.seeds.validation_a } else { settings.seeds.noisy_a },
    )?;
    let with_reference = settings.reference_spp.is_some();
    write!(text, "| | noisy-target error | estimated clean error |")?;
    if with_reference {
        write!(text, " PSNR | SSIM (global) | tPSNR | MSE vs reference (linear) |")?;
    }
    writeln!(text)?;
    writeln!(text, "|---|---:|---:|{}", if with_reference { "---:|---:|---:|---:|" } else { "" })?;
    let mut rows = vec![("input", "No denoising (noisy input)".to_string())];
    match settings.method {
        Method::FineTune => {
            rows.push(("base", "Base model".to_string()));
            rows.push(("specialized", "Specialised model (the base fine-tuned)".to_string()));
        }
        Method::RefineOidn => rows.push(("specialized", "Specialised model (refining OIDN)".to_string())),
    }
    let oidn = oidn::DenoisedSequence::read(&layout.prefiltered("validation-a")).ok();
    if let Some(record) = &oidn {
        rows.push(("oidn", format!("{} ({}, albedo + normal)", record.denoiser, record.quality)));
    }
    let accumulated_oidn = oidn::DenoisedSequence::read(&layout.prefiltered(&accumulated_name("validation-a"))).ok();
    if let Some(record) = &accumulated_oidn {
        rows.push((
            "oidn-accumulated",
            format!(
                "{} on the frames accumulated over {} either side, the refinement's start",
                record.denoiser, settings.accumulation_window
            ),
        ));
    }
    let noisy_target = |name: &str| eval::NoisyTargetEvaluation::read(&layout.eval(&format!("{name}-noisy-target")));
    // Every row is scored against the same noisy copy, whose variance the
    // noisy input's scoring measures (a model reading accumulated frames
    // cannot: its input is no longer a copy like the target).
    let target_variance = noisy_target("input")?.target_variance;
    for (name, label) in &rows {
        let noisy = noisy_target(name)?;
        // The estimate subtracts a variance measured from the same noise: a
        // value below zero says the model's error is below what two copies
        // can resolve, not that an error is negative.
        let estimate = target_variance
            .map(|variance| noisy.error - variance)
            .map_or("–".into(), |e| if e > 0.0 { format!("{e:.6}") } else { "below what the copies resolve".into() });
        write!(text, "| {label} | {:.6} | {estimate} |", noisy.error)?;
        if with_reference {
            let path = layout.eval(&format!("{name}-reference"));
            let reference = eval::Evaluation::read(&path)?;
            let linear = eval::NoisyTargetEvaluation::read(&layout.eval(&format!("{name}-reference-linear")))?;
            let tpsnr = reference.tpsnr.map_or("–".into(), |t| format!("{t:.2}"));
            write!(
                text,
                " {:.2} | {:.4} | {tpsnr} | {:.6} |",
                reference.mean.psnr, reference.mean.ssim_global, linear.error
            )?;
        }
        writeln!(text)?;
    }
    let specialized = noisy_target("specialized")?;
    let mut verdict = Verdict::Improves;
    writeln!(text)?;
    // `theirs`: whose error it is compared with, as the sentence names it.
    let mut compare = |other: &str, theirs: &str| -> Result<()> {
        let Some(difference) = specialized.lower_than(&noisy_target(other)?) else {
            return Ok(());
        };
        let outcome = if difference.clearly_lower() {
            Verdict::Improves
        } else if difference.not_lower() {
            Verdict::Worse
        } else {
            Verdict::Level
        };
        if other == "input" {
            verdict = outcome;
        }
        let by = |value: f64| match difference.uncertainty {
            Some(u) => format!("{value:.6} ± {u:.6} (the mean of the frames' differences, ± twice its standard error)"),
            None => format!("{value:.6} (one frame: no uncertainty)"),
        };
        let sentence = match outcome {
            Verdict::Improves => format!("is lower than {theirs} by {}.", by(difference.lower_by)),
            Verdict::Level => {
                format!("is lower than {theirs} by {}, within that uncertainty.", by(difference.lower_by))
            }
            Verdict::Worse => format!("is not lower than {theirs}: higher by {}.", by(-difference.lower_by)),
        };
        writeln!(text, "- The specialised model's noisy-target error {sentence}")?;
        if other == "oidn" && outcome == Verdict::Worse {
            writeln!(
                text,
                "  By this error (linear radiance, which tonemapped scores such as PSNR weigh otherwise), OIDN alone \
                 does at least as well on these frames."
            )?;
        }
        Ok(())
    };
    compare("input", "the noisy input's")?;
    if oidn.is_some() {
        compare("oidn", "OIDN's")?;
    }
    if accumulated_oidn.is_some() {
        compare("oidn-accumulated", "that of OIDN on the accumulated frames")?;
    }
    if verdict == Verdict::Worse {
        writeln!(
            text,
            "\n**The specialised model does not improve on its noisy input on these frames.** Its denoised \
             sequence is written, but it is no improvement; use the noisy frames, or another denoiser."
        )?;
    }
    let parts = StageSeconds::read(layout).by_part();
    if !parts.is_empty() {
        let total: f64 = parts.values().sum();
        let split: Vec<String> =
            parts.iter().map(|(part, &seconds)| format!("{} {}", part.label(), clock(seconds))).collect();
        writeln!(
            text,
            "\nTime: {} in all ({}), each stage as it last ran, on {} threads.",
            clock(total),
            split.join(", "),
            rayon::current_num_threads()
        )?;
    }
    writeln!(
        text,
        "\nThe denoised sequence: {}; the model: {}.",
        layout.denoised().display(),
        layout.model().display()
    )?;
    Ok((text, verdict))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(ramp_up: bool) -> Settings {
        Settings {
            scene: "scene".into(),
            camera: None,
            environment: None,
            frames: FrameRange(0..100),
            validation_camera: None,
            validation_frames: FrameRange(80..100),
            width: 128,
            height: 128,
            spp: 1,
            guides_spp: 16,
            reference_spp: None,
            steps: 450,
            ramp_up,
            method: Method::FineTune,
            accumulation_window: 0,
            base: Some("base".into()),
            seeds: Seeds::from_first(1),
        }
    }

    fn base_config() -> denoise::TrainConfig {
        denoise::TrainConfig {
            seed: 1,
            loss: denoise::Loss::Hdr,
            epochs: 300,
            batches_per_epoch: 15,
            init_from: None,
            schedule: denoise::schedule::Schedule::study(1e-3, true),
            network: Default::default(),
            batch: Default::default(),
            validation: None,
            pairs: Vec::new(),
        }
    }

    #[test]
    fn validation_frames_held_out_mid_sequence_leave_the_shorter_side_out() {
        let held_out = |frames: Range<u32>, validation: Range<u32>| Settings {
            frames: FrameRange(frames),
            validation_frames: FrameRange(validation),
            ..settings(true)
        };
        let middle = held_out(0..100, 30..40);
        assert_eq!((middle.training_frames(), middle.frames_left_out()), (40..100, Some(0..30)));
        let early = held_out(0..100, 60..70);
        assert_eq!((early.training_frames(), early.frames_left_out()), (0..60, Some(70..100)));
        let last = held_out(0..100, 80..100);
        assert_eq!((last.training_frames(), last.frames_left_out()), (0..80, None));
        let first = held_out(0..100, 0..20);
        assert_eq!((first.training_frames(), first.frames_left_out()), (20..100, None));
    }

    /// A scene named by a relative and by an absolute path is one setting.
    #[test]
    fn inputs_are_recorded_by_their_canonical_paths() {
        let scene = crate::tests::repository().join("scenes/cornell-box");
        let relative = Path::new("../../scenes/cornell-box");
        assert!(relative.is_dir(), "the tests run in the crate's folder");
        let options = |scene: &Path| Options { frames: Some(0..48), ..Options::new(scene, Path::new("out")) };
        let from_relative = Settings::resolve(&options(relative), false).unwrap();
        let from_absolute = Settings::resolve(&options(&scene), false).unwrap();
        assert_eq!(from_relative, from_absolute);
        assert_eq!(from_relative.scene, scene);
        let recorded = Settings { scene: relative.to_path_buf(), ..from_absolute.clone() };
        assert_eq!(recorded.with_canonical_paths(), from_absolute, "a folder recorded with a relative path continues");
    }

    #[test]
    fn fine_tuning_starts_at_the_peak_rate_unless_asked_to_ramp_up() {
        let layout = Layout { root: "out".into() };
        let study = fine_tuning_config(&settings(false), &layout, &base_config()).schedule;
        let ramped = fine_tuning_config(&settings(true), &layout, &base_config()).schedule;
        assert_eq!(study.learning_rate(0.0), LEARNING_RATE);
        // The ramp-up lasts the first of the 30 epochs (the study's 10 of 300),
        // from a tenth of the peak, and both then decay alike.
        assert!((ramped.learning_rate(0.0) - LEARNING_RATE / 10.0).abs() < 1e-12);
        assert!((ramped.learning_rate(1.0) - LEARNING_RATE).abs() < 1e-12);
        assert_eq!(ramped.learning_rate(5.0), study.learning_rate(4.0));
    }

    #[test]
    fn settings_recorded_before_the_ramp_up_and_method_flags_read_as_the_studys_fine_tuning() {
        let text = toml::to_string(&settings(false)).unwrap();
        let without_flags: String = text
            .lines()
            .filter(|line| !line.starts_with("ramp_up") && !line.starts_with("method"))
            .map(|line| format!("{line}\n"))
            .collect();
        assert_eq!(text.lines().count(), without_flags.lines().count() + 2);
        assert_eq!(toml::from_str::<Settings>(&without_flags).unwrap(), settings(false));
    }

    #[test]
    fn a_refinement_starts_from_oidns_output_and_its_rate_falls_to_zero_over_the_run() {
        let layout = Layout { root: "out".into() };
        let refining = Settings { method: Method::RefineOidn, reference_spp: Some(64), ..settings(false) };
        let config = training_config(&refining, &layout, &base_config());
        config.validate().unwrap();
        assert_eq!(config.init_from, None, "the base network sees other inputs");
        assert!(config.network.features.refines());
        assert_eq!(config.network.output_init, denoise::OutputInit::Zero);
        assert_eq!(config.pairs[0].input, layout.data("train-a-oidn"));
        assert_eq!(config.pairs[0].target, layout.data("train-b"), "the target is the second noisy copy");
        assert_eq!(config.validation.unwrap().input, layout.data("validation-a-oidn"));
        let steps = f64::from(config.epochs);
        assert_eq!(config.schedule.learning_rate(0.0), REFINEMENT_LEARNING_RATE);
        assert!((config.schedule.learning_rate(steps / 2.0) - REFINEMENT_LEARNING_RATE / 2.0).abs() < 1e-15);
        assert!(config.schedule.learning_rate(steps) < 1e-20);
        // The same step budget as fine-tuning.
        let fine_tuning = training_config(&settings(false), &layout, &base_config());
        assert_eq!((config.epochs, config.batches_per_epoch), (fine_tuning.epochs, fine_tuning.batches_per_epoch));
        assert_eq!(fine_tuning.init_from.as_deref(), Some(Path::new("base")));
    }

    #[test]
    fn an_accumulating_refinement_trains_validates_and_denoises_on_oidns_output_of_accumulated_frames() {
        let layout = Layout { root: "out".into() };
        let refining =
            Settings { method: Method::RefineOidn, reference_spp: Some(64), accumulation_window: 8, ..settings(false) };
        let config = training_config(&refining, &layout, &base_config());
        assert_eq!(config.pairs[0].input, layout.data("train-a-accumulated-oidn"));
        assert_eq!(config.pairs[0].target, layout.data("train-b"), "the target stays a single noisy copy");
        assert_eq!(config.validation.unwrap().input, layout.data("validation-a-accumulated-oidn"));
        let plan = Plan {
            settings: &refining,
            layout: &layout,
            oidn: Some("2.5.1".into()),
            scene_files: Vec::new(),
            device: "cpu".into(),
        };
        let mut stages = Vec::new();
        plan.oidn_outputs(&mut stages, "sequence");
        let targets: Vec<String> = stages
            .iter()
            .map(|stage| stage.step.target.parent().unwrap().file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        let expected = [
            "validation-a-oidn",
            "train-a-accumulated",
            "train-a-accumulated-oidn",
            "sequence-accumulated",
            "sequence-accumulated-oidn",
            "validation-a-accumulated",
            "validation-a-accumulated-oidn",
        ];
        assert_eq!(targets, expected, "OIDN of each frame alone stays, to score against");
        assert_eq!(plan.model_input("sequence"), "sequence-accumulated-oidn");
        let Action::Sppkit(Command::Accumulate(accumulate)) = &stages[5].step.actions[0] else {
            panic!("the validation frames' accumulation")
        };
        assert_eq!(accumulate.settings.window, 8);
        assert_eq!(accumulate.camera, refining.validation_camera.clone().or(refining.camera.clone()));
        let without = Settings { accumulation_window: 0, ..refining.clone() };
        let plan = Plan { settings: &without, ..plan };
        let mut stages = Vec::new();
        plan.oidn_outputs(&mut stages, "sequence");
        assert_eq!(stages.len(), 3, "OIDN of validation-a, train-a and the sequence");
        assert_eq!(plan.model_input("sequence"), "sequence-oidn");
    }
}
