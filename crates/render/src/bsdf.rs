//! The BSDF of glTF's metallic-roughness model: a Lambertian base under a GGX
//! specular layer with Schlick's Fresnel term (the dielectric), blended by
//! `metallic` into a GGX conductor whose Fresnel term starts at the base
//! colour, as its specification's Appendix B has it, but for how the layer
//! and the base share energy. Appendix B mixes them by the Fresnel term of
//! the half vector, which reflects more light than arrives at grazing angles
//! (a white surface up to 1.4 times at alpha 0.05, docs/DESIGN.md); here the
//! base receives what the layer's directional albedo E leaves, coupled as Kelemen and
//! Szirmay-Kalos (2001) do so that the BSDF stays reciprocal:
//! f_base = base (1 - E(wo)) (1 - E(wi)) / (pi (1 - E_avg)), which makes a
//! white dielectric reflect exactly what arrives.
//!
//! Masking-shadowing is Smith's height-correlated form, 1 / (1 + Lambda(wo) +
//! Lambda(wi)), as glTF's appendix and Cycles write it, or its separable form
//! G1(wo) G1(wi), as Mitsuba 3 uses it ([`Masking`]): the separable form lets
//! Mitsuba's `roughconductor` check the lobe, and differs only in the masking
//! (docs/DESIGN.md gives the difference). Sampling picks a lobe by its Fresnel
//! weight at the outgoing direction, then draws the GGX lobe's visible normals
//! (Heitz 2018) or the cosine-weighted hemisphere; the density is the mixture
//! of both, so that one BSDF sample and one light sample combine by MIS.
//!
//! Directions are unit vectors in world space pointing away from the surface:
//! `wo` towards where the light goes (the camera side), `wi` towards where it
//! comes from.

use std::f32::consts::{FRAC_1_PI, PI, TAU};

use frames::Masking;
use glam::Vec3;

use crate::sampling::{basis, luminance, sample_cosine_hemisphere};
use crate::sincos::sin_cos;

/// The smallest GGX alpha: below it the lobe's peak density outgrows what f32
/// products with radiance keep finite, and it is a mirror to any image.
pub const MIN_ALPHA: f32 = 1e-3;

/// What a surface point's material gives its BSDF, after texture lookups.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reflectance {
    pub base_color: Vec3,
    pub metallic: f32,
    /// GGX alpha (the square of glTF's roughness), at least [`MIN_ALPHA`].
    pub alpha: f32,
    /// The dielectric layer's Fresnel term at normal incidence and at grazing.
    pub dielectric_f0: Vec3,
    pub dielectric_f90: f32,
}

impl Reflectance {
    pub fn lambertian(base_color: Vec3) -> Self {
        Self { base_color, metallic: 0.0, alpha: 1.0, dielectric_f0: Vec3::ZERO, dielectric_f90: 0.0 }
    }

    pub fn is_lambertian(&self) -> bool {
        self.metallic == 0.0 && self.dielectric_f0 == Vec3::ZERO && self.dielectric_f90 == 0.0
    }
}

/// The BSDF at one surface point, about its shading normal. The tangent
/// frame is built only where a glossy lobe needs it, which keeps the
/// integrator's surface record small enough to move without `memcpy`.
#[derive(Clone, Copy, Debug)]
pub struct Bsdf {
    normal: Vec3,
    reflectance: Reflectance,
    masking: Masking,
    lambertian: bool,
}

/// A direction drawn from the BSDF.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BsdfSample {
    pub direction: Vec3,
    /// f cos(theta_i) / pdf.
    pub weight: Vec3,
    /// Solid-angle density of `direction`.
    pub pdf: f32,
}

impl Bsdf {
    pub fn new(normal: Vec3, reflectance: Reflectance, masking: Masking) -> Self {
        Self { normal, reflectance, masking, lambertian: reflectance.is_lambertian() }
    }

    pub fn normal(&self) -> Vec3 {
        self.normal
    }

    /// The base colour: diffuse reflectance, or a metal's f0.
    pub fn base_color(&self) -> Vec3 {
        self.reflectance.base_color
    }

    /// Whether the BSDF ignores `wo`: a purely diffuse surface.
    pub fn is_lambertian(&self) -> bool {
        self.lambertian
    }

    /// The BSDF for light leaving towards `wo`: what evaluating and sampling
    /// it need of `wo`, worked out once for both.
    pub fn towards(&self, wo: Vec3) -> Lobes<'_> {
        let glossy = (!self.lambertian).then(|| {
            let frame = Frame::about(self.normal);
            let wo_local = frame.local_of(wo);
            (frame, wo_local, Glossy::new(&self.reflectance, self.masking, wo_local))
        });
        Lobes { bsdf: self, glossy }
    }

    /// The BSDF value f(wo, wi) and the density [`Self::sample`] gives `wi`;
    /// zero for directions below the shading hemisphere.
    pub fn eval(&self, wo: Vec3, wi: Vec3) -> (Vec3, f32) {
        self.towards(wo).eval(wi)
    }

    /// Draws `wi` for `wo` from two uniform numbers; `None` where the draw
    /// falls below the surface or the surface reflects nothing towards `wo`.
    pub fn sample(&self, wo: Vec3, u: [f32; 2]) -> Option<BsdfSample> {
        self.towards(wo).sample(u)
    }
}

/// A [`Bsdf`] for one outgoing direction ([`Bsdf::towards`]).
pub struct Lobes<'a> {
    bsdf: &'a Bsdf,
    /// The local frame, the outgoing direction in it, and the lobes' state;
    /// `None` for a Lambertian surface, which needs none of them.
    glossy: Option<(Frame, Vec3, Glossy<'a>)>,
}

impl Lobes<'_> {
    /// f(wo, wi) and the density [`Self::sample`] gives `wi`; zero for
    /// directions below the shading hemisphere.
    pub fn eval(&self, wi: Vec3) -> (Vec3, f32) {
        let bsdf = self.bsdf;
        let cos_i = wi.dot(bsdf.normal);
        if cos_i <= 0.0 {
            return (Vec3::ZERO, 0.0);
        }
        let Some((frame, wo, glossy)) = &self.glossy else {
            return (bsdf.reflectance.base_color * FRAC_1_PI, cos_i * FRAC_1_PI);
        };
        let wi = frame.local_of(wi);
        (glossy.eval(*wo, wi), glossy.pdf(*wo, wi))
    }

    /// Draws `wi` from two uniform numbers; `None` where the draw falls below
    /// the surface or the surface reflects nothing towards `wo`.
    pub fn sample(&self, u: [f32; 2]) -> Option<BsdfSample> {
        let bsdf = self.bsdf;
        let Some((frame, wo_local, glossy)) = &self.glossy else {
            let direction = sample_cosine_hemisphere(bsdf.normal, u);
            let cosine = direction.dot(bsdf.normal);
            // Lambertian: f cos / pdf is the reflectance.
            return (cosine > 0.0).then_some(BsdfSample {
                direction,
                weight: bsdf.reflectance.base_color,
                pdf: cosine * FRAC_1_PI,
            });
        };
        let wo_local = *wo_local;
        let p_specular = glossy.specular_probability;
        let direction = if u[0] < p_specular {
            let u0 = (u[0] / p_specular).min(ONE_MINUS_EPSILON);
            let microfacet = sample_visible_normal(wo_local, glossy.alpha, [u0, u[1]]);
            frame.world_of(reflect(wo_local, microfacet))
        } else {
            let u0 = ((u[0] - p_specular) / (1.0 - p_specular)).min(ONE_MINUS_EPSILON);
            sample_cosine_hemisphere(bsdf.normal, [u0, u[1]])
        };
        let wi_local = frame.local_of(direction);
        if wi_local.z <= 0.0 {
            return None;
        }
        let pdf = glossy.pdf(wo_local, wi_local);
        let f = glossy.eval(wo_local, wi_local);
        (pdf > 0.0).then(|| BsdfSample { direction, weight: f * (wi_local.z / pdf), pdf })
    }
}

/// An orthonormal frame with z along a shading normal.
struct Frame {
    tangent: Vec3,
    bitangent: Vec3,
    normal: Vec3,
}

impl Frame {
    fn about(normal: Vec3) -> Self {
        let (tangent, bitangent) = basis(normal);
        Self { tangent, bitangent, normal }
    }

    fn local_of(&self, v: Vec3) -> Vec3 {
        Vec3::new(v.dot(self.tangent), v.dot(self.bitangent), v.dot(self.normal))
    }

    fn world_of(&self, v: Vec3) -> Vec3 {
        self.tangent * v.x + self.bitangent * v.y + self.normal * v.z
    }
}

/// The largest f32 below 1, where a rescaled uniform number must stay.
const ONE_MINUS_EPSILON: f32 = 1.0 - f32::EPSILON / 2.0;

/// The least share of light the dielectric layer lets through to the
/// diffuse base, on average over directions, by which the base's energy
/// compensation divides (the scalar and the 8-lane BSDFs alike).
const LEAST_DIFFUSE_SHARE: f32 = 1e-4;

/// The diffuse-plus-GGX BSDF for one outgoing direction, in the local frame
/// (z along the shading normal).
struct Glossy<'a> {
    reflectance: &'a Reflectance,
    masking: Masking,
    alpha: f32,
    /// The dielectric layer's directional albedo at each channel's f0 and f90.
    layer: LayerAlbedo,
    /// What the base reflects for this `wo`, less its cosine-weighted
    /// hemisphere: base (1 - metallic) (1 - E(wo)) / (1 - E_avg).
    diffuse_scale: Vec3,
    /// Probability of drawing the specular lobe for this `wo`.
    specular_probability: f32,
}

impl<'a> Glossy<'a> {
    fn new(reflectance: &'a Reflectance, masking: Masking, wo: Vec3) -> Self {
        let alpha = reflectance.alpha.max(MIN_ALPHA);
        let layer = LayerAlbedo::new(masking, alpha, reflectance.dielectric_f0, reflectance.dielectric_f90);
        let cos_o = wo.z.clamp(0.0, 1.0);
        let metallic = reflectance.metallic;
        let layer_at_wo = layer.at(cos_o);
        let diffuse = reflectance.base_color * (Vec3::ONE - layer_at_wo) * (1.0 - metallic);
        let diffuse_scale = diffuse / (Vec3::ONE - layer.mean()).max(Vec3::splat(LEAST_DIFFUSE_SHARE));
        let specular_probability = if wo.z > 0.0 {
            // Each lobe's share of what the surface reflects towards wo.
            let conductor = if metallic > 0.0 {
                LayerAlbedo::new(masking, alpha, reflectance.base_color, 1.0).at(cos_o) * metallic
            } else {
                Vec3::ZERO
            };
            let specular = luminance(layer_at_wo * (1.0 - metallic) + conductor);
            let diffuse = luminance(diffuse);
            if specular + diffuse > 0.0 { specular / (specular + diffuse) } else { 1.0 }
        } else {
            0.0
        };
        Self { reflectance, masking, alpha, layer, diffuse_scale, specular_probability }
    }

    fn eval(&self, wo: Vec3, wi: Vec3) -> Vec3 {
        if wi.z <= 0.0 {
            return Vec3::ZERO;
        }
        // Kelemen and Szirmay-Kalos's coupling: the base sees what the layer
        // does not reflect, on the way in and on the way out.
        let mut f = self.diffuse_scale * (Vec3::ONE - self.layer.at(wi.z.min(1.0))) * FRAC_1_PI;
        if wo.z > 0.0 {
            let half = (wo + wi).normalize_or_zero();
            let cos_half = wo.dot(half).abs().min(1.0);
            let metallic = self.reflectance.metallic;
            let dielectric = schlick(self.reflectance.dielectric_f0, self.reflectance.dielectric_f90, cos_half);
            let conductor = schlick(self.reflectance.base_color, 1.0, cos_half);
            let fresnel = dielectric * (1.0 - metallic) + conductor * metallic;
            f += fresnel * specular_lobe(wo, wi, half, self.alpha * self.alpha, self.masking);
        }
        f
    }

    fn pdf(&self, wo: Vec3, wi: Vec3) -> f32 {
        if wi.z <= 0.0 {
            return 0.0;
        }
        let diffuse = wi.z * FRAC_1_PI;
        if self.specular_probability == 0.0 {
            return diffuse;
        }
        let half = (wo + wi).normalize_or_zero();
        let alpha2 = self.alpha * self.alpha;
        // The visible-normal density of `half`, times the reflection's Jacobian 1 / (4 wo.h).
        let specular = smith_g1(wo, alpha2) * ggx_d(half, alpha2) / (4.0 * wo.z);
        self.specular_probability * specular + (1.0 - self.specular_probability) * diffuse
    }
}

/// The GGX lobe without its Fresnel term: D G / (4 cos_o cos_i).
fn specular_lobe(wo: Vec3, wi: Vec3, half: Vec3, alpha2: f32, masking: Masking) -> f32 {
    ggx_d(half, alpha2) * shadowing(wo, wi, alpha2, masking) / (4.0 * wo.z * wi.z)
}

/// Smith's masking-shadowing G(wo, wi) in the chosen form, both above the horizon.
fn shadowing(wo: Vec3, wi: Vec3, alpha2: f32, masking: Masking) -> f32 {
    match masking {
        Masking::HeightCorrelated => 1.0 / (1.0 + smith_lambda(wo, alpha2) + smith_lambda(wi, alpha2)),
        Masking::Separable => smith_g1(wo, alpha2) * smith_g1(wi, alpha2),
    }
}

/// Schlick's Fresnel term, from `f0` at normal incidence to `f90` at grazing.
fn schlick(f0: Vec3, f90: f32, cosine: f32) -> Vec3 {
    let w = (1.0 - cosine).powi(5);
    f0 + (Vec3::splat(f90) - f0) * w
}

/// The directional albedo E(cos) of a GGX lobe with Schlick's Fresnel from
/// `f0` to `f90`, per channel, and its cosine-weighted mean over the
/// hemisphere. Schlick's term is linear in f0 and f90, so E = f0 A + f90 B
/// with A and B tabulated once over (cos, roughness).
struct LayerAlbedo {
    f0: Vec3,
    f90: f32,
    /// A and B at each tabulated cosine for this alpha, and their means.
    table: &'static AlbedoTable,
    roughness: f32,
}

impl LayerAlbedo {
    fn new(masking: Masking, alpha: f32, f0: Vec3, f90: f32) -> Self {
        Self { f0, f90, table: AlbedoTable::get(masking), roughness: alpha.sqrt() }
    }

    fn at(&self, cosine: f32) -> Vec3 {
        let (a, b) = self.table.lookup(cosine, self.roughness);
        self.f0 * a + Vec3::splat(self.f90 * b)
    }

    fn mean(&self) -> Vec3 {
        let (a, b) = self.table.mean(self.roughness);
        self.f0 * a + Vec3::splat(self.f90 * b)
    }
}

const TABLE_COSINES: usize = 64;
const TABLE_ROUGHNESSES: usize = 32;
/// Visible normals per table entry (a stratified grid of this side squared).
#[cfg(test)]
const TABLE_STRATA: usize = 48;

/// A and B (see [`LayerAlbedo`]) at cosines i / (N - 1) (the first at
/// 0.001) and roughnesses j / (M - 1), and their cosine-weighted means.
struct AlbedoTable {
    a: Vec<f32>,
    b: Vec<f32>,
    mean_a: Vec<f32>,
    mean_b: Vec<f32>,
}

/// Both masking forms' tables as [`AlbedoTable::compute`] gives them, little-endian
/// f32 in the order of [`AlbedoTable::to_bytes`]: computing them takes 0.2 s a
/// form, which every process that rendered a glossy surface paid before its
/// first path. A test checks them against the computation.
const EMBEDDED_ALBEDO_TABLES: &[u8] = include_bytes!("bsdf/albedo_tables.bin");
const ALBEDO_TABLE_FLOATS: usize = 2 * TABLE_COSINES * TABLE_ROUGHNESSES + 2 * TABLE_ROUGHNESSES;
const _: () = assert!(EMBEDDED_ALBEDO_TABLES.len() == 2 * ALBEDO_TABLE_FLOATS * 4);

impl AlbedoTable {
    fn get(masking: Masking) -> &'static Self {
        static TABLES: [std::sync::OnceLock<AlbedoTable>; 2] = [std::sync::OnceLock::new(), std::sync::OnceLock::new()];
        let index = Self::form_index(masking);
        TABLES[index].get_or_init(|| Self::embedded(masking))
    }

    fn form_index(masking: Masking) -> usize {
        match masking {
            Masking::HeightCorrelated => 0,
            Masking::Separable => 1,
        }
    }

    fn embedded(masking: Masking) -> Self {
        let start = Self::form_index(masking) * ALBEDO_TABLE_FLOATS * 4;
        let bytes = &EMBEDDED_ALBEDO_TABLES[start..start + ALBEDO_TABLE_FLOATS * 4];
        let mut values = bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]));
        let mut take = |n: usize| values.by_ref().take(n).collect::<Vec<f32>>();
        let (a, b) = (take(TABLE_COSINES * TABLE_ROUGHNESSES), take(TABLE_COSINES * TABLE_ROUGHNESSES));
        Self { a, b, mean_a: take(TABLE_ROUGHNESSES), mean_b: take(TABLE_ROUGHNESSES) }
    }

    #[cfg(test)]
    fn to_bytes(&self) -> Vec<u8> {
        [&self.a, &self.b, &self.mean_a, &self.mean_b].into_iter().flatten().flat_map(|v| v.to_le_bytes()).collect()
    }

    #[cfg(test)]
    fn cosine(i: usize) -> f32 {
        (i as f32 / (TABLE_COSINES - 1) as f32).max(1e-3)
    }

    /// Each entry by stratified visible-normal sampling, which resolves the
    /// narrowest lobes that a quadrature over directions would miss: how
    /// [`EMBEDDED_ALBEDO_TABLES`] was made.
    #[cfg(test)]
    fn compute(masking: Masking) -> Self {
        let mut a = vec![0.0; TABLE_COSINES * TABLE_ROUGHNESSES];
        let mut b = vec![0.0; TABLE_COSINES * TABLE_ROUGHNESSES];
        for j in 0..TABLE_ROUGHNESSES {
            let roughness = j as f32 / (TABLE_ROUGHNESSES - 1) as f32;
            let alpha = (roughness * roughness).max(MIN_ALPHA);
            let alpha2 = alpha * alpha;
            for i in 0..TABLE_COSINES {
                let cos = Self::cosine(i);
                let wo = Vec3::new((1.0 - cos * cos).sqrt(), 0.0, cos);
                let (mut sum_a, mut sum_b) = (0.0f64, 0.0f64);
                for k in 0..TABLE_STRATA * TABLE_STRATA {
                    let u = [(k / TABLE_STRATA) as f32 + 0.5, (k % TABLE_STRATA) as f32 + 0.5]
                        .map(|x| x / TABLE_STRATA as f32);
                    let half = sample_visible_normal(wo, alpha, u);
                    let wi = reflect(wo, half);
                    if wi.z <= 0.0 {
                        continue;
                    }
                    // f cos / pdf of the visible-normal sample, Fresnel aside: G / G1(wo).
                    let weight = shadowing(wo, wi, alpha2, masking) / smith_g1(wo, alpha2);
                    let w = f64::from((1.0 - wo.dot(half).clamp(0.0, 1.0)).powi(5));
                    sum_a += f64::from(weight) * (1.0 - w);
                    sum_b += f64::from(weight) * w;
                }
                let strata = (TABLE_STRATA * TABLE_STRATA) as f64;
                a[j * TABLE_COSINES + i] = (sum_a / strata) as f32;
                b[j * TABLE_COSINES + i] = (sum_b / strata) as f32;
            }
        }
        // The mean 2 \int E(mu) mu dmu of the piecewise-linear table, by the trapezoid rule.
        let mean = |values: &[f32]| -> Vec<f32> {
            (0..TABLE_ROUGHNESSES)
                .map(|j| {
                    let row = &values[j * TABLE_COSINES..(j + 1) * TABLE_COSINES];
                    let step = 1.0 / (TABLE_COSINES - 1) as f32;
                    (0..TABLE_COSINES - 1)
                        .map(|i| {
                            let (m0, m1) = (i as f32 * step, (i + 1) as f32 * step);
                            step * (row[i] * m0 + row[i + 1] * m1)
                        })
                        .sum()
                })
                .collect()
        };
        let (mean_a, mean_b) = (mean(&a), mean(&b));
        Self { a, b, mean_a, mean_b }
    }

    fn lookup(&self, cosine: f32, roughness: f32) -> (f32, f32) {
        let x = cosine.clamp(0.0, 1.0) * (TABLE_COSINES - 1) as f32;
        let y = roughness.clamp(0.0, 1.0) * (TABLE_ROUGHNESSES - 1) as f32;
        let (i, j) = ((x as usize).min(TABLE_COSINES - 2), (y as usize).min(TABLE_ROUGHNESSES - 2));
        let (fx, fy) = (x - i as f32, y - j as f32);
        let bilinear = |values: &[f32]| {
            let at = |i: usize, j: usize| values[j * TABLE_COSINES + i];
            let top = at(i, j) * (1.0 - fx) + at(i + 1, j) * fx;
            let bottom = at(i, j + 1) * (1.0 - fx) + at(i + 1, j + 1) * fx;
            top * (1.0 - fy) + bottom * fy
        };
        (bilinear(&self.a), bilinear(&self.b))
    }

    fn mean(&self, roughness: f32) -> (f32, f32) {
        let y = roughness.clamp(0.0, 1.0) * (TABLE_ROUGHNESSES - 1) as f32;
        let j = (y as usize).min(TABLE_ROUGHNESSES - 2);
        let fy = y - j as f32;
        let lerp = |values: &[f32]| values[j] * (1.0 - fy) + values[j + 1] * fy;
        (lerp(&self.mean_a), lerp(&self.mean_b))
    }
}

/// GGX normal distribution D(m) for alpha squared `alpha2`.
fn ggx_d(m: Vec3, alpha2: f32) -> f32 {
    if m.z <= 0.0 {
        return 0.0;
    }
    let d = m.z * m.z * (alpha2 - 1.0) + 1.0;
    alpha2 / (PI * d * d)
}

/// Smith's Lambda for GGX: (sqrt(1 + alpha^2 tan^2) - 1) / 2, for w above the horizon.
fn smith_lambda(w: Vec3, alpha2: f32) -> f32 {
    let cos2 = w.z * w.z;
    let tan2 = (1.0 - cos2).max(0.0) / cos2;
    0.5 * ((1.0 + alpha2 * tan2).sqrt() - 1.0)
}

/// Smith's masking of direction `w` for GGX: 1 / (1 + Lambda).
fn smith_g1(w: Vec3, alpha2: f32) -> f32 {
    if w.z <= 0.0 {
        return 0.0;
    }
    1.0 / (1.0 + smith_lambda(w, alpha2))
}

fn reflect(w: Vec3, normal: Vec3) -> Vec3 {
    normal * (2.0 * w.dot(normal)) - w
}

/// A microfacet normal drawn from GGX's distribution of normals visible from
/// `wo` (Heitz 2018, "Sampling the GGX Distribution of Visible Normals").
fn sample_visible_normal(wo: Vec3, alpha: f32, u: [f32; 2]) -> Vec3 {
    // The view direction in the hemisphere configuration (alpha = 1).
    let view = Vec3::new(alpha * wo.x, alpha * wo.y, wo.z).normalize();
    let length2 = view.x * view.x + view.y * view.y;
    let t1 = if length2 > 0.0 { Vec3::new(-view.y, view.x, 0.0) / length2.sqrt() } else { Vec3::X };
    let t2 = view.cross(t1);
    // A point on the projected disk, its lower half squeezed by the view's tilt.
    let radius = u[0].sqrt();
    let phi = TAU * u[1];
    let (sin, cos) = sin_cos(phi);
    let p1 = radius * cos;
    let mut p2 = radius * sin;
    let s = 0.5 * (1.0 + view.z);
    p2 = (1.0 - s) * (1.0 - p1 * p1).max(0.0).sqrt() + s * p2;
    let hemisphere = t1 * p1 + t2 * p2 + view * (1.0 - p1 * p1 - p2 * p2).max(0.0).sqrt();
    Vec3::new(alpha * hemisphere.x, alpha * hemisphere.y, hemisphere.z.max(0.0)).normalize()
}

pub(crate) mod lanes;
#[cfg(test)]
mod tests;
