//! Steps, and the one notion of a step being done, shared by make's rules,
//! the Slurm jobs and `specialize`.
//!
//! A step makes one target file from its inputs by a list of typed
//! [`Action`]s. It is done when its target is there, newer than every input,
//! the steps that make its inputs are done (make's rule), and the target
//! still stands for its outputs: a `complete` mark lists the size of every
//! file of its folder ([`mark_complete`]), and a folder that lost or cut
//! short one of them is not done ([`intact`]). The Makefile and the Slurm
//! writers turn the actions into shell lines ([`Action::shell`]); `specialize`
//! runs them in this process ([`run_step`]).

use std::collections::BTreeMap;
use std::ops::Range;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use progress::Progress;

use crate::commands::Command;

/// One step: the file it makes, the files it needs, and what makes it.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// What it is, for people and job names: "render classroom-1spp".
    pub name: String,
    /// The file whose presence, newer than every input, says the step is done.
    pub target: PathBuf,
    pub inputs: Vec<PathBuf>,
    pub actions: Vec<Action>,
    /// A render's frames, which a cluster job splits into shards: its render
    /// runs once per shard, the other actions once after all shards.
    pub frames: Option<Range<u32>>,
}

/// What a step does, in order.
#[derive(Clone, Debug, PartialEq)]
pub enum Action {
    /// A sppkit command.
    Sppkit(Command),
    /// Removes the target's folder where the target is there: a finished
    /// step that runs again (an input changed) starts afresh, where one that
    /// was interrupted (no target yet) resumes.
    RestartIfDone,
    /// Creates the folder the target goes into (for a step whose last action
    /// is not a sppkit command, which creates its own).
    CreateTargetFolder,
    /// OIDN over the `input` data set through `bench/oidn_denoise.py` into
    /// `out`, then `score` of its outputs. Where the script exits 75 (numpy
    /// or pyoidn is not installed) the target records the step as skipped.
    OidnScript { input: PathBuf, out: PathBuf, score: Command },
}

/// The exit status with which `bench/oidn_denoise.py` says OIDN is not installed.
pub const OIDN_SCRIPT_UNAVAILABLE: i32 = 75;

/// A part of a shell line: text, or the program a writer names its own way
/// (make's `$(SPPKIT)`, a job script's `"$SPPKIT"`).
#[derive(Clone, Debug, PartialEq)]
pub enum Shell {
    Text(String),
    Sppkit,
    Python,
}

impl Action {
    /// The shell line of this action of `step`, with a render's frames
    /// written as `frames` where given (a Slurm job's shard).
    pub fn shell(&self, step: &Step, frames: Option<&str>) -> Vec<Shell> {
        let target_dir = shell_quote(step.target.parent().unwrap_or(Path::new(".")));
        let sppkit = |command: &Command| {
            let argv = frames.and_then(|frames| command.render_argv_with_frames(frames)).unwrap_or(command.argv());
            let quoted: Vec<String> = argv.iter().map(|word| quote_word(word, frames)).collect();
            vec![Shell::Sppkit, Shell::Text(format!(" {}", quoted.join(" ")))]
        };
        match self {
            Action::Sppkit(command) => sppkit(command),
            Action::RestartIfDone => {
                vec![Shell::Text(format!("if [ -e {} ]; then rm -rf {target_dir}; fi", shell_quote(&step.target)))]
            }
            Action::CreateTargetFolder => vec![Shell::Text(format!("mkdir -p {target_dir}"))],
            Action::OidnScript { input, out, score } => {
                let target = shell_quote(&step.target);
                let mut line = vec![
                    Shell::Text("status=0; ".into()),
                    Shell::Python,
                    Shell::Text(format!(
                        " bench/oidn_denoise.py --input {} --out {} || status=$?; \\\n\tif [ $status -eq \
                         {OIDN_SCRIPT_UNAVAILABLE} ]; then echo '{{\"skipped\": \"numpy or pyoidn is not \
                         installed\"}}' > {target}.partial && mv {target}.partial {target}; \\\n\telif [ $status \
                         -ne 0 ]; then exit $status; \\\n\telse ",
                        shell_quote(input),
                        shell_quote(out)
                    )),
                ];
                line.extend(sppkit(score));
                line.push(Shell::Text("; fi".into()));
                line
            }
        }
    }

    /// Whether make leaves the line unechoed: bookkeeping, not the work.
    pub fn quiet_in_make(&self) -> bool {
        !matches!(self, Action::Sppkit(command) if !matches!(command, Command::MarkComplete(_)))
    }

    /// Runs it in this process, for `step`.
    pub fn run(&self, step: &Step, progress: &dyn Progress) -> Result<()> {
        match self {
            Action::Sppkit(command) => command.run(progress),
            Action::RestartIfDone => {
                let folder = step.target.parent().unwrap_or(Path::new("."));
                if step.target.exists() {
                    std::fs::remove_dir_all(folder)
                        .with_context(|| format!("cannot remove {} to make it again", folder.display()))?;
                }
                Ok(())
            }
            Action::CreateTargetFolder => {
                let folder = step.target.parent().unwrap_or(Path::new("."));
                std::fs::create_dir_all(folder).with_context(|| format!("cannot create {}", folder.display()))
            }
            Action::OidnScript { .. } => {
                anyhow::bail!("step {}: OIDN's script runs from the Makefile and Slurm jobs only", step.name)
            }
        }
    }
}

/// A word of a command line as the shell reads it back; a shard's frames
/// (shell text such as `$start..$end`) as they are.
fn quote_word(word: &str, frames: Option<&str>) -> String {
    if Some(word) == frames { word.to_string() } else { shell_quote(Path::new(word)) }
}

/// A path as one shell word.
pub fn shell_quote(path: &Path) -> String {
    let text = path.display().to_string();
    if !text.is_empty() && text.chars().all(|c| c.is_ascii_alphanumeric() || "/._-+=:,".contains(c)) {
        text
    } else {
        format!("'{}'", text.replace('\'', "'\\''"))
    }
}

/// Runs a step's actions in order, in this process.
pub fn run_step(step: &Step, progress: &dyn Progress) -> Result<()> {
    step.actions.iter().try_for_each(|action| action.run(step, progress))
}

/// The file that marks a folder's step complete.
pub fn complete(folder: &Path) -> PathBuf {
    folder.join("complete")
}

/// Marks `folder` complete, listing the size of every file it holds, so that
/// a later run can tell a folder that lost or cut short a file from a
/// finished one.
pub fn mark_complete(folder: &Path) -> Result<()> {
    let listing: String = folder_files(folder)?.iter().map(|(name, size)| format!("{size} {name}\n")).collect();
    Ok(files::write(&complete(folder), listing)?)
}

/// The files under `folder` (but its `complete` mark), by path relative to
/// it, with their sizes.
fn folder_files(folder: &Path) -> Result<Vec<(String, u64)>> {
    let mark = complete(folder);
    let mut found = Vec::new();
    for path in files_under(folder)?.into_iter().filter(|path| *path != mark) {
        let size = path.metadata().with_context(|| format!("cannot read {}", path.display()))?.len();
        found.push((path.strip_prefix(folder).unwrap_or(&path).to_string_lossy().into_owned(), size));
    }
    Ok(found)
}

/// Whether a step's target still stands for its outputs: every file a
/// `complete` mark lists is there with its size, a data set opens.
pub fn intact(target: &Path) -> bool {
    let (Some(dir), Some(name)) = (target.parent(), target.file_name()) else { return true };
    if name == "complete" {
        let Ok(listing) = std::fs::read_to_string(target) else { return false };
        listing.lines().all(|line| {
            line.split_once(' ')
                .is_some_and(|(size, file)| dir.join(file).metadata().is_ok_and(|m| size.parse() == Ok(m.len())))
        })
    } else if name == dataset::MANIFEST {
        dataset::Dataset::open(dir).is_ok()
    } else {
        true
    }
}

/// Whether each step, in the order they run, is done on disk: its target is
/// there, newer than each of its inputs, [`intact`], and the steps that make
/// its inputs are done.
pub fn done_on_disk(steps: &[Step]) -> Vec<bool> {
    let modified = |path: &Path| path.metadata().and_then(|m| m.modified()).ok();
    let mut done: BTreeMap<&Path, bool> = BTreeMap::new();
    steps
        .iter()
        .map(|step| {
            let target = modified(&step.target);
            let inputs_done = step.inputs.iter().all(|input| done.get(input.as_path()).copied().unwrap_or(true));
            let newer = |input: &PathBuf| modified(input).is_none_or(|time| target.is_some_and(|t| t >= time));
            let is_done = target.is_some() && inputs_done && step.inputs.iter().all(newer) && intact(&step.target);
            done.insert(&step.target, is_done);
            is_done
        })
        .collect()
}

/// The files a scene is made of: the scene file or every file of its folder.
pub fn scene_files(scene: &Path) -> Result<Vec<PathBuf>> {
    if scene.is_file() {
        return Ok(vec![scene.to_path_buf()]);
    }
    let files = files_under(scene)?;
    if files.is_empty() {
        anyhow::bail!("{}: the scene folder is empty", scene.display());
    }
    Ok(files)
}

/// Every file under `folder`, in its subfolders too, sorted.
pub fn files_under(folder: &Path) -> Result<Vec<PathBuf>> {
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

/// Writes `text` to `path` unless it holds that text already (so that make
/// sees no change).
pub fn write_if_changed(path: &Path, text: &str) -> Result<()> {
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

    fn step(target: &Path, inputs: &[&Path]) -> Step {
        Step {
            name: "a step".into(),
            target: target.to_path_buf(),
            inputs: inputs.iter().map(|p| p.to_path_buf()).collect(),
            actions: Vec::new(),
            frames: None,
        }
    }

    /// make's rule, and a `complete` mark that lists what a folder held.
    #[test]
    fn a_step_is_done_when_its_target_is_newer_intact_and_its_inputs_steps_are_done() {
        let dir = tempfile::tempdir().unwrap();
        let (input, folder) = (dir.path().join("input.txt"), dir.path().join("frames"));
        std::fs::write(&input, "scene").unwrap();
        let made = step(&complete(&folder), &[&input]);
        let after = step(&dir.path().join("after.txt"), &[&complete(&folder)]);
        assert_eq!(done_on_disk(&[made.clone(), after.clone()]), [false, false]);

        std::fs::create_dir_all(folder.join("sub")).unwrap();
        std::fs::write(folder.join("sub/frame.exr"), "1234").unwrap();
        mark_complete(&folder).unwrap();
        assert_eq!(std::fs::read_to_string(complete(&folder)).unwrap(), "4 sub/frame.exr\n");
        std::fs::write(dir.path().join("after.txt"), "").unwrap();
        assert_eq!(done_on_disk(&[made.clone(), after.clone()]), [true, true]);

        // A listed file cut short: the step, and the one after it, are not done.
        std::fs::write(folder.join("sub/frame.exr"), "12").unwrap();
        assert_eq!(done_on_disk(&[made.clone(), after.clone()]), [false, false]);
        std::fs::write(folder.join("sub/frame.exr"), "1234").unwrap();
        // An input newer than the target.
        std::thread::sleep(std::time::Duration::from_millis(20));
        std::fs::write(&input, "scene, edited").unwrap();
        assert_eq!(done_on_disk(&[made, after]), [false, false]);
    }

    #[test]
    fn actions_run_in_process_as_their_shell_lines_say() {
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("model");
        let mut made = step(&complete(&folder), &[]);
        made.actions = vec![Action::RestartIfDone, Action::CreateTargetFolder];
        std::fs::create_dir_all(&folder).unwrap();
        std::fs::write(folder.join("old.bpk"), "").unwrap();
        run_step(&made, &progress::Silent).unwrap();
        assert!(folder.join("old.bpk").exists(), "an unfinished step resumes");
        mark_complete(&folder).unwrap();
        run_step(&made, &progress::Silent).unwrap();
        assert!(folder.is_dir() && !folder.join("old.bpk").exists(), "a finished step starts afresh");
        let line = made.actions[0].shell(&made, None);
        let Shell::Text(text) = &line[0] else { panic!("{line:?}") };
        assert_eq!(text, &format!("if [ -e {} ]; then rm -rf {}; fi", complete(&folder).display(), folder.display()));
    }

    #[test]
    fn words_that_the_shell_would_split_or_expand_are_quoted() {
        assert_eq!(shell_quote(Path::new("out/frames/a-1spp")), "out/frames/a-1spp");
        assert_eq!(shell_quote(Path::new("my scenes/it's")), "'my scenes/it'\\''s'");
        assert_eq!(shell_quote(Path::new("$HOME")), "'$HOME'");
        assert_eq!(shell_quote(Path::new("")), "''");
        assert_eq!(quote_word("$start..$end", Some("$start..$end")), "$start..$end");
    }
}
