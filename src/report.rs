//! `sppkit report`: gathers a pipeline's results for `eval::report` and says
//! whether each of the study's findings holds on them.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::Result;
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
    let mut scores = HashMap::new();
    for entry in entries.iter().filter(|e| e.evaluation.exists()) {
        scores.insert(entry.name.clone(), read_mean_scores(&entry.evaluation)?);
    }
    let mut instability = HashMap::new();
    for entry in &entries {
        if let Some(curves) = entry.curves.as_ref().filter(|c| c.exists()) {
            instability.insert(entry.name.clone(), late_psnr_spread(&read_curves(curves)?));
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
        findings: findings(&scores, &instability),
    };
    Ok(eval::report::write(&input, out)?)
}

/// Standard deviation of validation PSNR over the last half of training: how
/// unstable a run was.
fn late_psnr_spread(curves: &[eval::report::CurvePoint]) -> f64 {
    let late: Vec<f64> = curves[curves.len() / 2..].iter().map(|p| p.psnr).filter(|v| v.is_finite()).collect();
    if late.len() < 2 {
        return f64::NAN;
    }
    let mean = late.iter().sum::<f64>() / late.len() as f64;
    (late.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (late.len() - 1) as f64).sqrt()
}

/// Differences in PSNR below this are "little" (the study called 0.3-0.6 dB
/// differences small).
const SMALL_DB: f64 = 0.5;

/// The study's four findings, each checked against these scores where the
/// models it needs were trained.
fn findings(scores: &HashMap<String, MeanScores>, spread: &HashMap<String, f64>) -> Vec<String> {
    let psnr = |name: &str| scores.get(name).map(|s| s.psnr);
    let mut findings = Vec::new();
    let holds = |yes: bool| if yes { "holds" } else { "does not hold" };
    if let (Some(noisy), Some(l1), Some(hdr)) = (psnr("lhdr-1spp"), psnr("l1-nonlinear"), psnr("lhdr-linear")) {
        let best_clean = l1.max(hdr);
        findings.push(format!(
            "1. A scene-specialised model trained on noisy targets can beat a clean-target model trained on other scenes: {} \
             (LHDR 1 spp target {noisy:.2} dB vs the better clean-target model {best_clean:.2} dB).",
            holds(noisy > best_clean)
        ));
    }
    if let (Some(noisy), Some(pretrained)) = (psnr("lhdr-1spp"), psnr("lhdr-4000-1spp")) {
        let spread_of = |name: &str| spread.get(name).map_or("n/a".to_string(), |v| format!("{v:.2}"));
        findings.push(format!(
            "2. Clean pretraining fixes the instability of noisy-only training: {} (4000 spp + 1 spp target {pretrained:.2} dB \
             vs 1 spp target {noisy:.2} dB; spread of validation PSNR over the second half of training {} vs {} dB).",
            holds(pretrained > noisy),
            spread_of("lhdr-4000-1spp"),
            spread_of("lhdr-1spp")
        ));
    }
    if let (Some(short), Some(long)) = (psnr("lhdr-1spp"), psnr("lhdr-1000-1spp")) {
        findings.push(format!(
            "3. More frames (the #1000 model) add little: {} ({long:.2} dB vs {short:.2} dB: {:+.2} dB; it holds when the gain is under {SMALL_DB} dB).",
            holds(long - short < SMALL_DB),
            long - short
        ));
    }
    if let (Some(one), Some(eight)) = (psnr("lhdr-4000-1spp"), psnr("lhdr-4000-8spp")) {
        findings.push(format!(
            "4. 8 spp targets add little over 1 spp targets after clean pretraining: {} ({eight:.2} dB vs {one:.2} dB: {:+.2} dB; it holds when the gain is under {SMALL_DB} dB).",
            holds(eight - one < SMALL_DB),
            eight - one
        ));
    }
    findings
}
