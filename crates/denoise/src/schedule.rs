//! The study's learning-rate schedule: ramped up tenfold geometrically over
//! the first 10 epochs, then decayed as 1/sqrt(t - 10).
//!
//! A shortened profile runs the same schedule on a compressed clock: with a
//! ramp-up of R epochs, each of its epochs counts as 10 / R of the study's, so
//! a model trained for E epochs with R = 10 E / 300 sees the study's 300-epoch
//! schedule from start to end, ramp-up and decay alike. The rate is evaluated
//! at every step, on the fraction of epochs done.
//!
//! [`Decay::Cosine`] replaces the decay with a half cosine from the peak to
//! zero over a run's epochs (after the ramp-up, where there is one): a short
//! fine-tuning then spends its steps near the peak instead of at a few
//! percent of it (docs/DESIGN.md, "Fine-tuning schedule").

use serde::{Deserialize, Serialize};

/// The study's ramp-up, in its epochs.
pub const STUDY_RAMP_UP_EPOCHS: f64 = 10.0;

fn study_ramp_up_epochs() -> f64 {
    STUDY_RAMP_UP_EPOCHS
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Schedule {
    /// The rate reached at the end of the ramp-up.
    pub learning_rate: f64,
    /// False for fine-tuning: start at the peak and decay from the first step.
    pub ramp_up: bool,
    /// This run's epochs that make the study's 10 of ramp-up; it sets the
    /// clock of the decay too.
    #[serde(default = "study_ramp_up_epochs")]
    pub ramp_up_epochs: f64,
    #[serde(default, skip_serializing_if = "Decay::is_study")]
    pub decay: Decay,
}

/// How the rate falls after the peak.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub enum Decay {
    /// The study's: peak / sqrt(t - 10), on the clock the ramp-up sets.
    #[default]
    InverseSquareRoot,
    /// peak x (1 + cos(pi x s / epochs)) / 2, s the epochs since the peak:
    /// zero after `epochs`.
    Cosine { epochs: f64 },
}

impl Decay {
    fn is_study(&self) -> bool {
        *self == Decay::InverseSquareRoot
    }
}

impl Schedule {
    /// The study's schedule at peak `learning_rate`.
    pub fn study(learning_rate: f64, ramp_up: bool) -> Self {
        Self { learning_rate, ramp_up, ramp_up_epochs: STUDY_RAMP_UP_EPOCHS, decay: Decay::InverseSquareRoot }
    }

    pub fn validate(&self) -> Result<(), String> {
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(format!("schedule.learning_rate {} must be positive", self.learning_rate));
        }
        if !(self.ramp_up_epochs.is_finite() && self.ramp_up_epochs > 0.0) {
            return Err(format!("schedule.ramp_up_epochs {} must be positive", self.ramp_up_epochs));
        }
        if let Decay::Cosine { epochs } = self.decay
            && !(epochs.is_finite() && epochs > 0.0)
        {
            return Err(format!("schedule.decay.cosine.epochs {epochs} must be positive"));
        }
        Ok(())
    }

    /// The learning rate after `epochs` epochs (fractional: epoch + batch /
    /// batches per epoch), on the study's clock t = epochs x 10 / R:
    /// peak x 10^((t - 10) / 10) for t < 10, then peak / sqrt(max(1, t - 10)),
    /// so the decay starts at the peak (1/sqrt(0) is not a rate). Without
    /// ramp-up: peak / sqrt(max(1, t)).
    pub fn learning_rate(&self, epochs: f64) -> f64 {
        let peak = self.learning_rate;
        if let Decay::Cosine { epochs: length } = self.decay {
            let ramp = if self.ramp_up { self.ramp_up_epochs } else { 0.0 };
            if epochs < ramp {
                return peak * 10f64.powf(epochs / ramp - 1.0);
            }
            let progress = ((epochs - ramp) / length).min(1.0);
            return peak * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos());
        }
        let t = epochs * STUDY_RAMP_UP_EPOCHS / self.ramp_up_epochs;
        if !self.ramp_up {
            return peak / t.max(1.0).sqrt();
        }
        if t < STUDY_RAMP_UP_EPOCHS {
            peak * 10f64.powf((t - STUDY_RAMP_UP_EPOCHS) / STUDY_RAMP_UP_EPOCHS)
        } else {
            peak / (t - STUDY_RAMP_UP_EPOCHS).max(1.0).sqrt()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * b.abs()
    }

    #[test]
    fn ramps_up_tenfold_then_decays_as_inverse_square_root() {
        let schedule = Schedule::study(1e-3, true);
        assert!(close(schedule.learning_rate(0.0), 1e-4));
        assert!(close(schedule.learning_rate(5.0), 1e-3 / 10f64.sqrt()));
        assert!(close(schedule.learning_rate(10.0), 1e-3));
        assert!(close(schedule.learning_rate(11.0), 1e-3));
        assert!(close(schedule.learning_rate(100.0), 1e-3 / 90f64.sqrt()));
        for epoch in 0..10 {
            let ratio = schedule.learning_rate(f64::from(epoch + 1)) / schedule.learning_rate(f64::from(epoch));
            assert!(close(ratio, 10f64.powf(0.1)), "epoch {epoch}: ratio {ratio}");
        }
    }

    #[test]
    fn a_compressed_clock_runs_the_study_schedule_in_fewer_epochs() {
        let study = Schedule::study(3e-4, true);
        // 30 epochs playing the study's 300.
        let short = Schedule { ramp_up_epochs: 1.0, ..study.clone() };
        for t in [0.0, 0.25, 0.5, 1.0, 1.1, 2.0, 17.3, 30.0] {
            assert!(close(short.learning_rate(t), study.learning_rate(10.0 * t)), "epoch {t}");
        }
        assert!(close(short.learning_rate(30.0), 3e-4 / 290f64.sqrt()));
        let finetune = Schedule { ramp_up: false, ..short };
        assert!(close(finetune.learning_rate(0.05), 3e-4));
        assert!(close(finetune.learning_rate(0.4), 3e-4 / 2.0));
    }

    #[test]
    fn a_cosine_decay_falls_from_the_peak_to_zero_over_its_epochs() {
        let cosine = Schedule { decay: Decay::Cosine { epochs: 30.0 }, ..Schedule::study(1e-4, false) };
        assert!(close(cosine.learning_rate(0.0), 1e-4));
        assert!(close(cosine.learning_rate(15.0), 0.5e-4));
        assert!(close(cosine.learning_rate(10.0), 1e-4 * 0.75));
        assert!(cosine.learning_rate(30.0).abs() < 1e-20 && cosine.learning_rate(40.0).abs() < 1e-20);
        // After a ramp-up of 2 epochs, from a tenth of the peak.
        let ramped = Schedule { ramp_up: true, ramp_up_epochs: 2.0, ..cosine };
        assert!(close(ramped.learning_rate(0.0), 1e-5));
        assert!(close(ramped.learning_rate(1.0), 1e-4 / 10f64.sqrt()));
        assert!(close(ramped.learning_rate(2.0), 1e-4));
        assert!(close(ramped.learning_rate(17.0), 0.5e-4));
        let text = toml::to_string(&cosine).unwrap();
        assert_eq!(toml::from_str::<Schedule>(&text).unwrap(), cosine, "{text}");
        assert!(!toml::to_string(&Schedule::study(1e-4, false)).unwrap().contains("decay"));
    }

    #[test]
    fn fine_tuning_starts_at_the_peak() {
        let schedule = Schedule::study(2e-4, false);
        assert!(close(schedule.learning_rate(0.0), 2e-4));
        assert!(close(schedule.learning_rate(1.0), 2e-4));
        assert!(close(schedule.learning_rate(4.0), 1e-4));
        assert!(close(schedule.learning_rate(100.0), 2e-5));
    }
}
