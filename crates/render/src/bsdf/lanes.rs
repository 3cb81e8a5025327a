//! [`Lobes`](super::Lobes) of eight surface points at once, one a lane, for
//! the integrator's 8-wide stages: evaluating a light sample's direction
//! and drawing the BSDF sample for every lane, Lambertian and glossy lanes
//! side by side. Each function does the operations of its one-path
//! counterpart in the parent module in the same order, with no fused
//! multiply-adds, so that every lane gets its own `Lobes`'s bits; the
//! directional-albedo table is read by the one-path lookup, lane by lane.

use std::f32::consts::{FRAC_1_PI, PI, TAU};

use frames::Masking;
use glam::Vec3;
use wide::{CmpEq, CmpGt, CmpLe, CmpLt, f32x8};

use super::{AlbedoTable, Bsdf, MIN_ALPHA, ONE_MINUS_EPSILON};
use crate::lanes::{
    LANES, Lane, Vec3x8, basis_lanes, cosine_hemisphere_direction, each_lane, gather, lanes_where, luminance_lanes,
    negate,
};
use crate::sincos::sin_cos_lanes;

/// Eight BSDFs, each for the direction its light leaves towards.
pub(crate) struct LobesLanes {
    normal: Vec3x8,
    base_color: Vec3x8,
    /// The glossy lanes' state; `None` where every lane is Lambertian.
    glossy: Option<GlossyLanes>,
}

/// Directions drawn from [`LobesLanes`]: [`super::BsdfSample`], 8-wide.
pub(crate) struct BsdfSampleLanes {
    pub direction: Vec3x8,
    /// f cos(theta_i) / pdf.
    pub weight: Vec3x8,
    pub pdf: f32x8,
    /// Bit i set where lane i drew a direction (where
    /// [`Lobes::sample`](super::Lobes::sample) gives `Some`).
    pub drawn: u32,
}

impl LobesLanes {
    /// Lambertian BSDFs about `normal`, reflecting `base_color`.
    pub(crate) fn lambertian(normal: Vec3x8, base_color: Vec3x8) -> Self {
        Self { normal, base_color, glossy: None }
    }

    /// [`Bsdf::towards`] for each lane's BSDF and outgoing direction; a lane
    /// without a BSDF is Lambertian and black.
    pub(crate) fn towards(bsdfs: [Option<&Bsdf>; LANES], outgoing: Vec3x8) -> Self {
        let normal = Vec3x8::gather(|lane| bsdfs[lane].map_or(Vec3::Z, |bsdf| bsdf.normal));
        let base_color = Vec3x8::gather(|lane| bsdfs[lane].map_or(Vec3::ZERO, |bsdf| bsdf.reflectance.base_color));
        let glossy_lanes = lanes_where(|lane| bsdfs[lane].is_some_and(|bsdf| !bsdf.lambertian));
        let glossy = (glossy_lanes != 0).then(|| GlossyLanes::new(&bsdfs, glossy_lanes, normal, base_color, outgoing));
        Self { normal, base_color, glossy }
    }

    pub(crate) fn normal(&self) -> Vec3x8 {
        self.normal
    }

    pub(crate) fn base_color(&self) -> Vec3x8 {
        self.base_color
    }

    /// f(wo, wi) and the density [`Self::sample`] gives `wi`, per lane; zero
    /// for directions below the lane's shading hemisphere.
    pub(crate) fn eval(&self, wi: Vec3x8) -> (Vec3x8, f32x8) {
        let cos_i = wi.dot(self.normal);
        let below = cos_i.cmp_le(f32x8::ZERO);
        let mut f = self.base_color * f32x8::splat(FRAC_1_PI);
        let mut pdf = cos_i * FRAC_1_PI;
        if let Some(glossy) = &self.glossy {
            let wi = glossy.local_of(wi, self.normal);
            let (glossy_f, glossy_pdf) = glossy.eval_and_pdf(wi, self.base_color);
            f = f.select(glossy.lanes, glossy_f);
            pdf = select(glossy.lanes, glossy_pdf, pdf);
        }
        (f.select_mask(below, Vec3x8::splat(Vec3::ZERO)), below.blend(f32x8::ZERO, pdf))
    }

    /// Draws a direction per lane from two uniform numbers each.
    pub(crate) fn sample(&self, [u0, u1]: [f32x8; 2]) -> BsdfSampleLanes {
        let angle = sin_cos_lanes(f32x8::splat(TAU) * u1);
        let Some(glossy) = &self.glossy else {
            let direction = cosine_hemisphere_direction(self.normal, basis_lanes(self.normal), u0, angle);
            return self.lambertian_sample(direction);
        };
        let p_specular = glossy.specular_probability;
        let specular_lanes = glossy.lanes & u0.cmp_lt(p_specular).move_mask() as u32;
        // The glossy lanes' diffuse draws rescale u0 to the diffuse lobe's
        // share; Lambertian lanes draw the hemisphere from u0 as it is.
        let u_diffuse = ((u0 - p_specular) / (f32x8::ONE - p_specular)).min(f32x8::splat(ONE_MINUS_EPSILON));
        let u_diffuse = select(glossy.lanes, u_diffuse, u0);
        let frame = (glossy.tangent, glossy.bitangent);
        let diffuse = cosine_hemisphere_direction(self.normal, frame, u_diffuse, angle);
        let u_specular = (u0 / p_specular).min(f32x8::splat(ONE_MINUS_EPSILON));
        let microfacet = sample_visible_normals(glossy.wo, glossy.alpha, u_specular, angle);
        let specular = glossy.world_of(reflect(glossy.wo, microfacet), self.normal);
        let direction = diffuse.select(specular_lanes, specular);

        let lambertian = self.lambertian_sample(direction);
        let wi = glossy.local_of(direction, self.normal);
        let (f, pdf) = glossy.eval_and_pdf(wi, self.base_color);
        let drawn = (wi.z.cmp_gt(f32x8::ZERO) & pdf.cmp_gt(f32x8::ZERO)).move_mask() as u32;
        BsdfSampleLanes {
            direction,
            weight: lambertian.weight.select(glossy.lanes, f * (wi.z / pdf)),
            pdf: select(glossy.lanes, pdf, lambertian.pdf),
            drawn: lambertian.drawn & !glossy.lanes | drawn & glossy.lanes,
        }
    }

    /// The Lambertian BSDF's sample along a cosine-weighted `direction`.
    fn lambertian_sample(&self, direction: Vec3x8) -> BsdfSampleLanes {
        let cosine = direction.dot(self.normal);
        BsdfSampleLanes {
            direction,
            // f cos / pdf is the reflectance.
            weight: self.base_color,
            pdf: cosine * FRAC_1_PI,
            drawn: cosine.cmp_gt(f32x8::ZERO).move_mask() as u32,
        }
    }
}

/// `when_set` in the lanes whose bit is set in `lanes`, `otherwise` elsewhere.
fn select(lanes: u32, when_set: f32x8, otherwise: f32x8) -> f32x8 {
    Vec3x8::lane_mask(lanes).blend(when_set, otherwise)
}

/// [`super::Glossy`] and its frame for eight outgoing directions; lanes that
/// are not glossy hold whatever the arithmetic gives them.
struct GlossyLanes {
    /// Bit i set where lane i is glossy.
    lanes: u32,
    tangent: Vec3x8,
    bitangent: Vec3x8,
    /// The outgoing direction in the local frame.
    wo: Vec3x8,
    alpha: f32x8,
    /// The table's roughness (alpha's square root), lane by lane.
    roughness: [f32; LANES],
    metallic: f32x8,
    dielectric_f0: Vec3x8,
    dielectric_f90: f32x8,
    table: &'static AlbedoTable,
    masking: Masking,
    diffuse_scale: Vec3x8,
    specular_probability: f32x8,
}

impl GlossyLanes {
    fn new(bsdfs: &[Option<&Bsdf>; LANES], lanes: u32, normal: Vec3x8, base_color: Vec3x8, outgoing: Vec3x8) -> Self {
        let reflectance = |lane: usize| bsdfs[lane].filter(|_| lanes & 1 << lane != 0).map(|bsdf| bsdf.reflectance);
        let masking = bsdfs.iter().flatten().next().map_or(Masking::default(), |bsdf| bsdf.masking);
        let (tangent, bitangent) = basis_lanes(normal);
        let wo = Vec3x8 { x: outgoing.dot(tangent), y: outgoing.dot(bitangent), z: outgoing.dot(normal) };
        let alphas: [f32; LANES] = each_lane(|lane| reflectance(lane).map_or(1.0, |r| r.alpha.max(MIN_ALPHA)));
        let roughness = alphas.map(f32::sqrt);
        let metallic = gather(|lane| reflectance(lane).map_or(0.0, |r| r.metallic));
        let dielectric_f0 = Vec3x8::gather(|lane| reflectance(lane).map_or(Vec3::ZERO, |r| r.dielectric_f0));
        let dielectric_f90 = gather(|lane| reflectance(lane).map_or(0.0, |r| r.dielectric_f90));
        let table = AlbedoTable::get(masking);
        let cos_o = f32x8::from(each_lane(|lane| wo.z.lane(lane).clamp(0.0, 1.0)));
        let (a, b) = lookups(table, cos_o, &roughness);
        let layer_at_wo = dielectric_f0 * a + Vec3x8::splat_lanes(dielectric_f90 * b);
        let (mean_a, mean_b) = {
            let means: [(f32, f32); LANES] = each_lane(|lane| table.mean(roughness[lane]));
            (f32x8::from(means.map(|m| m.0)), f32x8::from(means.map(|m| m.1)))
        };
        let layer_mean = dielectric_f0 * mean_a + Vec3x8::splat_lanes(dielectric_f90 * mean_b);
        let one = Vec3x8::splat(Vec3::ONE);
        let diffuse = base_color * (one - layer_at_wo) * (f32x8::ONE - metallic);
        let diffuse_scale = diffuse / (one - layer_mean).max(Vec3x8::splat(Vec3::splat(super::LEAST_DIFFUSE_SHARE)));
        // Each lobe's share of what the surface reflects towards wo; the
        // conductor's albedo is the dielectric layer's table read at f0 =
        // base colour and f90 = 1.
        let metal_lanes = metallic.cmp_gt(f32x8::ZERO);
        let conductor =
            Vec3x8::splat(Vec3::ZERO).select_mask(metal_lanes, (base_color * a + Vec3x8::splat_lanes(b)) * metallic);
        let specular = luminance_lanes(layer_at_wo * (f32x8::ONE - metallic) + conductor);
        let diffuse_share = luminance_lanes(diffuse);
        let total = specular + diffuse_share;
        let share = total.cmp_gt(f32x8::ZERO).blend(specular / total, f32x8::ONE);
        let specular_probability = wo.z.cmp_gt(f32x8::ZERO).blend(share, f32x8::ZERO);
        Self {
            lanes,
            tangent,
            bitangent,
            wo,
            alpha: f32x8::from(alphas),
            roughness,
            metallic,
            dielectric_f0,
            dielectric_f90,
            table,
            masking,
            diffuse_scale,
            specular_probability,
        }
    }

    fn local_of(&self, v: Vec3x8, normal: Vec3x8) -> Vec3x8 {
        Vec3x8 { x: v.dot(self.tangent), y: v.dot(self.bitangent), z: v.dot(normal) }
    }

    fn world_of(&self, v: Vec3x8, normal: Vec3x8) -> Vec3x8 {
        self.tangent * v.x + self.bitangent * v.y + normal * v.z
    }

    /// [`super::Glossy::eval`] and [`super::Glossy::pdf`] at local `wi`,
    /// which share the half vector and its microfacet density.
    fn eval_and_pdf(&self, wi: Vec3x8, base_color: Vec3x8) -> (Vec3x8, f32x8) {
        let wo = self.wo;
        let one = Vec3x8::splat(Vec3::ONE);
        let below = wi.z.cmp_le(f32x8::ZERO);
        let half = (wo + wi).normalize_or_zero();
        let alpha2 = self.alpha * self.alpha;
        let density = ggx_d(half, alpha2);

        let (a, b) = lookups(self.table, wi.z.min(f32x8::ONE), &self.roughness);
        let layer_at_wi = self.dielectric_f0 * a + Vec3x8::splat_lanes(self.dielectric_f90 * b);
        // Kelemen and Szirmay-Kalos's coupling, as the one-path lobe has it.
        let diffuse = self.diffuse_scale * (one - layer_at_wi) * f32x8::splat(FRAC_1_PI);
        let cos_half = wo.dot(half).abs().min(f32x8::ONE);
        let w = pow5(f32x8::ONE - cos_half);
        let dielectric = self.dielectric_f0 + (Vec3x8::splat_lanes(self.dielectric_f90) - self.dielectric_f0) * w;
        let conductor = base_color + (one - base_color) * w;
        let fresnel = dielectric * (f32x8::ONE - self.metallic) + conductor * self.metallic;
        let lobe = density * self.shadowing(wo, wi, alpha2) / (f32x8::splat(4.0) * wo.z * wi.z);
        let with_specular = diffuse + fresnel * lobe;
        let f = diffuse.select_mask(wo.z.cmp_gt(f32x8::ZERO), with_specular);

        let diffuse_pdf = wi.z * FRAC_1_PI;
        // The visible-normal density of `half`, times the reflection's Jacobian 1 / (4 wo.h).
        let specular_pdf = smith_g1(wo, alpha2) * density / (f32x8::splat(4.0) * wo.z);
        let p = self.specular_probability;
        let mixture = p * specular_pdf + (f32x8::ONE - p) * diffuse_pdf;
        let pdf = p.cmp_eq(f32x8::ZERO).blend(diffuse_pdf, mixture);
        (f.select_mask(below, Vec3x8::splat(Vec3::ZERO)), below.blend(f32x8::ZERO, pdf))
    }

    /// [`super::shadowing`] for both directions above the horizon.
    fn shadowing(&self, wo: Vec3x8, wi: Vec3x8, alpha2: f32x8) -> f32x8 {
        match self.masking {
            Masking::HeightCorrelated => {
                f32x8::ONE / (f32x8::ONE + smith_lambda(wo, alpha2) + smith_lambda(wi, alpha2))
            }
            Masking::Separable => smith_g1(wo, alpha2) * smith_g1(wi, alpha2),
        }
    }
}

/// The table's A and B at each lane's cosine and roughness: the one-path
/// lookup, lane by lane.
fn lookups(table: &AlbedoTable, cosine: f32x8, roughness: &[f32; LANES]) -> (f32x8, f32x8) {
    let cosines = cosine.to_array();
    let values: [(f32, f32); LANES] = each_lane(|lane| table.lookup(cosines[lane], roughness[lane]));
    (f32x8::from(values.map(|v| v.0)), f32x8::from(values.map(|v| v.1)))
}

/// `x.powi(5)` as LLVM expands it: x times the square of x's square.
fn pow5(x: f32x8) -> f32x8 {
    let square = x * x;
    x * (square * square)
}

/// [`super::ggx_d`], 8-wide.
fn ggx_d(m: Vec3x8, alpha2: f32x8) -> f32x8 {
    let d = m.z * m.z * (alpha2 - f32x8::ONE) + f32x8::ONE;
    let value = alpha2 / (f32x8::splat(PI) * d * d);
    m.z.cmp_le(f32x8::ZERO).blend(f32x8::ZERO, value)
}

/// [`super::smith_lambda`], 8-wide.
fn smith_lambda(w: Vec3x8, alpha2: f32x8) -> f32x8 {
    let cos2 = w.z * w.z;
    let tan2 = (f32x8::ONE - cos2).max(f32x8::ZERO) / cos2;
    f32x8::splat(0.5) * ((f32x8::ONE + alpha2 * tan2).sqrt() - f32x8::ONE)
}

/// [`super::smith_g1`], 8-wide.
fn smith_g1(w: Vec3x8, alpha2: f32x8) -> f32x8 {
    let value = f32x8::ONE / (f32x8::ONE + smith_lambda(w, alpha2));
    w.z.cmp_le(f32x8::ZERO).blend(f32x8::ZERO, value)
}

/// [`super::reflect`], 8-wide.
fn reflect(w: Vec3x8, normal: Vec3x8) -> Vec3x8 {
    normal * (f32x8::splat(2.0) * w.dot(normal)) - w
}

/// [`super::sample_visible_normal`] for each lane, given `u0` and the sine
/// and cosine of `TAU * u1`.
fn sample_visible_normals(wo: Vec3x8, alpha: f32x8, u0: f32x8, (sin, cos): (f32x8, f32x8)) -> Vec3x8 {
    let one = f32x8::ONE;
    let view = Vec3x8 { x: alpha * wo.x, y: alpha * wo.y, z: wo.z }.normalize();
    let length2 = view.x * view.x + view.y * view.y;
    let length = length2.sqrt();
    let t1 = Vec3x8 { x: negate(view.y) / length, y: view.x / length, z: f32x8::ZERO / length };
    let t1 = Vec3x8::splat(Vec3::X).select_mask(length2.cmp_gt(f32x8::ZERO), t1);
    let t2 = view.cross(t1);
    let radius = u0.sqrt();
    let p1 = radius * cos;
    let p2 = radius * sin;
    let s = f32x8::splat(0.5) * (one + view.z);
    let p2 = (one - s) * (one - p1 * p1).max(f32x8::ZERO).sqrt() + s * p2;
    let hemisphere = t1 * p1 + t2 * p2 + view * (one - p1 * p1 - p2 * p2).max(f32x8::ZERO).sqrt();
    Vec3x8 { x: alpha * hemisphere.x, y: alpha * hemisphere.y, z: hemisphere.z.max(f32x8::ZERO) }.normalize()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::Reflectance;
    use crate::sampler::Sampler;
    use crate::sampling::sample_cosine_hemisphere;

    fn bits(v: Vec3) -> [u32; 3] {
        v.to_array().map(f32::to_bits)
    }

    /// Every lane's value, density and sample against its own one-path
    /// `Lobes`, over Lambertian, conductor, dielectric and blended BSDFs of
    /// several roughnesses, mixed in one batch.
    #[test]
    fn each_lane_gets_the_bits_of_its_own_lobes() {
        let colour = Vec3::new(0.9, 0.6, 0.3);
        let reflectances: Vec<Reflectance> = [0.0, 0.5, 1.0]
            .into_iter()
            .flat_map(|metallic| {
                [0.001, 0.05, 0.3, 1.0].map(|alpha| Reflectance {
                    base_color: colour,
                    metallic,
                    alpha,
                    dielectric_f0: Vec3::splat(0.04),
                    dielectric_f90: 1.0,
                })
            })
            .chain([Reflectance::lambertian(colour)])
            .collect();
        let mut sampler = Sampler::new(5, 0, 0, 0);
        for masking in [Masking::HeightCorrelated, Masking::Separable] {
            for round in 0..400 {
                let normals: [Vec3; LANES] =
                    each_lane(|_| sample_cosine_hemisphere(Vec3::new(0.2, 0.9, -0.1).normalize(), sampler.next_2d()));
                let bsdfs: [Option<Bsdf>; LANES] = each_lane(|lane| {
                    let reflectance = reflectances[(round * LANES + lane) % reflectances.len()];
                    (lane != 6).then(|| Bsdf::new(normals[lane], reflectance, masking))
                });
                let outgoing: [Vec3; LANES] =
                    each_lane(|lane| sample_cosine_hemisphere(normals[lane], sampler.next_2d()));
                let incoming: [Vec3; LANES] = each_lane(|_| {
                    let [a, b] = sampler.next_2d();
                    let (z, phi) = (1.0 - 2.0 * a, TAU * b);
                    let r = (1.0 - z * z).max(0.0).sqrt();
                    Vec3::new(r * phi.cos(), r * phi.sin(), z)
                });
                let draws: [[f32; 2]; LANES] = each_lane(|_| sampler.next_2d());
                let lanes =
                    LobesLanes::towards(each_lane(|lane| bsdfs[lane].as_ref()), Vec3x8::gather(|lane| outgoing[lane]));
                let (f, pdf) = lanes.eval(Vec3x8::gather(|lane| incoming[lane]));
                let drawn = lanes.sample([0, 1].map(|axis| f32x8::from(draws.map(|u| u[axis]))));
                for lane in (0..LANES).filter(|&lane| bsdfs[lane].is_some()) {
                    let lobes = bsdfs[lane].as_ref().unwrap().towards(outgoing[lane]);
                    let (f_alone, pdf_alone) = lobes.eval(incoming[lane]);
                    let case = format!("{masking:?}, {:?}", bsdfs[lane].unwrap().reflectance);
                    assert_eq!(bits(f.lane(lane)), bits(f_alone), "eval {case}");
                    assert_eq!(pdf.lane(lane).to_bits(), pdf_alone.to_bits(), "pdf {case}");
                    let alone = lobes.sample(draws[lane]);
                    assert_eq!(drawn.drawn & 1 << lane != 0, alone.is_some(), "drawn {case}");
                    if let Some(alone) = alone {
                        assert_eq!(bits(drawn.direction.lane(lane)), bits(alone.direction), "direction {case}");
                        assert_eq!(bits(drawn.weight.lane(lane)), bits(alone.weight), "weight {case}");
                        assert_eq!(drawn.pdf.lane(lane).to_bits(), alone.pdf.to_bits(), "sample pdf {case}");
                    }
                }
            }
        }
    }
}
