//! `sppkit report`: where a pipeline's results are, for the `report` crate.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use report::{Entry, ReportInput};

use crate::pipeline::Pipeline;

pub fn write(pipeline: &Pipeline, out: &Path) -> Result<PathBuf> {
    let mut entries = vec![Entry {
        name: "no-denoising".into(),
        label: "No denoising (1 spp input)".into(),
        evaluation: pipeline.eval_file("no-denoising"),
        curves: None,
        denoised: None,
        study: pipeline.evaluation.study_no_denoising,
    }];
    for model in &pipeline.models {
        entries.push(Entry {
            name: model.name.clone(),
            label: model.label.clone(),
            evaluation: pipeline.eval_file(&model.name),
            curves: Some(pipeline.model_dir(&model.name).join("curves.csv")),
            denoised: Some(pipeline.denoised_dir(&model.name)),
            study: model.study,
        });
    }
    let mut table_notes = Vec::new();
    match oidn_row(pipeline)? {
        OidnRow::Scored(entry) => entries.push(entry),
        OidnRow::Absent(note) => table_notes.push(note),
    }
    let findings = report::findings(&entries)?;
    let input = ReportInput {
        title: format!("sppkit: the {} pipeline", pipeline.name),
        description: pipeline.description.clone(),
        table1_dir: pipeline.table1_dir(),
        entries,
        figures: pipeline.figures.iter().map(|f| (f.title.clone(), f.models.clone())).collect(),
        validation_input: pipeline.data_dir(&pipeline.evaluation.input),
        validation_target: pipeline.data_dir(&pipeline.evaluation.target),
        figure_frame: pipeline.evaluation.figure_frame,
        figure_crop: pipeline.evaluation.figure_crop,
        findings,
        table_notes,
    };
    Ok(report::write(&input, out)?)
}

/// OIDN's row of Table 2, or the note that says why there is none.
enum OidnRow {
    Scored(Entry),
    Absent(String),
}

/// `sppkit eval --outputs` wrote OIDN's scores, or the pipeline recorded that
/// OIDN was skipped, or it has not run yet.
fn oidn_row(pipeline: &Pipeline) -> Result<OidnRow> {
    let evaluation = pipeline.oidn_eval_file();
    let Ok(text) = std::fs::read_to_string(&evaluation) else {
        return Ok(OidnRow::Absent("OIDN: not evaluated yet.".into()));
    };
    let json: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not the JSON `sppkit eval` writes", evaluation.display()))?;
    if let Some(reason) = json.get("skipped").and_then(|r| r.as_str()) {
        return Ok(OidnRow::Absent(format!(
            "OIDN: skipped ({reason}; `pip install numpy pyoidn`, then delete {} and rerun).",
            evaluation.display()
        )));
    }
    let timing_path = pipeline.denoised_dir("oidn").join("timing.json");
    let timing: serde_json::Value = std::fs::read_to_string(&timing_path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .with_context(|| format!("{}: missing or not JSON", timing_path.display()))?;
    let denoiser = timing["denoiser"].as_str().unwrap_or("OIDN");
    let milliseconds = timing["seconds_per_frame"].as_f64().unwrap_or(f64::NAN) * 1e3;
    Ok(OidnRow::Scored(Entry {
        name: "oidn".into(),
        label: format!("{denoiser}, prebuilt weights, albedo + normal, high quality ({milliseconds:.0} ms/frame)"),
        evaluation,
        curves: None,
        denoised: None,
        study: None,
    }))
}
