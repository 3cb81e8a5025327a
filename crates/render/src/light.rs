//! Emitters and next-event estimation: emissive triangles (uniform in area),
//! the sun (uniform in its cone) and the sky (cosine-weighted about the
//! receiving surface's normal), one of them chosen per sample in proportion
//! to an estimate of the power it delivers to the scene.

use std::f32::consts::{FRAC_1_PI, PI, TAU};

use glam::{Vec2, Vec3};
use scene::{PunctualLight, Scene, Sun};

use crate::bvh::interpolate;
use crate::material;
use crate::sampling::{luminance, sample_cone, sample_cosine_hemisphere};

/// A direction towards an emitter, with what arrives along it.
#[derive(Clone, Copy, Debug)]
pub struct LightSample {
    pub direction: Vec3,
    /// Distance to the sampled point; infinite for the sun and sky.
    pub distance: f32,
    pub radiance: Vec3,
    /// Solid-angle density of the direction, including the choice of emitter.
    pub pdf: f32,
    /// Unit normal of the sampled emitter's surface, facing the receiver;
    /// zero for lights that are not surfaces.
    pub emitter_normal: Vec3,
    /// A point or directional light: no other strategy can find it, so its
    /// sample takes the whole MIS weight, and `radiance` holds the irradiance
    /// it delivers to a surface facing it.
    pub is_delta: bool,
}

pub(crate) struct EmissiveTriangle {
    pub triangle: u32,
    pub area: f32,
    /// Unit geometric normal of the emitting (front) side.
    pub normal: Vec3,
    /// The material's emission factor: what light selection weighs by (the
    /// emission texture, if any, modulates each sample's radiance).
    emission: Vec3,
}

/// The sun with its disk's trigonometry done once: every light sample and
/// escaped ray needs it, and `sin` and `cos` cost more than the rest of them.
#[derive(Clone, Copy, Debug)]
pub(crate) struct SunDisk {
    pub direction: Vec3,
    pub radiance: Vec3,
    cos_half_angle: f32,
    pub one_minus_cos_half_angle: f32,
    pub solid_angle: f32,
}

/// An emitter that [`Lights::choose`] picks.
#[derive(Clone, Copy)]
pub(crate) enum Emitter<'a> {
    Triangle(&'a EmissiveTriangle),
    Sun(&'a SunDisk),
    /// The sky, with its radiance.
    Sky(Vec3),
    Punctual(&'a PunctualLight),
}

impl SunDisk {
    fn new(sun: Sun) -> Self {
        Self {
            direction: sun.direction,
            radiance: sun.radiance,
            cos_half_angle: sun.half_angle.cos(),
            one_minus_cos_half_angle: sun.one_minus_cos_half_angle(),
            solid_angle: sun.solid_angle(),
        }
    }
}

pub struct Lights {
    triangles: Vec<EmissiveTriangle>,
    /// Scene triangle index to its entry in `triangles`, or `NOT_EMISSIVE`.
    emitter_of_triangle: Vec<u32>,
    sun: Option<SunDisk>,
    sky: Option<Vec3>,
    punctual: Vec<PunctualLight>,
    /// Choice probabilities: the emissive triangles, the sun, the sky, then
    /// the punctual lights.
    selection: Vec<f32>,
    cumulative: Vec<f32>,
    /// No emitter can be chosen: every choice probability is zero.
    empty: bool,
}

const NOT_EMISSIVE: u32 = u32::MAX;

impl Lights {
    pub fn new(scene: &Scene) -> Self {
        let mut triangles = Vec::new();
        let mut emitter_of_triangle = vec![NOT_EMISSIVE; scene.triangles.len()];
        for (index, triangle) in scene.triangles.iter().enumerate() {
            let material = &scene.materials[triangle.material as usize];
            if material.is_emissive() {
                emitter_of_triangle[index] = triangles.len() as u32;
                triangles.push(EmissiveTriangle {
                    triangle: index as u32,
                    area: triangle.area(),
                    normal: triangle.edge_cross().normalize(),
                    emission: material.emission,
                });
            }
        }
        // Power each distant light delivers through the scene's bounding sphere.
        let radius = scene.bounds().radius();
        let cross_section = PI * radius * radius;
        let mut power: Vec<f32> = triangles.iter().map(|t| PI * t.area * luminance(t.emission)).collect();
        let sun = scene.environment.sun;
        let sky = scene.environment.sky;
        power.push(sun.map_or(0.0, |sun| luminance(sun.irradiance()) * cross_section));
        power.push(sky.map_or(0.0, |sky| PI * luminance(sky) * 4.0 * cross_section));
        let punctual = scene.environment.lights.clone();
        power.extend(punctual.iter().map(|light| match *light {
            PunctualLight::Point { intensity, .. } => 4.0 * PI * luminance(intensity),
            PunctualLight::Spot { intensity, cos_outer, .. } => TAU * (1.0 - cos_outer) * luminance(intensity),
            PunctualLight::Directional { irradiance, .. } => luminance(irradiance) * cross_section,
        }));
        let total: f32 = power.iter().sum();
        let selection: Vec<f32> =
            if total > 0.0 { power.iter().map(|p| p / total).collect() } else { vec![0.0; power.len()] };
        let cumulative = selection
            .iter()
            .scan(0.0, |sum, p| {
                *sum += p;
                Some(*sum)
            })
            .collect();
        let empty = selection.iter().all(|&p| p == 0.0);
        Self { triangles, emitter_of_triangle, sun: sun.map(SunDisk::new), sky, punctual, selection, cumulative, empty }
    }

    /// Whether a ray that leaves the scene can see light: a sun or a sky.
    pub fn has_distant_lights(&self) -> bool {
        self.sun.is_some() || self.sky.is_some()
    }

    pub fn has_punctual_lights(&self) -> bool {
        !self.punctual.is_empty()
    }

    pub fn is_empty(&self) -> bool {
        self.empty
    }

    fn sun_index(&self) -> usize {
        self.triangles.len()
    }

    fn sky_index(&self) -> usize {
        self.triangles.len() + 1
    }

    /// Samples a direction towards an emitter as seen from `point`, whose
    /// surface has the unit shading normal `normal`.
    pub fn sample(&self, scene: &Scene, point: Vec3, normal: Vec3, choice: f32, u: [f32; 2]) -> Option<LightSample> {
        let (emitter, probability) = self.choose(choice)?;
        let emitter = match emitter {
            Emitter::Triangle(emitter) => emitter,
            Emitter::Sun(sun) => {
                let direction = sample_cone(sun.direction, sun.one_minus_cos_half_angle, u);
                return Some(LightSample {
                    direction,
                    distance: f32::INFINITY,
                    radiance: sun.radiance,
                    pdf: probability / sun.solid_angle,
                    emitter_normal: Vec3::ZERO,
                    is_delta: false,
                });
            }
            Emitter::Sky(radiance) => {
                let direction = sample_cosine_hemisphere(normal, u);
                let pdf = probability * direction.dot(normal).max(0.0) * FRAC_1_PI;
                return (pdf > 0.0).then_some(LightSample {
                    direction,
                    distance: f32::INFINITY,
                    radiance,
                    pdf,
                    emitter_normal: Vec3::ZERO,
                    is_delta: false,
                });
            }
            Emitter::Punctual(light) => return self.sample_punctual(light, point, probability),
        };
        let triangle = &scene.triangles[emitter.triangle as usize];
        let [p0, p1, p2] = triangle.positions;
        let root = u[0].sqrt();
        let (b1, b2) = (1.0 - root, u[1] * root);
        let target = p0 * (1.0 - b1 - b2) + p1 * b1 + p2 * b2;
        let offset = target - point;
        let distance = offset.length();
        if distance == 0.0 {
            return None;
        }
        let direction = offset / distance;
        let material = &scene.materials[triangle.material as usize];
        let front_cosine = -direction.dot(emitter.normal);
        if !material.emits_towards(front_cosine) {
            return None;
        }
        let cos_light = front_cosine.abs();
        let uvs = triangle.uvs.map(|set| interpolate(set, Vec2::new(b1, b2)));
        Some(LightSample {
            direction,
            distance,
            radiance: material::emission(material, &scene.textures, uvs),
            pdf: probability * distance * distance / (emitter.area * cos_light),
            emitter_normal: emitter.normal * front_cosine.signum(),
            is_delta: false,
        })
    }

    /// The emitter that [`Self::sample`] samples for `choice`, and the
    /// probability of choosing it; `None` where it samples none.
    pub(crate) fn choose(&self, choice: f32) -> Option<(Emitter<'_>, f32)> {
        if self.is_empty() {
            return None;
        }
        let index = self.cumulative.partition_point(|&c| c <= choice).min(self.selection.len() - 1);
        let probability = self.selection[index];
        if probability == 0.0 {
            return None;
        }
        let emitter = if let Some(triangle) = self.triangles.get(index) {
            Emitter::Triangle(triangle)
        } else if index == self.sun_index() {
            Emitter::Sun(self.sun.as_ref()?)
        } else if index == self.sky_index() {
            Emitter::Sky(self.sky.unwrap_or(Vec3::ZERO))
        } else {
            Emitter::Punctual(&self.punctual[index - self.sky_index() - 1])
        };
        Some((emitter, probability))
    }

    /// [`Self::sample`] where it chose the punctual `light` with `probability`.
    pub(crate) fn sample_punctual(&self, light: &PunctualLight, point: Vec3, probability: f32) -> Option<LightSample> {
        let towards = |position: Vec3| {
            let offset = position - point;
            let distance = offset.length();
            (distance > 0.0).then(|| (offset / distance, distance))
        };
        let (direction, distance, irradiance) = match *light {
            PunctualLight::Point { position, intensity } => {
                let (direction, distance) = towards(position)?;
                (direction, distance, intensity / (distance * distance))
            }
            PunctualLight::Spot { position, direction: axis, intensity, cos_inner, cos_outer } => {
                let (direction, distance) = towards(position)?;
                let falloff = PunctualLight::spot_falloff(-direction, axis, cos_inner, cos_outer);
                (direction, distance, intensity * falloff / (distance * distance))
            }
            PunctualLight::Directional { towards_light, irradiance } => (towards_light, f32::INFINITY, irradiance),
        };
        (irradiance.max_element() > 0.0).then_some(LightSample {
            direction,
            distance,
            radiance: irradiance,
            pdf: probability,
            emitter_normal: Vec3::ZERO,
            is_delta: true,
        })
    }

    /// Density with which [`Lights::sample`] picks the direction from a surface
    /// towards `triangle`, hit at `distance` at cosine `cos_light` with the
    /// emitting face's normal.
    pub fn triangle_pdf(&self, triangle: u32, distance: f32, cos_light: f32) -> f32 {
        let emitter = self.emitter_of_triangle[triangle as usize];
        if emitter == NOT_EMISSIVE || cos_light <= 0.0 {
            return 0.0;
        }
        let area = self.triangles[emitter as usize].area;
        self.selection[emitter as usize] * distance * distance / (area * cos_light)
    }

    /// Radiance arriving along a ray that leaves the scene, each emitter's part
    /// paired with the density light sampling gives that direction from a
    /// surface with shading normal `normal`.
    pub fn escaped(&self, direction: Vec3, normal: Vec3) -> [(Vec3, f32); 2] {
        let sun = self
            .sun
            .filter(|sun| direction.dot(sun.direction) >= sun.cos_half_angle)
            .map_or((Vec3::ZERO, 0.0), |sun| (sun.radiance, self.selection[self.sun_index()] / sun.solid_angle));
        let sky = self.sky.map_or((Vec3::ZERO, 0.0), |sky| {
            (sky, self.selection[self.sky_index()] * direction.dot(normal).max(0.0) * FRAC_1_PI)
        });
        [sun, sky]
    }
}
