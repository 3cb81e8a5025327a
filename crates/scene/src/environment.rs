//! Distant light that OBJ cannot express, read from `scene.toml`:
//!
//! ```toml
//! [sky]
//! radiance = [0.4, 0.5, 0.7]        # constant radiance from every direction
//!
//! [sun]
//! direction = [0.3, 1.0, 0.2]       # towards the sun; normalised on load
//! radiance = [1.0e5, 0.95e5, 0.9e5] # radiance of the disk ...
//! # irradiance = [6.0, 5.7, 5.4]    # ... or the irradiance it gives a surface facing it
//! angular_diameter_deg = 0.53       # optional, default 0.53 (the real sun)
//! ```
//!
//! The sun is a disk of uniform radiance, not a delta light, so that a bounce
//! ray can hit it and multiple importance sampling applies.

use std::path::Path;

use glam::Vec3;
use serde::Deserialize;

use crate::{PunctualLight, SceneError};

/// The scene's lights other than emissive surfaces.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Environment {
    /// Constant radiance of the sky dome, seen by rays that leave the scene.
    pub sky: Option<Vec3>,
    pub sun: Option<Sun>,
    /// Points, spots and directional lights (from glTF).
    pub lights: Vec<PunctualLight>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sun {
    /// Unit vector from the scene towards the sun.
    pub direction: Vec3,
    pub radiance: Vec3,
    /// Half of the angular diameter, in radians.
    pub half_angle: f32,
}

impl Sun {
    /// 1 - cos of the half angle, without the cancellation that loses most
    /// of its digits in f32 for a disk as small as the real sun.
    pub fn one_minus_cos_half_angle(&self) -> f32 {
        2.0 * (0.5 * self.half_angle).sin().powi(2)
    }

    /// Solid angle of the sun's disk.
    pub fn solid_angle(&self) -> f32 {
        std::f32::consts::TAU * self.one_minus_cos_half_angle()
    }

    /// Irradiance on a surface facing the sun: radiance times the projected
    /// solid angle of the disk, pi sin^2 of the half angle.
    pub fn irradiance(&self) -> Vec3 {
        self.radiance * disk_projected_solid_angle(self.half_angle)
    }
}

fn disk_projected_solid_angle(half_angle: f32) -> f32 {
    std::f32::consts::PI * half_angle.sin().powi(2)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct EnvironmentFile {
    sky: Option<SkyFile>,
    sun: Option<SunFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SkyFile {
    radiance: [f32; 3],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SunFile {
    direction: [f32; 3],
    radiance: Option<[f32; 3]>,
    irradiance: Option<[f32; 3]>,
    angular_diameter_deg: Option<f32>,
}

const SUN_ANGULAR_DIAMETER_DEG: f32 = 0.53;

impl Environment {
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let text = files::read_text(path)?;
        Self::parse(&text).map_err(|message| SceneError::invalid(path, message))
    }

    pub fn parse(text: &str) -> Result<Self, String> {
        let file: EnvironmentFile = toml::from_str(text).map_err(|err| err.to_string())?;
        let sky = match file.sky {
            Some(sky) => Some(non_negative("sky.radiance", sky.radiance)?),
            None => None,
        };
        let sun = match file.sun {
            Some(sun) => Some(parse_sun(sun)?),
            None => None,
        };
        Ok(Self { sky, sun, lights: Vec::new() })
    }
}

fn parse_sun(sun: SunFile) -> Result<Sun, String> {
    let direction = Vec3::from(sun.direction);
    if !direction.is_finite() || direction.length() == 0.0 {
        return Err("sun.direction must be a finite, non-zero vector".into());
    }
    let diameter = sun.angular_diameter_deg.unwrap_or(SUN_ANGULAR_DIAMETER_DEG);
    if !(diameter > 0.0 && diameter < 180.0) {
        return Err(format!("sun.angular_diameter_deg must be in (0, 180), got {diameter}"));
    }
    let half_angle = (0.5 * diameter).to_radians();
    let radiance = match (sun.radiance, sun.irradiance) {
        (Some(radiance), None) => non_negative("sun.radiance", radiance)?,
        (None, Some(irradiance)) => {
            non_negative("sun.irradiance", irradiance)? / disk_projected_solid_angle(half_angle)
        }
        _ => return Err("sun needs exactly one of `radiance` or `irradiance`".into()),
    };
    Ok(Sun { direction: direction.normalize(), radiance, half_angle })
}

fn non_negative(name: &str, value: [f32; 3]) -> Result<Vec3, String> {
    let value = Vec3::from(value);
    if value.is_finite() && value.min_element() >= 0.0 {
        Ok(value)
    } else {
        Err(format!("{name} must be finite and non-negative, got {value:?}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sun_given_by_irradiance_delivers_that_irradiance() {
        let environment = Environment::parse(
            "[sun]\ndirection = [0.0, 2.0, 0.0]\nirradiance = [3.0, 2.0, 1.0]\nangular_diameter_deg = 2.0\n",
        )
        .unwrap();
        let sun = environment.sun.unwrap();
        assert_eq!(sun.direction, Vec3::Y);
        assert!((sun.irradiance() - Vec3::new(3.0, 2.0, 1.0)).abs().max_element() < 1e-4);
    }

    #[test]
    fn the_real_suns_solid_angle_keeps_its_precision() {
        let sun = Sun { direction: Vec3::Y, radiance: Vec3::ONE, half_angle: (0.5f64 * 0.53).to_radians() as f32 };
        let exact = std::f64::consts::TAU * (1.0 - (0.5f64 * 0.53).to_radians().cos());
        assert!((sun.solid_angle() as f64 - exact).abs() / exact < 1e-6, "{} vs {exact}", sun.solid_angle());
    }

    #[test]
    fn sun_solid_angle_of_a_hemisphere_is_two_pi() {
        let sun = Sun { direction: Vec3::Y, radiance: Vec3::ONE, half_angle: std::f32::consts::FRAC_PI_2 };
        assert!((sun.solid_angle() - std::f32::consts::TAU).abs() < 1e-6);
        // A hemisphere of unit radiance gives irradiance pi.
        assert!((sun.irradiance().x - std::f32::consts::PI).abs() < 1e-6);
    }

    #[test]
    fn bad_environment_files_are_refused_with_the_reason() {
        let both = "[sun]\ndirection=[0,1,0]\nradiance=[1,1,1]\nirradiance=[1,1,1]\n";
        assert!(Environment::parse(both).unwrap_err().contains("exactly one"));
        assert!(Environment::parse("[sky]\nradiance=[-1,0,0]\n").unwrap_err().contains("non-negative"));
        assert!(Environment::parse("[sky]\ncolour=[1,0,0]\n").unwrap_err().contains("colour"));
        assert!(Environment::parse("[sun]\ndirection=[0,0,0]\nradiance=[1,1,1]\n").is_err());
    }
}
