//! The study's learning-rate schedule: ramped up tenfold geometrically over
//! the first 10 epochs, then decayed as 1/sqrt(t - 10).

use serde::{Deserialize, Serialize};

pub const RAMP_UP_EPOCHS: u32 = 10;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Schedule {
    /// The rate reached at the end of the ramp-up.
    pub learning_rate: f64,
    /// False for fine-tuning: start at the peak and decay from the first epoch.
    pub ramp_up: bool,
}

impl Schedule {
    /// The learning rate of epoch `epoch` (0-based).
    ///
    /// With ramp-up: peak * 10^((epoch - 10) / 10) before epoch 10, then
    /// peak / sqrt(max(1, epoch - 10)), so epochs 10 and 11 both run at the
    /// peak (1/sqrt(0) is not a rate). Without: peak / sqrt(max(1, epoch)).
    pub fn learning_rate(&self, epoch: u32) -> f64 {
        let peak = self.learning_rate;
        if !self.ramp_up {
            return peak / f64::from(epoch.max(1)).sqrt();
        }
        if epoch < RAMP_UP_EPOCHS {
            peak * 10f64.powf((f64::from(epoch) - f64::from(RAMP_UP_EPOCHS)) / f64::from(RAMP_UP_EPOCHS))
        } else {
            peak / f64::from((epoch - RAMP_UP_EPOCHS).max(1)).sqrt()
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
        let schedule = Schedule { learning_rate: 1e-3, ramp_up: true };
        assert!(close(schedule.learning_rate(0), 1e-4));
        assert!(close(schedule.learning_rate(5), 1e-3 / 10f64.sqrt()));
        assert!(close(schedule.learning_rate(10), 1e-3));
        assert!(close(schedule.learning_rate(11), 1e-3));
        assert!(close(schedule.learning_rate(100), 1e-3 / 90f64.sqrt()));
        for epoch in 0..RAMP_UP_EPOCHS {
            let ratio = schedule.learning_rate(epoch + 1) / schedule.learning_rate(epoch);
            assert!(close(ratio, 10f64.powf(0.1)), "epoch {epoch}: ratio {ratio}");
        }
    }

    #[test]
    fn fine_tuning_starts_at_the_peak() {
        let schedule = Schedule { learning_rate: 2e-4, ramp_up: false };
        assert!(close(schedule.learning_rate(0), 2e-4));
        assert!(close(schedule.learning_rate(1), 2e-4));
        assert!(close(schedule.learning_rate(4), 1e-4));
        assert!(close(schedule.learning_rate(100), 2e-5));
    }
}
