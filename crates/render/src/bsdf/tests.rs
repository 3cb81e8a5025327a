//! The BSDF against its own definition: sampling against its density by a
//! chi-square test, the microfacet distribution's normalisations, Helmholtz
//! reciprocity, and a white furnace against numerical quadrature.

use std::f32::consts::{FRAC_PI_2, TAU};

use glam::Vec3;

use super::*;
use crate::sampler::Sampler;

fn conductor(base_color: Vec3, alpha: f32) -> Reflectance {
    Reflectance { base_color, metallic: 1.0, alpha, dielectric_f0: Vec3::splat(0.04), dielectric_f90: 1.0 }
}

fn dielectric(base_color: Vec3, alpha: f32) -> Reflectance {
    Reflectance { metallic: 0.0, ..conductor(base_color, alpha) }
}

/// The BSDFs the tests cover: Lambertian, GGX conductor, dielectric layer and
/// their blend, over a range of roughnesses.
fn cases() -> Vec<(String, Reflectance)> {
    let colour = Vec3::new(0.9, 0.6, 0.3);
    let mut cases = vec![("lambertian".to_string(), Reflectance::lambertian(colour))];
    for alpha in [0.05, 0.2, 0.5, 1.0] {
        cases.push((format!("conductor alpha {alpha}"), conductor(colour, alpha)));
        cases.push((format!("dielectric alpha {alpha}"), dielectric(colour, alpha)));
        cases.push((format!("metallic 0.5 alpha {alpha}"), Reflectance { metallic: 0.5, ..dielectric(colour, alpha) }));
    }
    cases
}

const MASKINGS: [Masking; 2] = [Masking::HeightCorrelated, Masking::Separable];

/// A BSDF about a tilted normal, so that the local frame is exercised too.
fn bsdf_with(reflectance: Reflectance, masking: Masking) -> Bsdf {
    Bsdf::new(Vec3::new(0.2, -0.3, 0.9).normalize(), reflectance, masking)
}

/// `local`, given in the frame about `bsdf`'s normal, in world space.
fn world_of(bsdf: &Bsdf, local: Vec3) -> Vec3 {
    Frame::about(bsdf.normal()).world_of(local)
}

/// `v` in the frame about `bsdf`'s normal.
fn local_of(bsdf: &Bsdf, v: Vec3) -> Vec3 {
    Frame::about(bsdf.normal()).local_of(v)
}

fn bsdf(reflectance: Reflectance) -> Bsdf {
    bsdf_with(reflectance, Masking::HeightCorrelated)
}

/// Outgoing directions at cos(theta_o) 0.95, 0.6 and 0.15, about the BSDF's normal.
fn outgoing_directions(bsdf: &Bsdf) -> Vec<Vec3> {
    [0.95f32, 0.6, 0.15]
        .iter()
        .map(|&cos| world_of(bsdf, Vec3::new((1.0 - cos * cos).sqrt() * 0.8, (1.0 - cos * cos).sqrt() * 0.6, cos)))
        .collect()
}

/// The integral of `f(theta, phi) sin(theta)` over the rectangle, by
/// composite Simpson's rule with `steps` (even) intervals per axis.
fn integrate(theta: [f32; 2], phi: [f32; 2], steps: usize, f: impl Fn(Vec3) -> f64) -> f64 {
    let simpson = |i: usize| match i {
        0 => 1.0,
        i if i == steps => 1.0,
        i if i % 2 == 1 => 4.0,
        _ => 2.0,
    };
    let (dt, dp) = ((theta[1] - theta[0]) / steps as f32, (phi[1] - phi[0]) / steps as f32);
    let mut sum = 0.0;
    for i in 0..=steps {
        let t = theta[0] + dt * i as f32;
        for j in 0..=steps {
            let p = phi[0] + dp * j as f32;
            let direction = Vec3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos());
            sum += simpson(i) * simpson(j) * f(direction) * f64::from(t.sin());
        }
    }
    sum * f64::from(dt) * f64::from(dp) / 9.0
}

/// Samples `count` directions and compares their histogram over (theta,
/// phi) cells of the local hemisphere with the counts the density predicts,
/// plus one cell for draws that return nothing; returns the p-value.
fn chi_square_p_value(bsdf: &Bsdf, wo: Vec3, count: usize, seed: u64) -> f64 {
    const THETA_CELLS: usize = 16;
    const PHI_CELLS: usize = 32;
    let cell_of = |local: Vec3| {
        let theta = local.z.clamp(-1.0, 1.0).acos();
        let phi = local.y.atan2(local.x).rem_euclid(TAU);
        let t = ((theta / FRAC_PI_2 * THETA_CELLS as f32) as usize).min(THETA_CELLS - 1);
        let p = ((phi / TAU * PHI_CELLS as f32) as usize).min(PHI_CELLS - 1);
        t * PHI_CELLS + p
    };
    let mut observed = vec![0.0f64; THETA_CELLS * PHI_CELLS + 1];
    let mut sampler = Sampler::new(seed, 0, 0, 0);
    for _ in 0..count {
        match bsdf.sample(wo, sampler.next_2d()) {
            Some(sample) => {
                // The sample's weight and density are the BSDF's own.
                let (f, pdf) = bsdf.eval(wo, sample.direction);
                assert!((pdf - sample.pdf).abs() <= 1e-4 * pdf, "pdf {pdf} vs {}", sample.pdf);
                let weight = f * sample.direction.dot(bsdf.normal()) / pdf;
                assert!((weight - sample.weight).abs().max_element() <= 1e-4 * weight.max_element().max(1e-3));
                observed[cell_of(local_of(bsdf, sample.direction))] += 1.0;
            }
            None => observed[THETA_CELLS * PHI_CELLS] += 1.0,
        }
    }
    let mut expected = vec![0.0f64; THETA_CELLS * PHI_CELLS + 1];
    for t in 0..THETA_CELLS {
        for p in 0..PHI_CELLS {
            let theta = [t as f32, t as f32 + 1.0].map(|x| x * FRAC_PI_2 / THETA_CELLS as f32);
            let phi = [p as f32, p as f32 + 1.0].map(|x| x * TAU / PHI_CELLS as f32);
            let density = |local: Vec3| f64::from(bsdf.eval(wo, world_of(bsdf, local)).1);
            expected[t * PHI_CELLS + p] = count as f64 * integrate(theta, phi, 48, density);
        }
    }
    let inside: f64 = expected.iter().sum();
    expected[THETA_CELLS * PHI_CELLS] = (count as f64 - inside).max(0.0);
    // Cells expecting fewer than 5 draws are pooled, as the test's asymptotics need.
    let (mut statistic, mut cells, mut pooled_expected, mut pooled_observed) = (0.0, 0usize, 0.0, 0.0);
    for (&e, &o) in expected.iter().zip(&observed) {
        if e < 5.0 {
            pooled_expected += e;
            pooled_observed += o;
        } else {
            statistic += (o - e) * (o - e) / e;
            cells += 1;
        }
    }
    if pooled_expected >= 5.0 {
        statistic += (pooled_observed - pooled_expected).powi(2) / pooled_expected;
        cells += 1;
    } else {
        assert!(
            pooled_observed < 5.0 + 5.0 * pooled_expected,
            "{pooled_observed} draws where {pooled_expected} expected"
        );
    }
    chi_square_upper_tail(statistic, cells - 1)
}

/// P(X >= x) for X chi-square distributed with `dof` degrees of freedom: the
/// regularised upper incomplete gamma Q(dof / 2, x / 2), by its series below
/// a + 1 and its continued fraction above (Numerical Recipes, 6.2).
fn chi_square_upper_tail(x: f64, dof: usize) -> f64 {
    let (a, x) = (dof as f64 / 2.0, x / 2.0);
    let prefactor = (-x + a * x.ln() - ln_gamma(a)).exp();
    if x < a + 1.0 {
        let (mut term, mut sum, mut n) = (1.0 / a, 1.0 / a, a);
        while term.abs() > sum.abs() * 1e-15 {
            n += 1.0;
            term *= x / n;
            sum += term;
        }
        1.0 - sum * prefactor
    } else {
        // Lentz's method for the continued fraction.
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let (mut c, mut d) = (1.0 / tiny, 1.0 / b);
        let mut h = d;
        for i in 1..10_000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            d = if d.abs() < tiny { 1.0 / tiny } else { 1.0 / d };
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            let delta = d * c;
            h *= delta;
            if (delta - 1.0).abs() < 1e-15 {
                break;
            }
        }
        prefactor * h
    }
}

/// ln Gamma(x) for x > 0 (Lanczos, g = 7, nine coefficients).
fn ln_gamma(x: f64) -> f64 {
    const COEFFICIENTS: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    let x = x - 1.0;
    let t = x + 7.5;
    let series: f64 = COEFFICIENTS[0] + (1..9).map(|i| COEFFICIENTS[i] / (x + i as f64)).sum::<f64>();
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + series.ln()
}

#[test]
fn the_chi_square_tail_matches_known_values() {
    // Q(k / 2, x / 2) from scipy.stats.chi2.sf(x, k).
    assert!((chi_square_upper_tail(3.84146, 1) - 0.05).abs() < 1e-5);
    assert!((chi_square_upper_tail(18.307, 10) - 0.05).abs() < 1e-5);
    assert!((chi_square_upper_tail(564.6961, 511) - 0.05).abs() < 1e-4);
    assert!((chi_square_upper_tail(511.0, 511) - 0.4917).abs() < 1e-3);
    assert!((ln_gamma(5.0) - 24f64.ln()).abs() < 1e-12);
}

#[test]
fn samples_follow_the_density_by_a_chi_square_test() {
    let cases = cases();
    let tests = cases.len() * 3;
    // A 1 % significance level over the whole family (Sidak's correction).
    let threshold = 1.0 - 0.99f64.powf(1.0 / tests as f64);
    for (index, (name, reflectance)) in cases.into_iter().enumerate() {
        // Sampling does not depend on the masking form; the weights it returns
        // do, and are checked against eval in both forms.
        let masking = MASKINGS[index % 2];
        let bsdf = bsdf_with(reflectance, masking);
        for (k, wo) in outgoing_directions(&bsdf).into_iter().enumerate() {
            let p = chi_square_p_value(&bsdf, wo, 100_000, (10 * index + k) as u64);
            let cos = wo.dot(bsdf.normal());
            assert!(p > threshold, "{name}, {masking:?}, cos theta_o {cos:.2}: p = {p:e} (threshold {threshold:e})");
        }
    }
}

#[test]
fn the_ggx_distribution_and_its_visible_normals_are_normalised() {
    // Projected microfacet area is the macro surface's: the integral of D(m) cos(theta_m)
    // is 1; and the visible normals' density G1(wo) max(0, wo.m) D(m) / cos(theta_o)
    // integrates to 1 for every wo (Heitz 2014, eq. 17).
    for alpha in [0.05f32, 0.2, 0.5, 1.0] {
        let alpha2 = alpha * alpha;
        let projected = integrate([0.0, FRAC_PI_2], [0.0, TAU], 2000, |m| f64::from(ggx_d(m, alpha2) * m.z));
        assert!((projected - 1.0).abs() < 2e-3, "alpha {alpha}: {projected}");
        for cos_o in [0.95f32, 0.5, 0.1] {
            let wo = Vec3::new((1.0 - cos_o * cos_o).sqrt(), 0.0, cos_o);
            let visible = integrate([0.0, FRAC_PI_2], [0.0, TAU], 2000, |m| {
                f64::from(smith_g1(wo, alpha2) * wo.dot(m).max(0.0) * ggx_d(m, alpha2) / wo.z)
            });
            assert!((visible - 1.0).abs() < 2e-3, "alpha {alpha}, cos {cos_o}: {visible}");
        }
    }
}

#[test]
fn the_diffuse_density_integrates_to_one_and_the_mixture_to_at_most_one() {
    for (name, reflectance) in cases() {
        let bsdf = bsdf(reflectance);
        for wo in outgoing_directions(&bsdf) {
            let total = integrate([0.0, FRAC_PI_2], [0.0, TAU], 1000, |local| {
                f64::from(bsdf.eval(wo, world_of(&bsdf, local)).1)
            });
            if name == "lambertian" {
                assert!((total - 1.0).abs() < 1e-3, "{name}: {total}");
            } else {
                // The specular lobe's reflections below the horizon are lost, never gained.
                assert!(total < 1.0 + 1e-3 && total > 0.5, "{name}: {total}");
            }
        }
    }
}

#[test]
fn the_bsdf_is_reciprocal() {
    let mut sampler = Sampler::new(7, 0, 0, 0);
    for ((name, reflectance), masking) in cases().into_iter().flat_map(|case| MASKINGS.map(|m| (case.clone(), m))) {
        let bsdf = bsdf_with(reflectance, masking);
        for _ in 0..500 {
            let a = sample_cosine_hemisphere(bsdf.normal(), sampler.next_2d());
            let b = sample_cosine_hemisphere(bsdf.normal(), sampler.next_2d());
            let (forward, backward) = (bsdf.eval(a, b).0, bsdf.eval(b, a).0);
            let scale = forward.max_element().max(1e-3);
            assert!((forward - backward).abs().max_element() <= 1e-4 * scale, "{name}: {forward} vs {backward}");
        }
    }
}

#[test]
fn a_white_conductor_reflects_its_directional_albedo_and_never_more_than_arrives() {
    // A white metal in a uniform unit sky, one bounce: the mean sample weight is
    // the directional albedo, the integral of f cos over the hemisphere, which
    // Fresnel 1 leaves as the masking's loss alone.
    for (alpha, masking) in [0.1f32, 0.5, 1.0].into_iter().flat_map(|alpha| MASKINGS.map(|m| (alpha, m))) {
        let bsdf = bsdf_with(conductor(Vec3::ONE, alpha), masking);
        for wo in outgoing_directions(&bsdf) {
            let albedo = integrate([0.0, FRAC_PI_2], [0.0, TAU], 1000, |local| {
                f64::from(bsdf.eval(wo, world_of(&bsdf, local)).0.x * local.z)
            });
            let mut sampler = Sampler::new(11, 0, 0, 0);
            let count = 200_000;
            let (mut sum, mut sum2) = (0.0f64, 0.0f64);
            for _ in 0..count {
                let weight = bsdf.sample(wo, sampler.next_2d()).map_or(0.0, |s| f64::from(s.weight.x));
                sum += weight;
                sum2 += weight * weight;
            }
            let mean = sum / count as f64;
            let standard_error = ((sum2 / count as f64 - mean * mean) / count as f64).sqrt();
            let cos_o = wo.dot(bsdf.normal());
            assert!(albedo <= 1.0 + 1e-3, "alpha {alpha}, {masking:?}, cos {cos_o}: albedo {albedo}");
            assert!(
                (mean - albedo).abs() < 4.0 * standard_error + 1e-4,
                "alpha {alpha}, {masking:?}, cos {cos_o}: furnace {mean} vs quadrature {albedo} \
                 (standard error {standard_error})"
            );
        }
    }
}

#[test]
fn the_masking_forms_agree_at_normal_incidence_and_height_correlation_masks_less_elsewhere() {
    // 1 / (1 + a + b) >= 1 / ((1 + a)(1 + b)), with equality where Lambda(wo) = 0.
    let albedo = |masking, cos_o: f32| {
        let bsdf = bsdf_with(conductor(Vec3::ONE, 0.5), masking);
        let wo = world_of(&bsdf, Vec3::new((1.0 - cos_o * cos_o).sqrt(), 0.0, cos_o));
        integrate([0.0, FRAC_PI_2], [0.0, TAU], 600, |local| {
            f64::from(bsdf.eval(wo, world_of(&bsdf, local)).0.x * local.z)
        })
    };
    let (correlated, separable) = (albedo(Masking::HeightCorrelated, 1.0), albedo(Masking::Separable, 1.0));
    assert!((correlated - separable).abs() < 1e-6, "{correlated} vs {separable}");
    let (correlated, separable) = (albedo(Masking::HeightCorrelated, 0.2), albedo(Masking::Separable, 0.2));
    assert!(correlated > separable + 0.01, "{correlated} vs {separable}");
}

#[test]
fn no_white_surface_reflects_more_than_arrives_and_a_white_dielectric_all_of_it() {
    // The directional albedo of every lobe and blend with a white base colour,
    // by quadrature, from normal incidence to grazing. A white dielectric's base
    // takes exactly what its layer leaves, so it reflects everything (to the
    // albedo table's interpolation); a metal loses what masking takes.
    for (alpha, metallic, masking) in [0.05f32, 0.3, 1.0]
        .into_iter()
        .flat_map(|alpha| [0.0f32, 0.5, 1.0].map(|metallic| (alpha, metallic)))
        .flat_map(|(alpha, metallic)| MASKINGS.map(|masking| (alpha, metallic, masking)))
    {
        let bsdf = bsdf_with(Reflectance { metallic, ..dielectric(Vec3::ONE, alpha) }, masking);
        for cos_o in [1.0f32, 0.6, 0.2, 0.05] {
            let wo = world_of(&bsdf, Vec3::new((1.0 - cos_o * cos_o).sqrt(), 0.0, cos_o));
            let albedo = integrate([0.0, FRAC_PI_2], [0.0, TAU], if alpha < 0.1 { 2000 } else { 600 }, |local| {
                f64::from(bsdf.eval(wo, world_of(&bsdf, local)).0.max_element() * local.z)
            });
            let case = format!("alpha {alpha}, metallic {metallic}, {masking:?}, cos {cos_o}: {albedo}");
            assert!(albedo <= 1.0 + 5e-3, "{case}");
            if metallic == 0.0 {
                assert!(albedo > 0.99, "{case}");
            }
        }
    }
}

#[test]
fn a_black_dielectric_keeps_only_its_specular_layer() {
    // glTF's dielectric with a black base is the specular layer alone: at normal
    // incidence its albedo is close to f0 (0.04), reduced by masking.
    let bsdf = bsdf(dielectric(Vec3::ZERO, 0.2));
    let wo = bsdf.normal();
    let albedo = integrate([0.0, FRAC_PI_2], [0.0, TAU], 1000, |local| {
        f64::from(bsdf.eval(wo, world_of(&bsdf, local)).0.x * local.z)
    });
    assert!(albedo > 0.035 && albedo < 0.045, "{albedo}");
}

/// The tables the renderer embeds against their computation. With
/// `SPPKIT_WRITE_ALBEDO_TABLES` set it writes them first, for a change to the
/// computation. libm's sine and cosine may round differently elsewhere, hence
/// a tolerance; on the machine that wrote them they agree bit for bit.
#[test]
fn the_embedded_albedo_tables_are_their_computation() {
    let computed = MASKINGS.map(AlbedoTable::compute);
    if std::env::var_os("SPPKIT_WRITE_ALBEDO_TABLES").is_some() {
        let bytes: Vec<u8> = computed.iter().flat_map(AlbedoTable::to_bytes).collect();
        std::fs::write(concat!(env!("CARGO_MANIFEST_DIR"), "/src/bsdf/albedo_tables.bin"), bytes).unwrap();
        return;
    }
    for (masking, computed) in MASKINGS.into_iter().zip(&computed) {
        let embedded = AlbedoTable::embedded(masking);
        let pairs = [(&embedded.a, &computed.a), (&embedded.b, &computed.b)]
            .into_iter()
            .chain([(&embedded.mean_a, &computed.mean_a), (&embedded.mean_b, &computed.mean_b)]);
        let largest = pairs
            .flat_map(|(embedded, computed)| embedded.iter().zip(computed.iter()))
            .map(|(e, c)| (e - c).abs())
            .fold(0.0f32, f32::max);
        println!("{masking:?}: largest difference {largest:e}");
        assert!(largest <= 1e-6, "{masking:?}: the embedded tables differ from their computation by {largest}");
    }
}
