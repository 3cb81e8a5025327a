//! The `sppkit` command line: parses flags into the typed options of the
//! `orchestrate` crate, runs them with progress on the terminal, prints
//! their results, and maps failures to an exit status (2 for a wrong flag,
//! as clap does; 1 for anything else).

use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Parser;
use orchestrate::{commands, pipeline, slurm, specialize};

mod args;
mod terminal;

use args::{Cli, Command, DatasetCommand, PipelineCommand};
use terminal::Terminal;

fn main() -> ExitCode {
    terminal::quiet_device_probe_panics();
    let cli = Cli::parse();
    let quiet = cli.quiet;
    let outcome = match cli.command {
        Command::Render(args) => render(args, quiet),
        Command::Dataset(DatasetCommand::Build(args)) => {
            commands::DatasetBuild::from(args).run(&Terminal::new(quiet, "packing")).map(drop)
        }
        Command::Dataset(DatasetCommand::Stats(args)) => {
            commands::DatasetStats::from(args).run().map(|markdown| print!("{markdown}"))
        }
        Command::Dataset(DatasetCommand::Oidn(args)) => {
            commands::Prefilter::from(args).run(&Terminal::new(quiet, "OIDN"))
        }
        Command::Dataset(DatasetCommand::Accumulate(args)) => {
            commands::Accumulate::from(args).run(&Terminal::new(quiet, "accumulating")).map(drop)
        }
        Command::Metrics(args) => metrics(args),
        Command::Eval(args) => commands::Evaluate::from(args).run(&Terminal::new(quiet, "evaluating")),
        Command::Train(args) => commands::Train::from(args).run(&Terminal::new(quiet, "training")).map(drop),
        Command::Denoise(args) => commands::Denoise::from(args).run(&Terminal::new(quiet, "denoising")).map(drop),
        Command::Pipeline(PipelineCommand::Makefile(args)) => pipeline_makefile(args),
        Command::Pipeline(PipelineCommand::Slurm(args)) => pipeline_slurm(args),
        Command::Pipeline(PipelineCommand::Status(args)) => pipeline_status(args),
        Command::Pipeline(PipelineCommand::MarkComplete(args)) => orchestrate::stage::mark_complete(&args.folder),
        Command::Report(args) => commands::Report::from(args).run(&Terminal::new(quiet, "report")),
        Command::Specialize(args) => specialize(args, quiet),
        Command::Export(args) => commands::Export::from(args).run(&Terminal::new(quiet, "export")),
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

fn render(args: args::RenderArgs, quiet: bool) -> Result<()> {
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
    commands::Render::from(args).run(&Terminal::new(quiet, "rendering")).map(drop)
}

fn metrics(args: args::MetricsArgs) -> Result<()> {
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

fn specialize(args: args::SpecializeArgs, quiet: bool) -> Result<()> {
    let outcome = specialize::run(&args.into(), &Terminal::new(quiet, "specialize"))?;
    print!("{}", outcome.summary);
    if outcome.verdict == specialize::Verdict::Worse {
        bail!(
            "the specialised model is no better than its noisy input on the held-out frames (summary: {})",
            outcome.summary_path.display()
        );
    }
    Ok(())
}

fn pipeline_makefile(args: args::PipelineMakefileArgs) -> Result<()> {
    let pipeline = pipeline::Pipeline::load(&args.pipeline)?;
    pipeline.write_configs()?;
    let steps = pipeline.steps(&args.pipeline)?;
    check_commands(&steps).with_context(|| format!("{}: a generated rule is wrong", args.pipeline.display()))?;
    if let Some(parent) = args.out.parent() {
        std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
    }
    Ok(files::write(&args.out, pipeline.makefile_of(&steps, &args.pipeline))?)
}

fn pipeline_slurm(args: args::PipelineSlurmArgs) -> Result<()> {
    let pipeline = pipeline::Pipeline::load(&args.pipeline)?;
    let cluster = args.cluster.as_deref().map(slurm::Cluster::load).transpose()?.unwrap_or_default();
    if !args.dry_run {
        pipeline.write_configs()?;
    }
    let steps = pipeline.steps(&args.pipeline)?;
    check_commands(&steps).with_context(|| format!("{}: a generated command is wrong", args.pipeline.display()))?;
    let sppkit = std::env::current_exe().context("cannot find this program's path")?;
    let root = std::env::current_dir().context("cannot read the current folder")?;
    let jobs = slurm::plan(&pipeline, &steps, &cluster, &sppkit, &root);
    if jobs.is_empty() {
        eprintln!("every step of {} is done; nothing to submit", args.pipeline.display());
        return Ok(());
    }
    if args.dry_run {
        print!("{}", slurm::dry_run(&jobs));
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

fn pipeline_status(args: args::PipelineStatusArgs) -> Result<()> {
    let pipeline = pipeline::Pipeline::load(&args.pipeline)?;
    for (step, state) in slurm::status(&pipeline, &pipeline.steps(&args.pipeline)?) {
        println!("{step}: {state}");
    }
    Ok(())
}

/// Reads every sppkit command of the steps back with this program's own
/// flag parser, so that a value the pipeline gives that a flag refuses
/// (`spp = 0`) fails here and not at that step of a long `make`, and a
/// command that would read back as another fails too.
fn check_commands(steps: &[orchestrate::stage::Step]) -> Result<()> {
    use orchestrate::stage::Action;
    for step in steps {
        for action in &step.actions {
            let command = match action {
                Action::Sppkit(command) | Action::OidnScript { score: command, .. } => command,
                Action::RestartIfDone | Action::CreateTargetFolder => continue,
            };
            let argv = command.argv();
            let shown = argv.join(" ");
            let parsed = Cli::try_parse_from(std::iter::once("sppkit".to_string()).chain(argv))
                .map_err(|err| anyhow::anyhow!("`sppkit {shown}`: {}", err.render().to_string().trim()))?;
            if parsed.command.into_step_command().as_ref() != Some(command) {
                bail!("`sppkit {shown}` does not read back as the step's command {command:?}");
            }
        }
    }
    Ok(())
}

/// The steps of a shipped pipeline whose files would go under `out`.
#[cfg(test)]
fn shipped_steps(profile: &str, out: &std::path::Path) -> Vec<orchestrate::stage::Step> {
    let path = std::path::Path::new("pipelines").join(format!("{profile}.toml"));
    let mut pipeline = pipeline::Pipeline::load(&path).unwrap();
    pipeline.out = out.join(profile);
    pipeline.steps(&path).unwrap()
}

#[cfg(test)]
mod tests {
    use orchestrate::stage::Action;

    use super::*;

    #[test]
    fn every_command_of_every_shipped_pipeline_reads_back_with_the_command_line_parser() {
        for profile in ["demo", "quick", "study", "paper"] {
            let dir = tempfile::tempdir().unwrap();
            let steps = shipped_steps(profile, dir.path());
            check_commands(&steps).unwrap_or_else(|err| panic!("{profile}: {err:#}"));
        }
    }

    #[test]
    fn a_command_the_parser_refuses_is_caught_before_anything_runs() {
        let dir = tempfile::tempdir().unwrap();
        let mut steps = shipped_steps("demo", dir.path());
        let Action::Sppkit(commands::Command::Render(render)) = &mut steps[0].actions[0] else {
            panic!("the first step renders")
        };
        render.spp = 0;
        let err = format!("{:#}", check_commands(&steps).unwrap_err());
        assert!(err.contains("--spp") && err.contains("sppkit render --quiet --update --scene"), "{err}");
    }
}
