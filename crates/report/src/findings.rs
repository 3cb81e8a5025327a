//! Whether each of the study's findings holds on a set of results.

use std::collections::HashMap;

use denoise::model_dir::read_curves;
use eval::Evaluation;

use crate::{CurvePoint, Entry, ReportError, curve_points};

/// Standard deviation of validation PSNR over the last fifth of training (at
/// least its last two epochs): how much a run still moves from epoch to epoch.
fn late_psnr_spread(curves: &[CurvePoint]) -> f64 {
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

/// The study's four findings, each checked against the scores of the
/// entries (by the names the shipped pipelines give the study's models) where
/// the models it needs were trained and evaluated. A comparison is decided
/// only when its effect exceeds the run-to-run spread: the larger of the PSNR
/// difference between two seeds of one recipe and the late-training spread of
/// either model.
pub fn findings(entries: &[Entry]) -> Result<Vec<String>, ReportError> {
    let mut scores = HashMap::new();
    let mut late_spread = HashMap::new();
    for entry in entries {
        if entry.evaluation.exists() {
            scores.insert(entry.name.as_str(), Evaluation::read(&entry.evaluation)?.mean.psnr);
        }
        if let Some(curves) = entry.curves.as_ref().filter(|c| c.exists()) {
            late_spread.insert(entry.name.as_str(), late_psnr_spread(&curve_points(&read_curves(curves)?)));
        }
    }
    Ok(study_findings(&scores, &late_spread))
}

fn study_findings(scores: &HashMap<&str, f64>, late_spread: &HashMap<&str, f64>) -> Vec<String> {
    let psnr = |name: &str| scores.get(name).copied();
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
            "3. More frames (the 1000-frame model) add little: {} ({long:.2} dB vs {short:.2} dB: {:+.2} dB; spread {s:.2} dB; \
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
