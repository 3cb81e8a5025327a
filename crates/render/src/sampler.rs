//! Counter-based random numbers: every value is a hash of
//! (seed, frame, pixel, sample, dimension), so an image never depends on
//! which thread rendered which pixel, and two seeds give independent noise.

/// A uniform number in [0, 1) hashed from `parts`, for decisions that belong
/// to a ray rather than to a sampler dimension (stochastic cut-outs met during
/// traversal): the ray is itself a function of the seeded sample, so the
/// image stays deterministic.
pub fn hash_unit(parts: &[u64]) -> f32 {
    let key = parts.iter().fold(GOLDEN_GAMMA, |key, &part| chain(key, part));
    (key >> 40) as f32 * (1.0 / (1u32 << 24) as f32)
}

/// The random stream of one pixel sample. `dimension` counts the values drawn.
#[derive(Clone, Debug)]
pub struct Sampler {
    key: u64,
    dimension: u64,
}

const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's finaliser: a bijection of u64 with full avalanche.
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Keys are chained through the finaliser one part at a time, never
/// multiplied together, so no index being zero collapses different keys.
fn chain(key: u64, part: u64) -> u64 {
    mix64(key ^ mix64(part.wrapping_add(GOLDEN_GAMMA)))
}

/// The key of one pixel's samples: what their samplers share, chained once
/// for all of them.
#[derive(Clone, Copy, Debug)]
pub struct PixelKey(u64);

impl PixelKey {
    pub fn new(seed: u64, frame: u32, pixel: u64) -> Self {
        Self(chain(chain(mix64(seed.wrapping_add(GOLDEN_GAMMA)), frame as u64), pixel))
    }

    /// The stream of the pixel's sample `sample`.
    pub fn sampler(self, sample: u32) -> Sampler {
        Sampler { key: chain(self.0, sample as u64), dimension: 0 }
    }
}

impl Sampler {
    pub fn new(seed: u64, frame: u32, pixel: u64, sample: u32) -> Self {
        PixelKey::new(seed, frame, pixel).sampler(sample)
    }

    /// Uniform in [0, 1), with 24 bits of resolution so that it is exactly
    /// representable and never rounds up to 1.
    pub fn next_1d(&mut self) -> f32 {
        self.dimension += 1;
        let bits = mix64(self.key.wrapping_add(self.dimension.wrapping_mul(GOLDEN_GAMMA)));
        (bits >> 40) as f32 * (1.0 / (1u32 << 24) as f32)
    }

    pub fn next_2d(&mut self) -> [f32; 2] {
        [self.next_1d(), self.next_1d()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_key_gives_the_same_stream() {
        let draw = || {
            let mut sampler = Sampler::new(7, 3, 1234, 9);
            (0..16).map(|_| sampler.next_1d()).collect::<Vec<_>>()
        };
        assert_eq!(draw(), draw());
    }

    #[test]
    fn values_are_uniform_in_the_unit_interval() {
        // Chi-square over 32 bins, first dimension of many pixels: keys that
        // differ in one index must still give uniform, unrelated values.
        let bins = 32;
        let n = 64_000;
        let mut counts = vec![0u32; bins];
        for pixel in 0..n {
            let value = Sampler::new(0, 0, pixel, 0).next_1d();
            assert!((0.0..1.0).contains(&value));
            counts[(value * bins as f32) as usize] += 1;
        }
        let expected = n as f64 / bins as f64;
        let chi2: f64 = counts.iter().map(|&c| (c as f64 - expected).powi(2) / expected).sum();
        // 31 degrees of freedom: the 99.9th percentile is 61.1.
        assert!(chi2 < 61.1, "chi2 = {chi2}");
    }

    #[test]
    fn neighbouring_keys_and_dimensions_are_uncorrelated() {
        let n = 50_000;
        let pairs: Vec<(f64, f64)> = (0..n)
            .map(|i| {
                let a = Sampler::new(1, 0, i, 0).next_1d() as f64;
                let b = Sampler::new(2, 0, i, 0).next_1d() as f64;
                (a, b)
            })
            .collect();
        assert!(correlation(&pairs).abs() < 0.02);
        let dims: Vec<(f64, f64)> = (0..n)
            .map(|i| {
                let mut sampler = Sampler::new(1, 0, i, 0);
                (sampler.next_1d() as f64, sampler.next_1d() as f64)
            })
            .collect();
        assert!(correlation(&dims).abs() < 0.02);
    }

    #[test]
    fn zero_indices_do_not_collapse_keys() {
        let a = Sampler::new(0, 0, 0, 0).next_1d();
        let b = Sampler::new(0, 0, 1, 0).next_1d();
        let c = Sampler::new(0, 1, 0, 0).next_1d();
        let d = Sampler::new(0, 0, 0, 1).next_1d();
        assert!(a != b && a != c && a != d && b != c && b != d && c != d);
    }

    fn correlation(pairs: &[(f64, f64)]) -> f64 {
        let n = pairs.len() as f64;
        let (ma, mb) = pairs.iter().fold((0.0, 0.0), |(sa, sb), (a, b)| (sa + a / n, sb + b / n));
        let (mut cov, mut va, mut vb) = (0.0, 0.0, 0.0);
        for (a, b) in pairs {
            cov += (a - ma) * (b - mb);
            va += (a - ma).powi(2);
            vb += (b - mb).powi(2);
        }
        cov / (va * vb).sqrt()
    }
}
