//! Punctual lights (glTF KHR_lights_punctual): points, spots and directional
//! lights, which only next-event estimation can find.

use glam::Vec3;

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PunctualLight {
    /// Radiant intensity `intensity` (colour x candela) in every direction.
    Point { position: Vec3, intensity: Vec3 },
    /// A point light restricted to a cone about `direction`, with glTF's
    /// falloff between the inner and outer cone angles.
    Spot { position: Vec3, direction: Vec3, intensity: Vec3, cos_inner: f32, cos_outer: f32 },
    /// Parallel light arriving from `towards_light` with irradiance
    /// `irradiance` (colour x lux) on a surface facing it.
    Directional { towards_light: Vec3, irradiance: Vec3 },
}

impl PunctualLight {
    /// Spot attenuation for a direction leaving the light, as glTF's reference
    /// implementation defines it: the square of a linear ramp between the cones.
    pub fn spot_falloff(direction: Vec3, axis: Vec3, cos_inner: f32, cos_outer: f32) -> f32 {
        let cos = direction.dot(axis);
        let ramp = ((cos - cos_outer) / (cos_inner - cos_outer).max(1e-4)).clamp(0.0, 1.0);
        ramp * ramp
    }
}
