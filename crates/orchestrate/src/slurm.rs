//! `sppkit pipeline slurm` and `sppkit pipeline status`: a pipeline's steps as
//! Slurm jobs chained by `--dependency=afterok`, from the same steps the
//! Makefile is written from, so a cluster run makes the same files as `make`.
//!
//! A step is done on disk by make's rule: its target exists and is newer than
//! every input, and every step it needs is done. Done steps are not
//! submitted. Each render is a job array of frame shards (`frames_per_task`)
//! followed by a job that marks it complete; every job is `--requeue`d, and a
//! requeued or resubmitted render keeps the frames already written
//! (`render --update`). The job ids go to `OUT/slurm/jobs.tsv`, which
//! `pipeline status` reads beside `squeue`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use serde::Deserialize;

use crate::commands;
use crate::pipeline::Pipeline;
use crate::stage::{self, Action, Shell, Step, shell_quote};

/// What differs between clusters (`--cluster FILE.toml`); every field optional.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cluster {
    /// `--partition` of every job but the trainings where `gpu_partition` is set.
    pub partition: Option<String>,
    /// `--partition` of the training jobs.
    pub gpu_partition: Option<String>,
    /// `--gres` of the training jobs, e.g. "gpu:1".
    pub gpus: Option<String>,
    pub cpus_per_task: Option<u32>,
    /// `--mem`, e.g. "16G".
    pub memory: Option<String>,
    /// `--time`, e.g. "12:00:00".
    pub time: Option<String>,
    pub account: Option<String>,
    /// Frames per render array task; a whole render in one task if absent.
    pub frames_per_task: Option<u32>,
    /// Further `#SBATCH` lines, e.g. "--qos=long".
    #[serde(default)]
    pub extra: Vec<String>,
}

impl Cluster {
    pub fn load(path: &Path) -> Result<Self> {
        let cluster: Self = toml::from_str(&files::read_text(path)?)
            .with_context(|| format!("{}: not a valid cluster file", path.display()))?;
        if cluster.frames_per_task == Some(0) {
            bail!("{}: frames_per_task must be at least 1", path.display());
        }
        cluster.check().with_context(|| format!("{}: not a valid cluster file", path.display()))?;
        Ok(cluster)
    }

    /// Every value becomes part of an `#SBATCH` line of a job script: one
    /// option each, so no value may hold a line break (which would start a
    /// shell line of its own) or, but for `extra`, a space.
    fn check(&self) -> Result<()> {
        let single = [
            ("partition", &self.partition),
            ("gpu_partition", &self.gpu_partition),
            ("gpus", &self.gpus),
            ("memory", &self.memory),
            ("time", &self.time),
            ("account", &self.account),
        ];
        for (key, value) in single {
            if let Some(value) = value
                && (value.is_empty() || value.chars().any(|c| c.is_control() || c.is_whitespace()))
            {
                bail!("{key} = {value:?}: a value must be one word, with no spaces or control characters");
            }
        }
        for option in &self.extra {
            if !option.starts_with('-') || option.chars().any(char::is_control) {
                bail!("extra = {option:?}: each entry must be an sbatch option (starting with -) on one line");
            }
        }
        Ok(())
    }
}

/// One job to submit: its script, and the jobs (indices into the plan) it waits for.
pub struct Job {
    pub name: String,
    pub step: String,
    pub script_path: PathBuf,
    pub script: String,
    pub after: Vec<usize>,
}

/// The jobs that make every step not done on disk.
pub fn plan(pipeline: &Pipeline, steps: &[Step], cluster: &Cluster, sppkit: &Path, root: &Path) -> Vec<Job> {
    let folder = pipeline.out.join("slurm");
    let done = stage::done_on_disk(steps);
    let mut jobs: Vec<Job> = Vec::new();
    // The job that finishes each step's target, by target.
    let mut finisher: BTreeMap<&Path, usize> = BTreeMap::new();
    for (step, done) in steps.iter().zip(done) {
        if done {
            continue;
        }
        let after: Vec<usize> = step
            .inputs
            .iter()
            .filter_map(|input| finisher.get(input.as_path()).copied())
            .collect::<std::collections::BTreeSet<_>>()
            .into_iter()
            .collect();
        let slug = step.name.replace(' ', "-");
        let training = step.name.starts_with("model ");
        let header = |name: &str, array: Option<usize>| {
            let mut text = format!("#!/bin/bash\n#SBATCH --job-name={name}\n");
            let log = if array.is_some() { "%x-%A_%a.out" } else { "%x-%j.out" };
            writeln!(text, "#SBATCH --output={}", folder.join("logs").join(log).display()).ok();
            writeln!(text, "#SBATCH --requeue").ok();
            if let Some(count) = array {
                writeln!(text, "#SBATCH --array=0-{}", count - 1).ok();
            }
            let partition = if training {
                cluster.gpu_partition.as_ref().or(cluster.partition.as_ref())
            } else {
                cluster.partition.as_ref()
            };
            let options = [
                ("--partition", partition.cloned()),
                ("--gres", cluster.gpus.clone().filter(|_| training)),
                ("--cpus-per-task", cluster.cpus_per_task.map(|n| n.to_string())),
                ("--mem", cluster.memory.clone()),
                ("--time", cluster.time.clone()),
                ("--account", cluster.account.clone()),
            ];
            for (flag, value) in options {
                if let Some(value) = value {
                    writeln!(text, "#SBATCH {flag}={value}").ok();
                }
            }
            for line in &cluster.extra {
                writeln!(text, "#SBATCH {line}").ok();
            }
            writeln!(text, "set -euo pipefail\ncd {}", shell_quote(root)).ok();
            writeln!(text, "SPPKIT={}\nPYTHON=${{PYTHON:-python3}}", shell_quote(sppkit)).ok();
            text
        };
        let script_path = |number: usize, suffix: &str| folder.join(format!("{number:02}-{slug}{suffix}.sh"));
        let (sharded, rest): (Vec<&Action>, Vec<&Action>) =
            step.actions.iter().partition(|action| matches!(action, Action::Sppkit(commands::Command::Render(_))));
        let mut last = None;
        if let Some(frames) = step.frames.clone().filter(|_| !sharded.is_empty()) {
            let size = cluster.frames_per_task.unwrap_or(frames.len() as u32).max(1);
            let tasks = frames.len().div_ceil(size as usize).max(1);
            let name = format!("sppkit-{slug}");
            let mut script = header(&name, Some(tasks));
            writeln!(
                script,
                "start=$(({} + SLURM_ARRAY_TASK_ID * {size}))\nend=$((start + {size} > {end} ? {end} : start + {size}))",
                frames.start,
                end = frames.end
            )
            .ok();
            for action in sharded {
                writeln!(script, "{}", shell_command(step, action, Some("$start..$end"))).ok();
            }
            let path = script_path(jobs.len() + 1, "-frames");
            jobs.push(Job { name, step: step.name.clone(), script_path: path, script, after: after.clone() });
            last = Some(jobs.len() - 1);
        }
        if !rest.is_empty() {
            let name = format!("sppkit-{slug}");
            let mut script = header(&name, None);
            for action in rest {
                writeln!(script, "{}", shell_command(step, action, None)).ok();
            }
            let path = script_path(jobs.len() + 1, "");
            let after = last.map_or(after, |array| vec![array]);
            jobs.push(Job { name, step: step.name.clone(), script_path: path, script, after });
            last = Some(jobs.len() - 1);
        }
        if let Some(job) = last {
            finisher.insert(&step.target, job);
        }
    }
    jobs
}

/// A step's action as a line of its job script, a render's frames written
/// as `frames` where given.
fn shell_command(step: &Step, action: &Action, frames: Option<&str>) -> String {
    action
        .shell(step, frames)
        .into_iter()
        .map(|part| match part {
            Shell::Text(text) => text,
            Shell::Sppkit => "\"$SPPKIT\"".into(),
            Shell::Python => "\"$PYTHON\"".into(),
        })
        .collect()
}

/// The `sbatch` command line of job `index`, with earlier jobs' ids as `$jobN`.
fn sbatch_line(jobs: &[Job], index: usize) -> String {
    let job = &jobs[index];
    let dependency = if job.after.is_empty() {
        String::new()
    } else {
        let ids: Vec<String> = job.after.iter().map(|i| format!("$job{}", i + 1)).collect();
        format!(" --dependency=afterok:{}", ids.join(":"))
    };
    format!("job{}=$(sbatch --parsable{dependency} {})", index + 1, shell_quote(&job.script_path))
}

/// The job scripts and the commands that would submit them.
pub fn dry_run(jobs: &[Job]) -> String {
    let mut text = String::new();
    for job in jobs {
        writeln!(text, "# {}\n{}", job.script_path.display(), job.script).ok();
    }
    writeln!(text, "# Submitted in this order:").ok();
    for index in 0..jobs.len() {
        writeln!(text, "{}", sbatch_line(jobs, index)).ok();
    }
    text
}

/// Writes the job scripts and submits them; returns the job ids, in order.
/// The ids go to `OUT/slurm/jobs.tsv` as they are given, also when a later
/// submission fails.
pub fn submit(pipeline: &Pipeline, jobs: &[Job]) -> Result<Vec<String>> {
    let folder = pipeline.out.join("slurm");
    std::fs::create_dir_all(folder.join("logs")).with_context(|| format!("cannot create {}", folder.display()))?;
    let mut ids: Vec<String> = Vec::new();
    let mut submitted: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let outcome = jobs.iter().try_for_each(|job| -> Result<()> {
        files::write(&job.script_path, &job.script)?;
        let mut sbatch = Command::new("sbatch");
        sbatch.arg("--parsable");
        if !job.after.is_empty() {
            let after: Vec<&str> = job.after.iter().map(|&i| ids[i].as_str()).collect();
            sbatch.arg(format!("--dependency=afterok:{}", after.join(":")));
        }
        let output = sbatch.arg(&job.script_path).output().context("cannot run sbatch (is Slurm installed?)")?;
        if !output.status.success() {
            bail!("sbatch {} failed: {}", job.script_path.display(), String::from_utf8_lossy(&output.stderr).trim());
        }
        // `--parsable` prints "ID" or "ID;CLUSTER".
        let text = String::from_utf8_lossy(&output.stdout);
        let id = text.trim().split(';').next().unwrap_or_default().to_string();
        if id.is_empty() {
            bail!("sbatch {} printed no job id", job.script_path.display());
        }
        submitted.entry(job.step.clone()).or_default().push(id.clone());
        ids.push(id);
        Ok(())
    });
    let mut record = read_record(pipeline);
    record.extend(submitted);
    let text: String = record.iter().map(|(step, ids)| format!("{step}\t{}\n", ids.join(" "))).collect();
    files::write(&record_path(pipeline), text)?;
    outcome.map(|()| ids)
}

fn record_path(pipeline: &Pipeline) -> PathBuf {
    pipeline.out.join("slurm").join("jobs.tsv")
}

/// The job ids last submitted for each step.
fn read_record(pipeline: &Pipeline) -> BTreeMap<String, Vec<String>> {
    let text = files::read_text_if_exists(&record_path(pipeline)).ok().flatten().unwrap_or_default();
    text.lines()
        .filter_map(|line| line.split_once('\t'))
        .map(|(step, ids)| (step.to_string(), ids.split_whitespace().map(str::to_string).collect()))
        .collect()
}

/// Each step's state: done on disk, or its jobs' Slurm states, or why not.
pub fn status(pipeline: &Pipeline, steps: &[Step]) -> Vec<(String, String)> {
    let record = read_record(pipeline);
    let queue = squeue_states();
    let done = stage::done_on_disk(steps);
    steps
        .iter()
        .zip(done)
        .map(|(step, done)| {
            let state = if done {
                "done".to_string()
            } else {
                match record.get(&step.name) {
                    None => "not done (not submitted)".to_string(),
                    Some(ids) => {
                        let states: Vec<String> = ids
                            .iter()
                            .map(|id| match queue.as_ref().map(|q| q.get(id)) {
                                Some(Some(state)) => format!("job {id} {}", state.to_lowercase()),
                                Some(None) => format!(
                                    "job {id} failed or cancelled (see {})",
                                    pipeline.out.join("slurm/logs").display()
                                ),
                                None => format!("job {id}, state unknown (squeue is not available)"),
                            })
                            .collect();
                        format!("not done: {}", states.join(", "))
                    }
                }
            };
            (step.name.clone(), state)
        })
        .collect()
}

/// The state of every job in the queue, by job id (an array's tasks under
/// the array's id); `None` where squeue cannot run.
fn squeue_states() -> Option<BTreeMap<String, String>> {
    let output = Command::new("squeue").args(["--noheader", "--format=%F %T"]).output().ok()?;
    if !output.status.success() {
        return None;
    }
    let text = String::from_utf8_lossy(&output.stdout);
    Some(
        text.lines()
            .filter_map(|line| line.split_once(' '))
            .map(|(id, state)| (id.to_string(), state.trim().to_string()))
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A line break in a value would become a shell line of the job script.
    #[test]
    fn cluster_values_that_would_leave_their_sbatch_line_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let load = |text: &str| {
            let path = dir.path().join("cluster.toml");
            std::fs::write(&path, text).unwrap();
            Cluster::load(&path).map_err(|err| format!("{err:#}"))
        };
        let injected = load("memory = \"16G\\nrm -rf $HOME\"\n").unwrap_err();
        assert!(injected.contains("memory") && injected.contains("one word"), "{injected}");
        let spaced = load("partition = \"cpu --wrap=id\"\n").unwrap_err();
        assert!(spaced.contains("partition"), "{spaced}");
        let extra = load("extra = [\"--qos=normal\\necho owned\"]\n").unwrap_err();
        assert!(extra.contains("extra") && extra.contains("one line"), "{extra}");
        assert!(load("extra = [\"echo owned\"]\n").unwrap_err().contains("sbatch option"));
        let fine = load("partition = \"cpu\"\nmemory = \"16G\"\nextra = [\"--qos=long --exclusive\"]\n").unwrap();
        assert_eq!(fine.memory.as_deref(), Some("16G"));
    }

    #[test]
    fn done_steps_are_not_submitted_and_jobs_wait_only_for_jobs_before_them() {
        let dir = tempfile::tempdir().unwrap();
        let pipeline = crate::tests::shipped("demo", dir.path());
        let steps = pipeline.steps(Path::new("pipelines/demo.toml")).unwrap();
        let cluster = Cluster { frames_per_task: Some(4), gpus: Some("gpu:1".into()), ..Cluster::default() };
        let jobs = plan(&pipeline, &steps, &cluster, Path::new("/bin/sppkit"), Path::new("/repo"));
        // Every render is an array and a job that marks it complete; every other step one job.
        assert_eq!(jobs.len(), steps.len() + pipeline.renders.len());
        assert!(jobs[0].script.contains("#SBATCH --array=0-3") && jobs[0].script.contains("--frames $start..$end"));
        assert!(jobs[1].script.contains("pipeline mark-complete --folder ") && jobs[1].after == [0]);
        for (index, job) in jobs.iter().enumerate() {
            assert!(job.after.iter().all(|&before| before < index), "{}", job.name);
            assert_eq!(job.script.contains("--gres=gpu:1"), job.step.starts_with("model "), "{}", job.name);
        }

        // Renders marked complete after their scene files were written are done.
        for render in &pipeline.renders {
            let complete = pipeline.out.join("frames").join(&render.name).join("complete");
            std::fs::create_dir_all(complete.parent().unwrap()).unwrap();
            std::fs::write(complete, "").unwrap();
        }
        let jobs = plan(&pipeline, &steps, &cluster, Path::new("/bin/sppkit"), Path::new("/repo"));
        assert_eq!(jobs.len(), steps.len() - pipeline.renders.len());
        assert!(jobs.iter().all(|job| !job.step.starts_with("render ")));
        assert!(jobs.iter().filter(|job| job.step.starts_with("data set ")).all(|job| job.after.is_empty()));
    }
}
