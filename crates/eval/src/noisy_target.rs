//! Scores without a clean reference: a denoiser's output against a second,
//! independently seeded noisy render of the same frames (the study's
//! Noise2Noise setting, used for validation).
//!
//! With target b = c + n, where c is the clean image and the noise n has zero
//! mean and is independent of the output f (which saw only the other copy a),
//! E[(f - b)^2] = E[(f - c)^2] + Var(n). The variance does not depend on the
//! denoiser, so this error ranks denoisers as the error against c would, in
//! expectation. That holds in linear radiance only: after a tonemap T,
//! E[T(b)] is not T(c), so the error is measured before any tonemapping.
//! Where a and b have the same sample count their noise has the same
//! variance, and half the mean of (a - b)^2 estimates Var(n): the difference
//! is then an unbiased estimate of the clean error itself.

use serde::{Deserialize, Serialize};

use crate::metrics::Image;

/// What `sppkit eval --noisy-target` writes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoisyTargetEvaluation {
    pub input: String,
    /// The independent noisy copy scored against.
    pub target: String,
    pub scored: String,
    pub frames: Vec<FrameError>,
    /// Mean over frames of the per-frame errors (each the mean over pixels
    /// and channels of (output - target)^2, linear radiance).
    pub error: f64,
    /// Half the mean of (input - target)^2: the target's noise variance,
    /// where the two copies have the same sample count.
    pub target_variance: Option<f64>,
    /// `error - target_variance`: the mean squared error against the clean
    /// image, estimated without one.
    pub clean_error_estimate: Option<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameError {
    pub frame: u32,
    pub error: f64,
}

impl NoisyTargetEvaluation {
    pub fn read(path: &std::path::Path) -> Result<Self, crate::EvalError> {
        let text = files::read_text(path)?;
        serde_json::from_str(&text)
            .map_err(|err| crate::invalid(path, format!("is not what `sppkit eval --noisy-target` writes: {err}")))
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("an evaluation always serialises") + "\n"
    }
}

/// How much lower one denoiser's noisy-target error is than another's on the
/// same frames against the same target: the target's noise variance is the
/// same in both and cancels from the difference.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ErrorDifference {
    /// Mean over frames of (other's error - this one's): positive where this
    /// one is better.
    pub lower_by: f64,
    /// Two standard errors of that mean, from the spread of the per-frame
    /// differences (frames of one sequence are correlated, so it is a rough
    /// bound, not an exact interval); `None` from fewer than two frames.
    pub uncertainty: Option<f64>,
}

impl ErrorDifference {
    /// Lower by more than its uncertainty.
    pub fn clearly_lower(&self) -> bool {
        self.lower_by > self.uncertainty.unwrap_or(f64::INFINITY)
    }

    /// Higher, or level: not lower at all.
    pub fn not_lower(&self) -> bool {
        self.lower_by <= 0.0
    }
}

impl NoisyTargetEvaluation {
    /// This evaluation's error against `other`'s, frame by frame; `None`
    /// where the two did not score the same frames against the same target.
    pub fn lower_than(&self, other: &NoisyTargetEvaluation) -> Option<ErrorDifference> {
        let same_frames = self.frames.len() == other.frames.len()
            && self.frames.iter().zip(&other.frames).all(|(a, b)| a.frame == b.frame);
        if self.target != other.target || !same_frames || self.frames.is_empty() {
            return None;
        }
        let differences: Vec<f64> = self.frames.iter().zip(&other.frames).map(|(a, b)| b.error - a.error).collect();
        let n = differences.len() as f64;
        let mean = differences.iter().sum::<f64>() / n;
        let uncertainty = (differences.len() > 1).then(|| {
            let variance = differences.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1.0);
            2.0 * (variance / n).sqrt()
        });
        Some(ErrorDifference { lower_by: mean, uncertainty })
    }
}

/// Sums of squared differences over the frames of a sequence.
#[derive(Clone, Debug, Default)]
pub struct NoisyTargetError {
    frames: Vec<FrameError>,
    copies_squared_difference: f64,
    values: usize,
}

impl NoisyTargetError {
    /// One frame: the denoiser's `output` of the noisy `input`, and the
    /// independent noisy `target` of the same frame.
    pub fn add(&mut self, frame: u32, output: &Image, input: &Image, target: &Image) {
        self.frames.push(FrameError { frame, error: crate::metrics::mse(output, target) });
        self.copies_squared_difference += crate::metrics::mse(input, target) * (3 * input.rgb.len()) as f64;
        self.values += 3 * input.rgb.len();
    }

    /// The evaluation; `same_sample_count` says whether input and target
    /// were rendered at the same spp (without it the variance is unknown).
    pub fn finish(self, input: &str, target: &str, scored: &str, same_sample_count: bool) -> NoisyTargetEvaluation {
        let error = self.frames.iter().map(|f| f.error).sum::<f64>() / self.frames.len() as f64;
        let target_variance = same_sample_count.then(|| 0.5 * self.copies_squared_difference / self.values as f64);
        NoisyTargetEvaluation {
            input: input.to_string(),
            target: target.to_string(),
            scored: scored.to_string(),
            frames: self.frames,
            error,
            target_variance,
            clean_error_estimate: target_variance.map(|variance| error - variance),
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand::rngs::StdRng;
    use rand_distr::{Distribution, Normal};

    use super::*;

    fn image(values: Vec<[f32; 3]>, width: usize) -> Image {
        Image { width, height: values.len() / width, rgb: values }
    }

    fn evaluation(target: &str, errors: &[(u32, f64)]) -> NoisyTargetEvaluation {
        let frames: Vec<FrameError> = errors.iter().map(|&(frame, error)| FrameError { frame, error }).collect();
        let error = frames.iter().map(|f| f.error).sum::<f64>() / frames.len() as f64;
        NoisyTargetEvaluation {
            input: "a".into(),
            target: target.into(),
            scored: "x".into(),
            frames,
            error,
            target_variance: None,
            clean_error_estimate: None,
        }
    }

    #[test]
    fn an_error_difference_is_the_mean_of_the_frames_differences_with_twice_their_standard_error() {
        let better = evaluation("b", &[(0, 1.0), (1, 2.0), (2, 3.0)]);
        let worse = evaluation("b", &[(0, 2.0), (1, 4.0), (2, 3.0)]);
        let difference = better.lower_than(&worse).unwrap();
        // Differences 1, 2, 0: mean 1, sample variance 1, standard error 1/sqrt(3).
        assert!((difference.lower_by - 1.0).abs() < 1e-12);
        assert!((difference.uncertainty.unwrap() - 2.0 / 3f64.sqrt()).abs() < 1e-12);
        assert!(!difference.clearly_lower() && !difference.not_lower());
        let reverse = worse.lower_than(&better).unwrap();
        assert!(reverse.not_lower() && !reverse.clearly_lower());
        let far = evaluation("b", &[(0, 10.0), (1, 12.0), (2, 13.0)]);
        assert!(better.lower_than(&far).unwrap().clearly_lower());
        // Other frames or another target are not comparable.
        assert_eq!(better.lower_than(&evaluation("c", &[(0, 2.0), (1, 4.0), (2, 3.0)])), None);
        assert_eq!(better.lower_than(&evaluation("b", &[(0, 2.0), (1, 4.0), (3, 3.0)])), None);
        // One frame has no spread: never clearly lower.
        let one = evaluation("b", &[(0, 1.0)]).lower_than(&evaluation("b", &[(0, 5.0)])).unwrap();
        assert_eq!(one.uncertainty, None);
        assert!(!one.clearly_lower());
    }

    #[test]
    fn the_error_minus_the_estimated_variance_is_the_error_against_the_clean_image() {
        let (width, height, frames) = (128, 128, 4);
        let sigma = 0.3f64;
        let mut rng = StdRng::seed_from_u64(7);
        let noise = Normal::new(0.0f32, sigma as f32).unwrap();
        let mut error = NoisyTargetError::default();
        let mut clean_error = 0.0;
        for frame in 0..frames {
            // A clean image with structure, and a denoiser output that is off
            // from it by a known, frame-dependent amount.
            let clean: Vec<[f32; 3]> = (0..width * height)
                .map(|i| {
                    std::array::from_fn(|c| 0.5 + 0.4 * ((i % width) as f32 * 0.1 + c as f32 + frame as f32).sin())
                })
                .collect();
            let mut noisy = || image(clean.iter().map(|p| p.map(|v| v + noise.sample(&mut rng))).collect(), width);
            let (input, target) = (noisy(), noisy());
            let output =
                image(clean.iter().enumerate().map(|(i, p)| p.map(|v| v + 0.1 * (i % 3) as f32)).collect(), width);
            clean_error += crate::metrics::mse(&output, &image(clean.clone(), width)) / frames as f64;
            error.add(frame, &output, &input, &target);
        }
        assert_eq!(error.clone().finish("a", "b", "m", false).target_variance, None, "unknown without equal spp");
        let evaluation = error.finish("a", "b", "model", true);
        // The estimates average 3 * 128 * 128 * 4 = 196,608 values of noise:
        // their standard errors are about sigma^2 * sqrt(2 / n) = 3e-4.
        let variance = evaluation.target_variance.unwrap();
        assert!((variance - sigma * sigma).abs() < 2e-3, "variance {variance} vs {}", sigma * sigma);
        assert!(
            (evaluation.error - (clean_error + sigma * sigma)).abs() < 2e-3,
            "{} vs {clean_error}",
            evaluation.error
        );
        let estimate = evaluation.clean_error_estimate.unwrap();
        assert!((estimate - clean_error).abs() < 3e-3, "estimate {estimate} vs the clean error {clean_error}");
        assert!(clean_error > 0.003, "the output differs from the clean image measurably: {clean_error}");
        assert_eq!(evaluation.frames.len(), frames as usize);
    }
}
