//! `sppkit report`: gathers a pipeline's results for `eval::report` and says
//! whether each of the study's findings holds on them.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use eval::report::{Entry, MeanScores, ReportInput, read_curves, read_mean_scores};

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
    let mut scores = HashMap::new();
    for entry in entries.iter().filter(|e| e.evaluation.exists()) {
        scores.insert(entry.name.clone(), read_mean_scores(&entry.evaluation)?);
    }
    let mut late_spread = HashMap::new();
    for entry in &entries {
        if let Some(curves) = entry.curves.as_ref().filter(|c| c.exists()) {
            late_spread.insert(entry.name.clone(), late_psnr_spread(&read_curves(curves)?));
        }
    }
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
        findings: findings(&scores, &late_spread),
        table_notes,
    };
    Ok(eval::report::write(&input, out)?)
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

/// Standard deviation of validation PSNR over the last fifth of training (at
/// least its last two epochs): how much a run still moves from epoch to epoch.
fn late_psnr_spread(curves: &[eval::report::CurvePoint]) -> f64 {
    let epochs = (curves.len() / 5).max(2).min(curves.len());
    let late: Vec<f64> = curves[curves.len() - epochs..].iter().map(|p| p.psnr).filter(|v| v.is_finite()).collect();
    if late.len() < 2 {
        return f64::NAN;
    }
    let mean = late.iter().sum::<f64>() / late.len() as f64;
    (late.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (late.len() - 1) as f64).sqrt()
}

/// Differences in PSNR below this are "little" (the study called 0.3-0.6 dB
/// differences small).
const SMALL_DB: f64 = 0.5;

/// The model trained with the same recipe as `lhdr-1spp` and another seed.
const SECOND_SEED: &str = "lhdr-1spp-seed2";

/// The study's four findings, each checked against these scores where the
/// models it needs were trained. A comparison is decided only when its effect
/// exceeds the run-to-run spread: the larger of the PSNR difference between
/// two seeds of one recipe and the late-training spread of either model.
fn findings(scores: &HashMap<String, MeanScores>, late_spread: &HashMap<String, f64>) -> Vec<String> {
    let psnr = |name: &str| scores.get(name).map(|s| s.psnr);
    let seed_spread = match (psnr("lhdr-1spp"), psnr(SECOND_SEED)) {
        (Some(a), Some(b)) => (a - b).abs(),
        _ => 0.0,
    };
    let spread = |names: &[&str]| -> f64 {
        names.iter().filter_map(|n| late_spread.get(*n)).filter(|v| v.is_finite()).fold(seed_spread, |a, &b| a.max(b))
    };
    // "holds" when `effect` beats the spread in the finding's direction, "does
    // not hold" when it loses by more than the spread, else undecided.
    let beats = |effect: f64, spread: f64| {
        if effect > spread {
            "holds"
        } else if effect < -spread {
            "does not hold"
        } else {
            "undecided (within the spread)"
        }
    };
    // "Adds little" holds when even gain + spread stays under SMALL_DB.
    let little = |gain: f64, spread: f64| {
        if gain + spread < SMALL_DB {
            "holds"
        } else if gain - spread > SMALL_DB {
            "does not hold"
        } else {
            "undecided (within the spread)"
        }
    };
    let mut findings = Vec::new();
    if let (Some(noisy), Some(l1), Some(hdr)) = (psnr("lhdr-1spp"), psnr("l1-nonlinear"), psnr("lhdr-linear")) {
        let best_clean = l1.max(hdr);
        let s = spread(&["lhdr-1spp", "l1-nonlinear", "lhdr-linear"]);
        findings.push(format!(
            "1. A scene-specialised model trained on noisy targets can beat a clean-target model trained on other scenes: {} \
             (LHDR 1 spp target {noisy:.2} dB vs the better clean-target model {best_clean:.2} dB: {:+.2} dB; spread {s:.2} dB).",
            beats(noisy - best_clean, s),
            noisy - best_clean
        ));
    }
    if let (Some(noisy), Some(pretrained)) = (psnr("lhdr-1spp"), psnr("lhdr-4000-1spp")) {
        let late = |name: &str| {
            late_spread.get(name).filter(|v| v.is_finite()).map_or("n/a".to_string(), |v| format!("{v:.2}"))
        };
        let s = spread(&["lhdr-1spp", "lhdr-4000-1spp"]);
        findings.push(format!(
            "2. Clean pretraining fixes the instability of noisy-only training: {} (4000 spp + 1 spp target {pretrained:.2} dB \
             vs 1 spp target {noisy:.2} dB: {:+.2} dB; spread {s:.2} dB; validation PSNR over the last fifth of training \
             moves by {} vs {} dB).",
            beats(pretrained - noisy, s),
            pretrained - noisy,
            late("lhdr-4000-1spp"),
            late("lhdr-1spp")
        ));
    }
    if let (Some(short), Some(long)) = (psnr("lhdr-1spp"), psnr("lhdr-1000-1spp")) {
        let s = spread(&["lhdr-1spp", "lhdr-1000-1spp"]);
        findings.push(format!(
            "3. More frames (the #1000 model) add little: {} ({long:.2} dB vs {short:.2} dB: {:+.2} dB; spread {s:.2} dB; \
             it holds when the gain plus the spread is under {SMALL_DB} dB).",
            little(long - short, s),
            long - short
        ));
    }
    if let (Some(one), Some(eight)) = (psnr("lhdr-4000-1spp"), psnr("lhdr-4000-8spp")) {
        let s = spread(&["lhdr-4000-1spp", "lhdr-4000-8spp"]);
        findings.push(format!(
            "4. 8 spp targets add little over 1 spp targets after clean pretraining: {} ({eight:.2} dB vs {one:.2} dB: \
             {:+.2} dB; spread {s:.2} dB; it holds when the gain plus the spread is under {SMALL_DB} dB).",
            little(eight - one, s),
            eight - one
        ));
    }
    if let (Some(a), Some(b)) = (psnr("lhdr-1spp"), psnr(SECOND_SEED)) {
        findings.push(format!(
            "Run-to-run spread: the LHDR 1 spp target recipe scores {a:.2} dB with seed 1 and {b:.2} dB with seed 2 \
             ({seed_spread:.2} dB apart)."
        ));
    }
    findings
}
