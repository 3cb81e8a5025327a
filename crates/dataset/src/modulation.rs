//! De-modulation by albedo: the network sees colour / (albedo + eps), and its
//! output is multiplied back by (albedo + eps). One pair of functions, used by
//! training and evaluation alike, with the epsilon each data set records.

/// What the manifest records when a data set is built without `--epsilon`.
pub const DEFAULT_EPSILON: f32 = 0.01;

pub fn demodulate(color: f32, albedo: f32, epsilon: f32) -> f32 {
    color / (albedo + epsilon)
}

pub fn remodulate(demodulated: f32, albedo: f32, epsilon: f32) -> f32 {
    demodulated * (albedo + epsilon)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn remodulation_inverts_demodulation_to_rounding() {
        // Division then multiplication by the same float is exact or one ulp
        // off (two roundings); over a wide range of radiance and every albedo.
        let mut worst_ulps = 0u32;
        for i in 0..2000 {
            let color = 1e-4 * 1.013f32.powi(i);
            for j in 0..=100 {
                let albedo = j as f32 / 100.0;
                let back = remodulate(demodulate(color, albedo, DEFAULT_EPSILON), albedo, DEFAULT_EPSILON);
                worst_ulps = worst_ulps.max(back.to_bits().abs_diff(color.to_bits()));
            }
        }
        assert!(worst_ulps <= 1, "worst round trip: {worst_ulps} ulps");
        assert_eq!(demodulate(0.0, 0.0, DEFAULT_EPSILON), 0.0);
        assert_eq!(demodulate(2.0, 1.0 - DEFAULT_EPSILON, DEFAULT_EPSILON), 2.0);
    }
}
