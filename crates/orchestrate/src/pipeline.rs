//! Experiment pipelines (`pipelines/*.toml`): the renders, data sets, models
//! and evaluation of the study at one scale, turned into Makefile rules.
//!
//! `sppkit pipeline makefile` writes one rule per render, data set, model,
//! evaluation and report, with real file dependencies, and a training
//! configuration per model (rewritten only when it changes, so that make
//! retrains only what changed). Make then runs the steps; an interrupted step
//! resumes where it stopped.

use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use render::ExistingFrames;
use serde::Deserialize;

use crate::commands::{self, Command};
use crate::frame_range::FrameRange;
use crate::stage::{self, Action, Shell, Step};

/// One scale of the study's pipeline.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pipeline {
    pub name: String,
    pub description: String,
    /// Where its files go, relative to the repository root.
    pub out: PathBuf,
    pub render: RenderDefaults,
    pub training: TrainingDefaults,
    pub renders: Vec<RenderSpec>,
    pub datasets: Vec<DatasetSpec>,
    pub models: Vec<ModelSpec>,
    pub evaluation: EvaluationSpec,
    /// Data sets whose colour statistics make Table 1.
    pub statistics: Vec<String>,
    /// Models whose validation curves are drawn together (the study's Figures 14-17).
    pub figures: Vec<FigureSpec>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderDefaults {
    pub width: u32,
    pub height: u32,
    pub max_bounces: u32,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingDefaults {
    pub seed: u64,
    /// The epochs of the study's 10-epoch ramp-up at this scale (10 x epochs
    /// / 300, see `denoise::schedule`); they set the clock of the decay too.
    pub ramp_up_epochs: f64,
    pub batch: dataset::batches::BatchShape,
    /// Frames of the validation sequence scored after each epoch.
    pub validation_frames: usize,
}

/// A folder of rendered frames.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderSpec {
    pub name: String,
    pub scene: PathBuf,
    /// A camera path other than the scene's own camera.toml.
    pub camera: Option<PathBuf>,
    /// Half-open, "A..B".
    pub frames: FrameRange,
    pub spp: u32,
    pub seed: u64,
    /// Only albedo, normal and depth (`render --aovs-only`): a guides render.
    #[serde(default)]
    pub aovs_only: bool,
}

/// A data set packed from (a frame range of) a render.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetSpec {
    pub name: String,
    pub render: String,
    /// A sub-range of the render's frames; all of them by default.
    pub frames: Option<FrameRange>,
    /// A render of the same camera path whose albedo and normal the data set
    /// uses (`dataset build --guides`).
    pub guides: Option<String>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairSpec {
    pub input: String,
    pub target: String,
    pub target_kind: dataset::TargetKind,
}

pub use report::StudyScores;

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    pub name: String,
    /// The study's name for it.
    pub label: String,
    pub loss: denoise::Loss,
    pub epochs: u32,
    pub batches_per_epoch: u32,
    /// The peak of its learning-rate schedule (the study's, per model).
    pub learning_rate: f64,
    #[serde(default = "yes")]
    pub ramp_up: bool,
    /// Another model of the pipeline whose weights this one starts from.
    pub init_from: Option<String>,
    /// A seed other than `[training] seed` (weights and batches): the same
    /// recipe again measures the run-to-run spread.
    pub seed: Option<u64>,
    pub pairs: Vec<PairSpec>,
    pub study: Option<StudyScores>,
}

fn yes() -> bool {
    true
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationSpec {
    /// The noisy validation data set and its reference.
    pub input: String,
    pub target: String,
    /// The study's scores of the noisy input itself, where it gave them.
    pub study_no_denoising: Option<StudyScores>,
    /// The frame (index into the validation set) and square crop [x, y, size]
    /// shown for every model (the study's Figure 18).
    pub figure_frame: usize,
    pub figure_crop: [usize; 3],
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FigureSpec {
    pub title: String,
    pub models: Vec<String>,
}

impl Pipeline {
    pub fn load(path: &Path) -> Result<Self> {
        let text = files::read_text(path)?;
        let pipeline: Self =
            toml::from_str(&text).with_context(|| format!("{}: not a valid pipeline", path.display()))?;
        pipeline.check().with_context(|| format!("{}: inconsistent pipeline", path.display()))?;
        Ok(pipeline)
    }

    fn check(&self) -> Result<()> {
        let names = |kind: &str, list: Vec<&str>| -> Result<BTreeSet<String>> {
            let mut set = BTreeSet::new();
            for name in list {
                if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
                    bail!("{kind} name {name:?} must be letters, digits, '-' or '_' (it names files and make targets)");
                }
                if !set.insert(name.to_string()) {
                    bail!("two {kind}s are named {name:?}");
                }
            }
            Ok(set)
        };
        let renders = names("render", self.renders.iter().map(|r| r.name.as_str()).collect())?;
        let datasets = names("data set", self.datasets.iter().map(|d| d.name.as_str()).collect())?;
        let models = names("model", self.models.iter().map(|m| m.name.as_str()).collect())?;
        let mut frame_counts = std::collections::BTreeMap::new();
        for data in &self.datasets {
            let Some(render) = self.renders.iter().find(|r| r.name == data.render) else {
                bail!("data set {} names no render {:?}", data.name, data.render);
            };
            if render.aovs_only {
                bail!(
                    "data set {} packs render {}, which renders albedo and normal only (aovs_only); \
                     name it as the data set's guides instead",
                    data.name,
                    render.name
                );
            }
            let frames = data.frames.as_ref().unwrap_or(&render.frames);
            if frames.0.start < render.frames.0.start || frames.0.end > render.frames.0.end {
                bail!(
                    "data set {} packs frames {frames}, outside render {}'s {}",
                    data.name,
                    render.name,
                    render.frames
                );
            }
            frame_counts.insert(data.name.as_str(), frames.0.len());
            if let Some(guides) = data.guides.as_ref().filter(|g| !renders.contains(*g)) {
                bail!("data set {} takes its guides from no render {guides:?}", data.name);
            }
        }
        let known = |name: &str, what: &str| -> Result<()> {
            if datasets.contains(name) { Ok(()) } else { bail!("{what} names no data set {name:?}") }
        };
        let batch = &self.training.batch;
        if batch.crop > self.render.width.min(self.render.height) as usize {
            bail!(
                "[training] batch crop {} is larger than the {}x{} renders",
                batch.crop,
                self.render.width,
                self.render.height
            );
        }
        for (index, model) in self.models.iter().enumerate() {
            // Caught here rather than by `sppkit train`, after hours of rendering.
            self.train_config(model)
                .validate()
                .map_err(|message| anyhow::anyhow!("model {}'s training configuration: {message}", model.name))?;
            for pair in &model.pairs {
                known(&pair.input, &format!("model {}", model.name))?;
                known(&pair.target, &format!("model {}", model.name))?;
                for name in [&pair.input, &pair.target] {
                    if frame_counts[name.as_str()] < batch.frames {
                        bail!(
                            "model {} trains on {name}, whose {} frames are fewer than the {} of a batch",
                            model.name,
                            frame_counts[name.as_str()],
                            batch.frames
                        );
                    }
                }
            }
            if let Some(source) = &model.init_from {
                // Listed earlier, so that init_from can never form a cycle.
                if !self.models[..index].iter().any(|m| &m.name == source) {
                    bail!("model {} starts from {source:?}, which must be a model listed before it", model.name);
                }
            }
        }
        known(&self.evaluation.input, "evaluation")?;
        known(&self.evaluation.target, "evaluation")?;
        for name in [&self.evaluation.input, &self.evaluation.target] {
            if frame_counts[name.as_str()] < self.training.validation_frames {
                bail!(
                    "[training] validation_frames {} is more than the {} frames of {name}",
                    self.training.validation_frames,
                    frame_counts[name.as_str()]
                );
            }
        }
        for name in &self.statistics {
            known(name, "statistics")?;
        }
        for figure in &self.figures {
            for model in &figure.models {
                if !models.contains(model) {
                    bail!("figure {:?} names no model {model:?}", figure.title);
                }
            }
        }
        Ok(())
    }

    pub fn data_dir(&self, name: &str) -> PathBuf {
        self.out.join("data").join(name)
    }

    pub fn model_dir(&self, name: &str) -> PathBuf {
        self.out.join("models").join(name)
    }

    pub fn eval_file(&self, name: &str) -> PathBuf {
        self.out.join("eval").join(format!("{name}.json"))
    }

    /// Where `sppkit eval` writes a model's output frames on the validation set.
    pub fn denoised_dir(&self, name: &str) -> PathBuf {
        self.out.join("denoised").join(name)
    }

    /// OIDN's scores on the validation set, or why it was skipped.
    pub fn oidn_eval_file(&self) -> PathBuf {
        self.eval_file("oidn")
    }

    pub fn table1_dir(&self) -> PathBuf {
        self.out.join("table1")
    }

    pub fn frames_dir(&self, render: &str) -> PathBuf {
        self.out.join("frames").join(render)
    }

    pub fn config_file(&self, model: &str) -> PathBuf {
        self.out.join("configs").join(format!("{model}.toml"))
    }

    /// The training configuration of one model.
    pub fn train_config(&self, model: &ModelSpec) -> denoise::TrainConfig {
        let training = &self.training;
        denoise::TrainConfig {
            seed: model.seed.unwrap_or(training.seed),
            loss: model.loss,
            epochs: model.epochs,
            batches_per_epoch: model.batches_per_epoch,
            init_from: model.init_from.as_ref().map(|m| self.model_dir(m)),
            schedule: denoise::schedule::Schedule {
                learning_rate: model.learning_rate,
                ramp_up: model.ramp_up,
                ramp_up_epochs: training.ramp_up_epochs,
                decay: denoise::schedule::Decay::InverseSquareRoot,
            },
            network: denoise::NetworkConfig::default(),
            batch: training.batch.clone(),
            validation: Some(denoise::config::ValidationConfig {
                input: self.data_dir(&self.evaluation.input),
                target: self.data_dir(&self.evaluation.target),
                frames: Some(training.validation_frames),
            }),
            pairs: model
                .pairs
                .iter()
                .map(|p| denoise::config::PairConfig {
                    input: self.data_dir(&p.input),
                    target: self.data_dir(&p.target),
                    target_kind: p.target_kind,
                })
                .collect(),
        }
    }

    /// Writes each model's training configuration, only where it changed:
    /// what the steps' training commands read.
    pub fn write_configs(&self) -> Result<()> {
        for model in &self.models {
            let text = toml::to_string(&self.train_config(model)).context("serialising a training configuration")?;
            stage::write_if_changed(&self.config_file(&model.name), &text)?;
        }
        Ok(())
    }

    /// Every step of the pipeline, each after the steps it needs; writes
    /// nothing (the training configurations: [`Self::write_configs`]).
    pub fn steps(&self, pipeline_path: &Path) -> Result<Vec<Step>> {
        let mut steps = Vec::new();
        for render in &self.renders {
            steps.push(self.render_step(render)?);
        }
        steps.extend(self.datasets.iter().map(|data| self.dataset_step(data)));
        let mut evaluations = Vec::new();
        for model in &self.models {
            steps.push(self.model_step(model));
            let evaluation = self.model_evaluation_step(model);
            evaluations.push(evaluation.target.clone());
            steps.push(evaluation);
        }
        for step in [self.no_denoising_step(), self.oidn_step()] {
            evaluations.push(step.target.clone());
            steps.push(step);
        }
        let table1 = self.table1_step();
        let mut inputs = vec![pipeline_path.to_path_buf(), table1.target.clone()];
        inputs.extend(evaluations);
        steps.push(table1);
        steps.push(Step {
            name: "report".into(),
            target: self.out.join("report").join("report.md"),
            inputs,
            actions: vec![Action::Sppkit(Command::Report(commands::Report {
                pipeline: pipeline_path.to_path_buf(),
                out: self.out.join("report"),
            }))],
            frames: None,
        });
        Ok(steps)
    }

    fn manifest(&self, data: &str) -> PathBuf {
        self.data_dir(data).join(dataset::MANIFEST)
    }

    /// A render's frames, kept where already rendered this way (a resumed or
    /// requeued render continues), then marked complete.
    fn render_step(&self, render: &RenderSpec) -> Result<Step> {
        let dir = self.frames_dir(&render.name);
        let mut inputs = stage::scene_files(&render.scene)?;
        inputs.extend(render.camera.iter().cloned());
        let command = commands::Render {
            camera: render.camera.clone(),
            max_bounces: self.render.max_bounces,
            aovs_only: render.aovs_only,
            existing: ExistingFrames::Update,
            ..commands::Render::new(
                &render.scene,
                (self.render.width, self.render.height),
                render.spp,
                render.seed,
                render.frames.0.clone(),
                &dir,
            )
        };
        Ok(Step {
            name: format!("render {}", render.name),
            target: stage::complete(&dir),
            inputs,
            actions: vec![
                Action::Sppkit(Command::Render(command)),
                Action::Sppkit(Command::MarkComplete(commands::MarkComplete { folder: dir })),
            ],
            frames: Some(render.frames.0.clone()),
        })
    }

    fn dataset_step(&self, data: &DatasetSpec) -> Step {
        let frames = self.frames_dir(&data.render);
        let guides = data.guides.as_ref().map(|g| self.frames_dir(g));
        let mut inputs = vec![stage::complete(&frames)];
        inputs.extend(guides.iter().map(|g| stage::complete(g)));
        let command = commands::DatasetBuild {
            frame_range: data.frames.as_ref().map(|r| r.0.clone()),
            guides,
            ..commands::DatasetBuild::new(&frames, &self.data_dir(&data.name))
        };
        Step {
            name: format!("data set {}", data.name),
            target: self.manifest(&data.name),
            inputs,
            actions: vec![Action::Sppkit(Command::DatasetBuild(command))],
            frames: None,
        }
    }

    fn validation_manifests(&self) -> [PathBuf; 2] {
        [self.manifest(&self.evaluation.input), self.manifest(&self.evaluation.target)]
    }

    /// A model's training: with `complete` there, the step runs again only
    /// because a data set or the model it starts from changed, and trains
    /// afresh; without it, training was interrupted (or never started), and
    /// resumes.
    fn model_step(&self, model: &ModelSpec) -> Step {
        let config = self.config_file(&model.name);
        let dir = self.model_dir(&model.name);
        let mut needs: BTreeSet<PathBuf> =
            model.pairs.iter().flat_map(|p| [self.manifest(&p.input), self.manifest(&p.target)]).collect();
        if let Some(source) = &model.init_from {
            needs.insert(stage::complete(&self.model_dir(source)));
        }
        let mut inputs = vec![config.clone()];
        inputs.extend(self.validation_manifests());
        inputs.extend(needs);
        let train = commands::Train {
            config,
            out: dir.clone(),
            device: commands::DEFAULT_DEVICE.into(),
            restart_if_changed: true,
        };
        Step {
            name: format!("model {}", model.name),
            target: stage::complete(&dir),
            inputs,
            actions: vec![
                Action::RestartIfDone,
                Action::Sppkit(Command::Train(train)),
                Action::Sppkit(Command::MarkComplete(commands::MarkComplete { folder: dir })),
            ],
            frames: None,
        }
    }

    /// An evaluation on the validation set of what `scored` names.
    fn evaluation(&self, name: &str, scored: commands::Scored) -> commands::Evaluate {
        commands::Evaluate {
            scored,
            input: self.data_dir(&self.evaluation.input),
            target: self.data_dir(&self.evaluation.target),
            noisy_target: false,
            out: self.eval_file(name),
            device: commands::DEFAULT_DEVICE.into(),
        }
    }

    fn model_evaluation_step(&self, model: &ModelSpec) -> Step {
        let dir = self.model_dir(&model.name);
        let scored = commands::Scored::Model { dir: dir.clone(), frames_out: Some(self.denoised_dir(&model.name)) };
        let mut inputs = vec![stage::complete(&dir)];
        inputs.extend(self.validation_manifests());
        Step {
            name: format!("evaluation {}", model.name),
            target: self.eval_file(&model.name),
            inputs,
            // `eval` creates the folder of its --out.
            actions: vec![Action::Sppkit(Command::Evaluate(self.evaluation(&model.name, scored)))],
            frames: None,
        }
    }

    fn no_denoising_step(&self) -> Step {
        let name = "no-denoising";
        Step {
            name: format!("evaluation {name}"),
            target: self.eval_file(name),
            inputs: self.validation_manifests().to_vec(),
            actions: vec![Action::Sppkit(Command::Evaluate(self.evaluation(name, commands::Scored::Input)))],
            frames: None,
        }
    }

    /// OIDN, where the pyoidn package is installed (the row is recorded as
    /// skipped, with the reason, otherwise).
    fn oidn_step(&self) -> Step {
        let dir = self.denoised_dir("oidn");
        let score = self.evaluation("oidn", commands::Scored::Outputs(dir.join("outputs.npy")));
        Step {
            name: "evaluation oidn".into(),
            target: self.oidn_eval_file(),
            inputs: self.validation_manifests().to_vec(),
            actions: vec![
                Action::CreateTargetFolder,
                Action::OidnScript {
                    input: self.data_dir(&self.evaluation.input),
                    out: dir,
                    score: Command::Evaluate(score),
                },
            ],
            frames: None,
        }
    }

    fn table1_step(&self) -> Step {
        let stats = commands::DatasetStats {
            datasets: self.statistics.iter().map(|d| self.data_dir(d)).collect(),
            out: Some(self.table1_dir()),
        };
        Step {
            name: "table 1".into(),
            target: self.table1_dir().join("stats.csv"),
            inputs: self.statistics.iter().map(|d| self.manifest(d)).collect(),
            actions: vec![Action::Sppkit(Command::DatasetStats(stats))],
            frames: None,
        }
    }

    /// Writes each model's training configuration (only where it changed) and
    /// returns the Makefile rules of the whole pipeline.
    pub fn makefile(&self, pipeline_path: &Path) -> Result<String> {
        self.write_configs()?;
        Ok(self.makefile_of(&self.steps(pipeline_path)?, pipeline_path))
    }

    /// The Makefile rules of steps already made by [`Self::steps`].
    pub fn makefile_of(&self, steps: &[Step], pipeline_path: &Path) -> String {
        let mut mk = String::new();
        let _ = writeln!(mk, "# Generated by `sppkit pipeline makefile {}`; do not edit.", pipeline_path.display());
        let _ = writeln!(mk, "# The rules of the {} pipeline: {}", self.name, self.description);
        for step in steps {
            let inputs: Vec<String> = step.inputs.iter().map(|p| make_word(&p.display().to_string())).collect();
            // Order-only: the program must exist, but a rebuilt one does not
            // invalidate results (see docs/DESIGN.md, "Pipelines").
            let _ =
                writeln!(mk, "\n{}: {} | $(SPPKIT)", make_word(&step.target.display().to_string()), inputs.join(" "));
            for action in &step.actions {
                let line: String = action
                    .shell(step, None)
                    .into_iter()
                    .map(|part| match part {
                        Shell::Text(text) => text.replace('$', "$$"),
                        Shell::Sppkit => "$(SPPKIT)".into(),
                        Shell::Python => "$(PYTHON)".into(),
                    })
                    .collect();
                let _ = writeln!(mk, "\t{}{line}", if action.quiet_in_make() { "@" } else { "" });
            }
        }
        mk
    }
}

/// A file name as a word of a make rule's target or prerequisites.
fn make_word(text: &str) -> String {
    text.replace('$', "$$").replace(' ', "\\ ")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What `pipeline status` reads must write nothing: the steps are listed
    /// without their training configurations being written.
    #[test]
    fn listing_the_steps_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let pipeline = crate::tests::shipped("demo", dir.path());
        let steps = pipeline.steps(Path::new("pipelines/demo.toml")).unwrap();
        assert!(!steps.is_empty());
        assert!(!pipeline.out.exists(), "listing the steps wrote into {}", pipeline.out.display());
        pipeline.write_configs().unwrap();
        assert!(pipeline.config_file(&pipeline.models[0].name).is_file());
    }

    fn load(profile: &str) -> Pipeline {
        let path = crate::tests::repository().join("pipelines").join(format!("{profile}.toml"));
        Pipeline::load(&path).unwrap()
    }

    /// What a pipeline does, without its sizes.
    fn structure(p: &Pipeline) -> String {
        let renders: Vec<_> =
            p.renders.iter().map(|r| (&r.name, &r.scene, &r.camera, r.seed, r.spp == 1, r.aovs_only)).collect();
        let datasets: Vec<_> = p.datasets.iter().map(|d| (&d.name, &d.render, d.frames.is_some(), &d.guides)).collect();
        let models: Vec<_> = p
            .models
            .iter()
            .map(|m| {
                let pairs: Vec<_> = m.pairs.iter().map(|q| (&q.input, &q.target, q.target_kind)).collect();
                (&m.name, &m.label, m.loss, m.learning_rate, m.ramp_up, &m.init_from, m.seed, pairs, m.study)
            })
            .collect();
        let figures: Vec<_> = p.figures.iter().map(|f| (&f.title, &f.models)).collect();
        format!("{renders:?} {datasets:?} {models:?} {figures:?} {:?} {:?}", p.statistics, p.evaluation.input)
    }

    #[test]
    fn the_profiles_are_one_pipeline_at_four_scales() {
        let (demo, quick, study, paper) = (load("demo"), load("quick"), load("study"), load("paper"));
        assert_eq!(structure(&demo), structure(&quick));
        assert_eq!(structure(&demo), structure(&study));
        assert_eq!(structure(&demo), structure(&paper));
        assert_eq!(demo.models.len(), 8, "the study's seven models and one of them with another seed");
        // The paper profile is the study's setting.
        assert_eq!((paper.render.width, paper.render.height), (1024, 1024));
        let model = |name: &str| paper.models.iter().find(|m| m.name == name).unwrap();
        assert_eq!((model("lhdr-1spp").epochs, model("lhdr-1spp").batches_per_epoch), (300, 150));
        assert_eq!((model("lhdr-1000-1spp").epochs, model("lhdr-1000-1spp").batches_per_epoch), (74, 350));
        let frames = |name: &str| {
            let render = paper.renders.iter().find(|r| r.name == name).unwrap();
            (render.frames.0.len(), render.spp)
        };
        assert_eq!(frames("classroom-ref"), (200, 4000));
        assert_eq!(frames("courtyard-1spp-b"), (1000, 1));
        assert_eq!(frames("courtyard-8spp"), (400, 8));
        assert_eq!(frames("courtyard-val-ref"), (100, 4000));
        let batch = &paper.training.batch;
        assert_eq!((batch.crop, batch.frames, batch.size), (128, 7, 4));
    }

    #[test]
    fn the_makefile_has_a_rule_per_step_and_configs_are_rewritten_only_when_they_change() {
        let dir = tempfile::tempdir().unwrap();
        let mut pipeline = crate::tests::shipped("demo", dir.path());
        let rules = pipeline.makefile(Path::new("pipelines/demo.toml")).unwrap();
        for render in &pipeline.renders {
            assert!(rules.contains(&format!("frames/{}/complete:", render.name)), "{}", render.name);
        }
        for data in &pipeline.datasets {
            assert!(rules.contains(&format!("data/{}/manifest.json: ", data.name)), "{}", data.name);
        }
        for model in &pipeline.models {
            assert!(rules.contains(&format!("models/{}/complete: ", model.name)));
            assert!(rules.contains(&format!("eval/{}.json: ", model.name)));
        }
        // A fine-tuned model waits for the model it starts from.
        let rule = rules.lines().find(|l| l.contains("models/lhdr-4000-1spp/complete:")).unwrap();
        assert!(rule.contains("models/lhdr-linear/complete"), "{rule}");
        assert!(rules.contains("report/report.md: "));

        let config = dir.path().join("demo/configs/lhdr-1spp.toml");
        let written = std::fs::metadata(&config).unwrap().modified().unwrap();
        std::thread::sleep(std::time::Duration::from_millis(20));
        pipeline.makefile(Path::new("pipelines/demo.toml")).unwrap();
        assert_eq!(
            std::fs::metadata(&config).unwrap().modified().unwrap(),
            written,
            "an unchanged config is left alone"
        );
        let saved = denoise::TrainConfig::load(&config).unwrap();
        assert_eq!(saved, pipeline.train_config(&pipeline.models[2]));

        pipeline.models[2].epochs += 1;
        pipeline.makefile(Path::new("pipelines/demo.toml")).unwrap();
        assert_eq!(denoise::TrainConfig::load(&config).unwrap().epochs, pipeline.models[2].epochs);
    }

    #[test]
    fn a_pipeline_naming_a_missing_data_set_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let text = std::fs::read_to_string(crate::tests::repository().join("pipelines/demo.toml")).unwrap();
        let path = dir.path().join("bad.toml");
        std::fs::write(&path, text.replace("target = \"courtyard-8spp\"", "target = \"courtyard-16spp\"")).unwrap();
        let err = format!("{:#}", Pipeline::load(&path).unwrap_err());
        assert!(err.contains("bad.toml") && err.contains("names no data set \"courtyard-16spp\""), "{err}");
        std::fs::write(&path, text.replace("init_from = \"lhdr-linear\"", "init_from = \"lhdr-8spp\"")).unwrap();
        let err = format!("{:#}", Pipeline::load(&path).unwrap_err());
        assert!(err.contains("must be a model listed before it"), "{err}");
    }

    #[test]
    fn a_pipeline_whose_trainings_cannot_run_is_refused_before_anything_is_rendered() {
        let dir = tempfile::tempdir().unwrap();
        let text = std::fs::read_to_string(crate::tests::repository().join("pipelines/demo.toml")).unwrap();
        let path = dir.path().join("bad.toml");
        let refusal = |from: &str, to: &str| {
            assert!(text.contains(from), "{from}");
            std::fs::write(&path, text.replacen(from, to, 1)).unwrap();
            format!("{:#}", Pipeline::load(&path).unwrap_err())
        };
        let err = refusal("crop = 64,", "crop = 48,");
        assert!(err.contains("training configuration: batch: crop 48 must be a positive multiple of 32"), "{err}");
        let err = refusal("crop = 64,", "crop = 128,");
        assert!(err.contains("batch crop 128 is larger than the 64x64 renders"), "{err}");
        let err = refusal("frames = 4,", "frames = 13,");
        assert!(err.contains("fewer than the 13 of a batch"), "{err}");
        let err = refusal("validation_frames = 8", "validation_frames = 9");
        assert!(err.contains("validation_frames 9 is more than the 8 frames of courtyard-val"), "{err}");
        let err = refusal(
            "render = \"courtyard-1spp-a\"\nframes = \"0..12\"",
            "render = \"courtyard-1spp-a\"\nframes = \"0..30\"",
        );
        assert!(err.contains("packs frames 0..30, outside render"), "{err}");
        let err = refusal("frames = \"0..16\"", "frames = \"16..0\"");
        assert!(err.contains("half-open"), "{err}");
        let err = refusal(
            "name = \"classroom-ref\"\nscene = \"scenes/classroom\"",
            "name = \"classroom-ref\"\naovs_only = true\nscene = \"scenes/classroom\"",
        );
        assert!(
            err.contains("data set classroom-ref packs render classroom-ref, which renders albedo and normal only"),
            "{err}"
        );
    }
}
