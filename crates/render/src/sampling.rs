//! Sampling helpers shared by the light sampler and the integrator (and by
//! any BSDF): directions from uniform numbers, and multiple-importance weights.

use std::f32::consts::TAU;

use glam::Vec3;

use crate::sincos::sin_cos;

/// The luminance of linear Rec. 709 RGB.
pub fn luminance(rgb: Vec3) -> f32 {
    rgb.dot(Vec3::new(0.2126, 0.7152, 0.0722))
}

/// Power heuristic (beta = 2) weight of the strategy with density `pdf`.
pub fn power_heuristic(pdf: f32, other_pdf: f32) -> f32 {
    let (a, b) = (pdf * pdf, other_pdf * other_pdf);
    if a + b > 0.0 { a / (a + b) } else { 0.0 }
}

/// An orthonormal basis whose third axis is `n` (Duff et al. 2017).
pub fn basis(n: Vec3) -> (Vec3, Vec3) {
    let sign = 1.0_f32.copysign(n.z);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    (Vec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x), Vec3::new(b, sign + n.y * n.y * a, -n.y))
}

/// Cosine-weighted direction about `normal`: density cos(theta) / pi.
pub fn sample_cosine_hemisphere(normal: Vec3, u: [f32; 2]) -> Vec3 {
    let radius = u[0].sqrt();
    let phi = TAU * u[1];
    let (t, b) = basis(normal);
    let z = (1.0 - u[0]).max(0.0).sqrt();
    let (sin, cos) = sin_cos(phi);
    (t * (radius * cos) + b * (radius * sin) + normal * z).normalize()
}

/// Uniform direction in the cone about `axis` whose half angle has
/// 1 - cos = `one_minus_cos_max` (passed so, as small cones lose it to rounding).
pub fn sample_cone(axis: Vec3, one_minus_cos_max: f32, u: [f32; 2]) -> Vec3 {
    let one_minus_cos = u[0] * one_minus_cos_max;
    let cos_theta = 1.0 - one_minus_cos;
    let sin_theta = (one_minus_cos * (2.0 - one_minus_cos)).max(0.0).sqrt();
    let phi = TAU * u[1];
    let (t, b) = basis(axis);
    let (sin, cos) = sin_cos(phi);
    (t * (sin_theta * cos) + b * (sin_theta * sin) + axis * cos_theta).normalize()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampler::Sampler;

    #[test]
    fn mis_weights_of_two_strategies_sum_to_one() {
        let mut sampler = Sampler::new(1, 0, 0, 0);
        for _ in 0..1000 {
            let (a, b) = (sampler.next_1d() * 100.0, sampler.next_1d() * 0.01);
            let sum = power_heuristic(a, b) + power_heuristic(b, a);
            assert!((sum - 1.0).abs() < 1e-6, "{a} {b} {sum}");
        }
        assert_eq!(power_heuristic(0.0, 0.0), 0.0);
    }

    #[test]
    fn cosine_samples_follow_cos_over_pi() {
        // The mean of cos(theta) under density cos/pi is 2/3; of cos^2, 1/2.
        let normal = Vec3::new(0.3, -0.5, 0.8).normalize();
        let mut sampler = Sampler::new(2, 0, 0, 0);
        let n = 200_000;
        let (mut mean_cos, mut mean_cos2) = (0.0f64, 0.0f64);
        for _ in 0..n {
            let direction = sample_cosine_hemisphere(normal, sampler.next_2d());
            assert!((direction.length() - 1.0).abs() < 1e-5);
            let cos = direction.dot(normal) as f64;
            assert!(cos >= -1e-6);
            mean_cos += cos / n as f64;
            mean_cos2 += cos * cos / n as f64;
        }
        assert!((mean_cos - 2.0 / 3.0).abs() < 3e-3, "{mean_cos}");
        assert!((mean_cos2 - 0.5).abs() < 3e-3, "{mean_cos2}");
    }

    #[test]
    fn cone_samples_stay_in_the_cone_and_fill_it_uniformly() {
        let axis = Vec3::new(-0.2, 0.9, 0.1).normalize();
        let cos_max = 0.9f32;
        let mut sampler = Sampler::new(3, 0, 0, 0);
        let n = 100_000;
        let mut mean_cos = 0.0f64;
        for _ in 0..n {
            let cos = sample_cone(axis, 1.0 - cos_max, sampler.next_2d()).dot(axis);
            assert!(cos >= cos_max - 1e-5);
            mean_cos += cos as f64 / n as f64;
        }
        // Uniform in solid angle: cos(theta) is uniform on [cos_max, 1].
        assert!((mean_cos - 0.95).abs() < 1e-3, "{mean_cos}");
    }
}
