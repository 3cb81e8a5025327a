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
use std::ops::Range;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::Deserialize;

use crate::frame_range::FrameRange;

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
    pub batch: denoise::data::BatchShape,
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

    fn frames_dir(&self, render: &str) -> PathBuf {
        self.out.join("frames").join(render)
    }

    fn config_file(&self, model: &str) -> PathBuf {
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
            write_if_changed(&self.config_file(&model.name), &text)?;
        }
        Ok(())
    }

    /// Every step of the pipeline, each after the steps it needs; writes
    /// nothing (the training configurations: [`Self::write_configs`]).
    pub fn steps(&self, pipeline_path: &Path) -> Result<Vec<Step>> {
        let mut steps = Vec::new();
        let manifest = |name: &str| self.data_dir(name).join("manifest.json");
        let complete = |dir: PathBuf| dir.join("complete");

        for render in &self.renders {
            let dir = self.frames_dir(&render.name);
            let mut inputs = scene_files(&render.scene)?;
            if let Some(camera) = &render.camera {
                inputs.push(camera.clone());
            }
            let camera = render.camera.as_ref().map(|c| format!(" --camera {}", c.display())).unwrap_or_default();
            let aovs_only = if render.aovs_only { " --aovs-only" } else { "" };
            steps.push(Step {
                name: format!("render {}", render.name),
                target: complete(dir.clone()),
                inputs,
                commands: vec![
                    format!(
                        "{{sppkit}} render --quiet --update --scene {}{camera}{aovs_only} --width {} --height {} --max-bounces {} --spp {} --seed {} --frames {{frames}} --out {}",
                        render.scene.display(),
                        self.render.width,
                        self.render.height,
                        self.render.max_bounces,
                        render.spp,
                        render.seed,
                        dir.display()
                    ),
                    "@touch {target}".into(),
                ],
                frames: Some(render.frames.0.clone()),
            });
        }

        for data in &self.datasets {
            let frames = self.frames_dir(&data.render);
            let range = data.frames.as_ref().map(|r| format!(" --range {r}")).unwrap_or_default();
            let guides = data.guides.as_ref().map(|g| self.frames_dir(g));
            let mut inputs = vec![complete(frames.clone())];
            inputs.extend(guides.iter().map(|g| complete(g.clone())));
            let guides_flag = guides.as_ref().map(|g| format!(" --guides {}", g.display())).unwrap_or_default();
            steps.push(Step {
                name: format!("data set {}", data.name),
                target: manifest(&data.name),
                inputs,
                commands: vec![format!(
                    "{{sppkit}} dataset build --quiet --frames {}{range}{guides_flag} --out {}",
                    frames.display(),
                    self.data_dir(&data.name).display()
                )],
                frames: None,
            });
        }

        let validation = [manifest(&self.evaluation.input), manifest(&self.evaluation.target)];
        let (validation_input, validation_target) =
            (self.data_dir(&self.evaluation.input), self.data_dir(&self.evaluation.target));
        let mut evaluations = Vec::new();
        for model in &self.models {
            let config_path = self.config_file(&model.name);
            let dir = self.model_dir(&model.name);
            let mut pairs: BTreeSet<PathBuf> =
                model.pairs.iter().flat_map(|p| [manifest(&p.input), manifest(&p.target)]).collect();
            if let Some(source) = &model.init_from {
                pairs.insert(complete(self.model_dir(source)));
            }
            let mut inputs = vec![config_path.clone()];
            inputs.extend(validation.iter().cloned());
            inputs.extend(pairs);
            steps.push(Step {
                name: format!("model {}", model.name),
                target: complete(dir.clone()),
                inputs,
                commands: vec![
                    // With `complete` there, the step runs again only because a data
                    // set or the model it starts from changed: train afresh.
                    // Without it, training was interrupted (or never started): resume.
                    "@if [ -e {target} ]; then rm -rf {target_dir}; fi".into(),
                    format!(
                        "{{sppkit}} train --quiet --restart-if-changed --config {} --out {}",
                        config_path.display(),
                        dir.display()
                    ),
                    "@touch {target}".into(),
                ],
                frames: None,
            });

            let eval = self.eval_file(&model.name);
            let mut inputs = vec![complete(dir.clone())];
            inputs.extend(validation.iter().cloned());
            steps.push(Step {
                name: format!("evaluation {}", model.name),
                target: eval.clone(),
                inputs,
                commands: vec![
                    "@mkdir -p {target_dir}".into(),
                    format!(
                        "{{sppkit}} eval --quiet --model {} --input {} --target {} --frames-out {} --out {{target}}",
                        dir.display(),
                        validation_input.display(),
                        validation_target.display(),
                        self.denoised_dir(&model.name).display()
                    ),
                ],
                frames: None,
            });
            evaluations.push(eval);
        }
        let no_denoising = self.eval_file("no-denoising");
        steps.push(Step {
            name: "evaluation no-denoising".into(),
            target: no_denoising.clone(),
            inputs: validation.to_vec(),
            commands: vec![
                "@mkdir -p {target_dir}".into(),
                format!(
                    "{{sppkit}} eval --input {} --target {} --out {{target}}",
                    validation_input.display(),
                    validation_target.display()
                ),
            ],
            frames: None,
        });
        evaluations.push(no_denoising);

        // OIDN, where the pyoidn package is installed (exit 75 otherwise: the
        // row is recorded as skipped, with the reason).
        let oidn = self.oidn_eval_file();
        steps.push(Step {
            name: "evaluation oidn".into(),
            target: oidn.clone(),
            inputs: validation.to_vec(),
            commands: vec![
                "@mkdir -p {target_dir}".into(),
                format!(
                    "@status=0; {{python}} bench/oidn_denoise.py --input {input} --out {dir} || status=$?; \\\n\
                     \tif [ $status -eq 75 ]; then echo '{{\"skipped\": \"numpy or pyoidn is not installed\"}}' > {{target}}.partial && mv {{target}}.partial {{target}}; \\\n\
                     \telif [ $status -ne 0 ]; then exit $status; \\\n\
                     \telse {{sppkit}} eval --input {input} --target {target} --outputs {dir}/outputs.npy --out {{target}}; fi",
                    input = validation_input.display(),
                    target = validation_target.display(),
                    dir = self.denoised_dir("oidn").display(),
                ),
            ],
            frames: None,
        });
        evaluations.push(oidn);

        let stats = self.table1_dir().join("stats.csv");
        let stats_dirs: Vec<String> = self.statistics.iter().map(|d| self.data_dir(d).display().to_string()).collect();
        steps.push(Step {
            name: "table 1".into(),
            target: stats.clone(),
            inputs: self.statistics.iter().map(|d| manifest(d)).collect(),
            commands: vec![format!("{{sppkit}} dataset stats {} --out {{target_dir}}", stats_dirs.join(" "))],
            frames: None,
        });

        let mut inputs = vec![pipeline_path.to_path_buf(), stats];
        inputs.extend(evaluations);
        steps.push(Step {
            name: "report".into(),
            target: self.out.join("report").join("report.md"),
            inputs,
            commands: vec![format!("{{sppkit}} report --pipeline {} --out {{target_dir}}", pipeline_path.display())],
            frames: None,
        });
        Ok(steps)
    }

    /// Writes each model's training configuration (only where it changed) and
    /// returns the Makefile rules of the whole pipeline.
    pub fn makefile(&self, pipeline_path: &Path) -> Result<String> {
        self.write_configs()?;
        self.makefile_of(&self.steps(pipeline_path)?, pipeline_path)
    }

    /// The Makefile rules of steps already made by [`Self::steps`].
    pub fn makefile_of(&self, steps: &[Step], pipeline_path: &Path) -> Result<String> {
        let mut mk = String::new();
        writeln!(mk, "# Generated by `sppkit pipeline makefile {}`; do not edit.", pipeline_path.display())?;
        writeln!(mk, "# The rules of the {} pipeline: {}", self.name, self.description)?;
        for step in steps {
            let inputs: Vec<String> = step.inputs.iter().map(|p| p.display().to_string()).collect();
            // Order-only: the program must exist, but a rebuilt one does not
            // invalidate results (see docs/DESIGN.md, "Pipelines").
            writeln!(mk, "\n{}: {} | $(SPPKIT)", step.target.display(), inputs.join(" "))?;
            for command in &step.commands {
                writeln!(mk, "\t{}", step.make_recipe(command))?;
            }
        }
        Ok(mk)
    }
}

/// One step of a pipeline: the file it makes, the files it needs, and the
/// shell commands that make it. The Makefile rules and the Slurm jobs are both
/// written from these.
#[derive(Clone, Debug)]
pub struct Step {
    /// What it is, for people and job names: "render classroom-1spp".
    pub name: String,
    /// The file whose presence, newer than every input, says the step is done.
    pub target: PathBuf,
    pub inputs: Vec<PathBuf>,
    /// Shell lines, run in order in the repository root, in which `{sppkit}`,
    /// `{python}`, `{target}`, `{target_dir}` and `{frames}` (a render's frame
    /// range) stand for what they name; a line starting with `@` is not echoed.
    pub commands: Vec<String>,
    /// A render's frames, which a cluster job splits into shards: the lines
    /// with `{frames}` run once per shard, the others once after all shards.
    pub frames: Option<Range<u32>>,
}

impl Step {
    /// A command as a Makefile recipe line: the shell's `$` doubled, the
    /// placeholders as make's variables.
    fn make_recipe(&self, command: &str) -> String {
        let frames = self.frames.clone().map(|range| FrameRange(range).to_string()).unwrap_or_default();
        command
            .replace('$', "$$")
            .replace("{sppkit}", "$(SPPKIT)")
            .replace("{python}", "$(PYTHON)")
            .replace("{target_dir}", "$(@D)")
            .replace("{target}", "$@")
            .replace("{frames}", &frames)
    }
}

/// Whether each step, given as its target and its inputs in the order they
/// run, is done on disk: its target is there, newer than each of its inputs,
/// and the steps that make its inputs are done (make's rule).
pub(crate) fn done_on_disk<'a>(steps: impl IntoIterator<Item = (&'a Path, &'a [PathBuf])>) -> Vec<bool> {
    done_and_intact_on_disk(steps, |_| true)
}

/// [`done_on_disk`], where a step also counts as done only if `intact` says
/// its target's files are all there.
pub(crate) fn done_and_intact_on_disk<'a>(
    steps: impl IntoIterator<Item = (&'a Path, &'a [PathBuf])>,
    intact: impl Fn(&Path) -> bool,
) -> Vec<bool> {
    let modified = |path: &Path| path.metadata().and_then(|m| m.modified()).ok();
    let mut done: std::collections::BTreeMap<&Path, bool> = std::collections::BTreeMap::new();
    steps
        .into_iter()
        .map(|(target_path, inputs)| {
            let target = modified(target_path);
            let inputs_done = inputs.iter().all(|input| done.get(input.as_path()).copied().unwrap_or(true));
            let newer = |input: &PathBuf| modified(input).is_none_or(|time| target.is_some_and(|t| t >= time));
            let is_done = target.is_some() && inputs_done && inputs.iter().all(newer) && intact(target_path);
            done.insert(target_path, is_done);
            is_done
        })
        .collect()
}

/// The files a scene is made of: the scene file or every file of its folder.
pub(crate) fn scene_files(scene: &Path) -> Result<Vec<PathBuf>> {
    if scene.is_file() {
        return Ok(vec![scene.to_path_buf()]);
    }
    let files = files_under(scene)?;
    if files.is_empty() {
        bail!("{}: the scene folder is empty", scene.display());
    }
    Ok(files)
}

/// Every file under `folder`, in its subfolders too, sorted.
pub(crate) fn files_under(folder: &Path) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let mut folders = vec![folder.to_path_buf()];
    while let Some(folder) = folders.pop() {
        for entry in std::fs::read_dir(&folder).with_context(|| format!("cannot list {}", folder.display()))? {
            let path = entry?.path();
            if path.is_dir() {
                folders.push(path);
            } else {
                files.push(path);
            }
        }
    }
    files.sort();
    Ok(files)
}

pub(crate) fn write_if_changed(path: &Path, text: &str) -> Result<()> {
    if std::fs::read_to_string(path).is_ok_and(|old| old == text) {
        return Ok(());
    }
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
    }
    Ok(files::write(path, text)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What `pipeline status` reads must write nothing: the steps are listed
    /// without their training configurations being written.
    #[test]
    fn listing_the_steps_writes_nothing() {
        let mut pipeline = load("demo");
        let dir = tempfile::tempdir().unwrap();
        pipeline.out = dir.path().join("demo");
        let steps = pipeline.steps(Path::new("pipelines/demo.toml")).unwrap();
        assert!(!steps.is_empty());
        assert!(!pipeline.out.exists(), "listing the steps wrote into {}", pipeline.out.display());
        pipeline.write_configs().unwrap();
        assert!(pipeline.config_file(&pipeline.models[0].name).is_file());
    }

    fn load(profile: &str) -> Pipeline {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines").join(format!("{profile}.toml"));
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
        let mut pipeline = load("demo");
        pipeline.out = dir.path().join("demo");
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
        let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/demo.toml")).unwrap();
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
        let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/demo.toml")).unwrap();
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
