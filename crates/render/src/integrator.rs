//! The path tracer: direct light at every surface vertex by next-event
//! estimation and by the BSDF sample, combined by multiple importance sampling,
//! over `max_bounces` indirect bounces (sppkit's data uses one).

use std::f32::consts::FRAC_1_PI;

use glam::{Vec2, Vec3};
use scene::{Material, Scene};

use crate::bvh::{Bvh, Hit, interpolate};
use crate::light::Lights;
use crate::material;
use crate::sampler::Sampler;
use crate::sampling::{luminance, power_heuristic, sample_cosine_hemisphere};

/// What one camera sample returns: radiance and the first-hit features.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PathSample {
    pub radiance: Vec3,
    /// Reflectance at the first hit; 1 where the camera sees light emitted
    /// (by a surface, the sky or the sun) or nothing, so that dividing colour
    /// by albedo leaves those pixels unchanged.
    pub albedo: Vec3,
    /// Shading normal at the first hit, turned towards the camera; the
    /// direction back to the camera where the ray escapes.
    pub normal: Vec3,
    /// Distance to the first hit; `None` where the ray escapes.
    pub depth: Option<f32>,
}

/// A point on a surface as the integrator needs it.
struct Surface<'a> {
    point: Vec3,
    /// Unit geometric normal on the side the ray came from.
    geometric_normal: Vec3,
    /// Unit shading normal, in the same hemisphere as `geometric_normal`.
    shading_normal: Vec3,
    /// Cosine between the ray and the geometric normal of the front face;
    /// positive when the front (emitting) side was hit.
    front_cosine: f32,
    material: &'a Material,
    reflectance: Vec3,
    /// Texture coordinates of both UV sets at the point.
    uvs: [Vec2; 2],
}

pub struct Integrator<'a> {
    pub scene: &'a Scene,
    pub bvh: &'a Bvh,
    pub lights: &'a Lights,
    pub max_bounces: u32,
}

impl<'a> Integrator<'a> {
    /// Radiance arriving at `origin` from `direction`.
    pub fn sample(&self, origin: Vec3, direction: Vec3, sampler: &mut Sampler) -> PathSample {
        let (first, vertex) = self.first_vertex(origin, direction);
        let Some((mut surface, emitted)) = vertex else {
            // The camera sees the environment directly: no other strategy finds it.
            let radiance = self.lights.escaped(direction, -direction).iter().map(|(l, _)| *l).sum();
            return PathSample { radiance, ..first };
        };
        // Emitters seen by the camera count fully.
        let mut radiance = emitted;
        let mut throughput = Vec3::ONE;

        for bounce in 0..=self.max_bounces {
            debug_assert!(throughput.is_finite(), "throughput {throughput} at bounce {bounce}");
            // Next-event estimation: one emitter sample, shadow ray, MIS against the BSDF.
            radiance += throughput * self.direct_light(&surface, sampler);

            // BSDF sample: cosine-weighted about the shading normal.
            let to_next = sample_cosine_hemisphere(surface.shading_normal, sampler.next_2d());
            let cosine = to_next.dot(surface.shading_normal);
            if to_next.dot(surface.geometric_normal) <= 0.0 || cosine <= 0.0 {
                break;
            }
            let bsdf_pdf = cosine * FRAC_1_PI;
            // Lambertian: f cos / pdf is the reflectance.
            throughput *= surface.reflectance;
            if throughput == Vec3::ZERO {
                break;
            }
            let origin = offset(surface.point, surface.geometric_normal);
            // The last vertex's BSDF ray only looks for light: without emissive
            // surfaces, only light from the sky or sun can arrive, which needs an
            // occlusion test, not the closest hit.
            if bounce == self.max_bounces && !self.lights.has_emissive_triangles() {
                if !self.bvh.occluded(self.scene, origin, to_next, f32::INFINITY) {
                    for (emitted, light_pdf) in self.lights.escaped(to_next, surface.shading_normal) {
                        radiance += throughput * emitted * power_heuristic(bsdf_pdf, light_pdf);
                    }
                }
                break;
            }
            let Some(hit) = self.bvh.closest_hit(self.scene, origin, to_next, f32::INFINITY) else {
                // The BSDF sample left the scene: the sun and sky it sees, MIS-weighted.
                for (emitted, light_pdf) in self.lights.escaped(to_next, surface.shading_normal) {
                    radiance += throughput * emitted * power_heuristic(bsdf_pdf, light_pdf);
                }
                break;
            };
            let next = self.surface(origin, to_next, hit);
            // An emitter found by the BSDF sample, MIS-weighted against light sampling.
            if next.material.emits_towards(next.front_cosine) {
                let light_pdf = self.lights.triangle_pdf(hit.triangle, hit.distance, next.front_cosine.abs());
                radiance += throughput * self.emitted(&next) * power_heuristic(bsdf_pdf, light_pdf);
            }
            // The last vertex only gathers direct light through its BSDF ray above.
            if bounce == self.max_bounces {
                break;
            }
            surface = next;
        }
        PathSample { radiance, ..first }
    }

    /// The first-hit features of the ray from `origin` along `direction`, with
    /// no radiance: what [`Self::sample`] returns besides its radiance.
    pub fn first_hit(&self, origin: Vec3, direction: Vec3) -> PathSample {
        self.first_vertex(origin, direction).0
    }

    /// The features of the first hit (radiance zero), and the surface hit
    /// with the light it emits towards `origin`; `None` where the ray escapes.
    fn first_vertex(&self, origin: Vec3, direction: Vec3) -> (PathSample, Option<(Surface<'a>, Vec3)>) {
        let Some(hit) = self.bvh.closest_hit(self.scene, origin, direction, f32::INFINITY) else {
            return (PathSample { radiance: Vec3::ZERO, albedo: Vec3::ONE, normal: -direction, depth: None }, None);
        };
        let surface = self.surface(origin, direction, hit);
        let emitted = self.emitted(&surface);
        let first = PathSample {
            radiance: Vec3::ZERO,
            albedo: if emitted.max_element() > 0.0 { Vec3::ONE } else { surface.reflectance },
            normal: surface.shading_normal,
            depth: Some(hit.distance),
        };
        (first, Some((surface, emitted)))
    }

    /// One light sample at `surface`, MIS-weighted against BSDF sampling.
    fn direct_light(&self, surface: &Surface, sampler: &mut Sampler) -> Vec3 {
        let choice = sampler.next_1d();
        let u = sampler.next_2d();
        let Some(light) = self.lights.sample(self.scene, surface.point, surface.shading_normal, choice, u) else {
            return Vec3::ZERO;
        };
        let cosine = light.direction.dot(surface.shading_normal);
        if light.direction.dot(surface.geometric_normal) <= 0.0 || cosine <= 0.0 || luminance(light.radiance) <= 0.0 {
            return Vec3::ZERO;
        }
        // The shadow ray joins points moved off both surfaces, so that at grazing
        // angles it hits neither the receiver nor the emitter it aims at.
        let origin = offset(surface.point, surface.geometric_normal);
        let (shadow_direction, max_distance) = if light.distance.is_finite() {
            let target = offset(surface.point + light.direction * light.distance, light.emitter_normal);
            let to_target = target - origin;
            let length = to_target.length();
            (to_target / length, length * (1.0 - 1e-4))
        } else {
            (light.direction, f32::INFINITY)
        };
        if self.bvh.occluded(self.scene, origin, shadow_direction, max_distance) {
            return Vec3::ZERO;
        }
        let bsdf_pdf = cosine * FRAC_1_PI;
        let weight = if light.is_delta { 1.0 } else { power_heuristic(light.pdf, bsdf_pdf) };
        surface.reflectance * FRAC_1_PI * cosine * light.radiance * (weight / light.pdf)
    }

    fn emitted(&self, surface: &Surface) -> Vec3 {
        if surface.material.emits_towards(surface.front_cosine) {
            material::emission(surface.material, &self.scene.textures, surface.uvs)
        } else {
            Vec3::ZERO
        }
    }

    fn surface(&self, origin: Vec3, direction: Vec3, hit: Hit) -> Surface<'a> {
        let triangle = &self.scene.triangles[hit.triangle as usize];
        let material = &self.scene.materials[triangle.material as usize];
        let front = triangle.edge_cross().normalize();
        let front_cosine = -direction.dot(front);
        let geometric_normal = if front_cosine > 0.0 { front } else { -front };
        let mut shading_normal = interpolate(triangle.normals, hit.barycentric).normalize_or(geometric_normal);
        if shading_normal.dot(geometric_normal) < 0.0 {
            shading_normal = -shading_normal;
        }
        let uv = triangle.uvs.map(|set| interpolate(set, hit.barycentric));
        Surface {
            point: origin + direction * hit.distance,
            geometric_normal,
            shading_normal,
            front_cosine,
            material,
            reflectance: material::reflectance(material, &self.scene.textures, uv),
            uvs: uv,
        }
    }
}

/// How far ray origins move off their surface: relative to the coordinates'
/// magnitude, so that it outgrows f32 rounding at any scale.
fn ray_epsilon(point: Vec3) -> f32 {
    2e-5 * (1.0 + point.abs().max_element())
}

fn offset(point: Vec3, normal: Vec3) -> Vec3 {
    point + normal * ray_epsilon(point)
}
