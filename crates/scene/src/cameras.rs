//! Camera paths: keyed look-at cameras read from `camera.toml`, interpolated
//! per frame with Catmull-Rom splines on position and target.
//!
//! ```toml
//! fov_y_deg = 39.3               # vertical field of view, degrees
//! [[key]]
//! frame = 0
//! position = [0.278, 0.273, -0.8]
//! look_at  = [0.278, 0.273, 0.0]
//! up       = [0.0, 1.0, 0.0]     # optional, default +Y
//! ```

use std::path::Path;

use glam::Vec3;
use serde::Deserialize;

use crate::{Bounds, SceneError};

#[derive(Clone, Debug, PartialEq)]
pub struct CameraPath {
    pub fov_y_deg: f32,
    /// Sorted by frame, frames distinct; at least one ([`CameraPath::new`]
    /// is the only way in).
    keys: Vec<CameraKey>,
}

#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraKey {
    pub frame: u32,
    pub position: Vec3,
    pub look_at: Vec3,
    #[serde(default = "default_up")]
    pub up: Vec3,
}

/// The camera of one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraPose {
    pub position: Vec3,
    pub look_at: Vec3,
    pub up: Vec3,
    pub fov_y_deg: f32,
}

fn default_up() -> Vec3 {
    Vec3::Y
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraFile {
    fov_y_deg: f32,
    key: Vec<CameraKey>,
}

/// Field of view of the camera made up for a scene without one.
const DEFAULT_FOV_Y_DEG: f32 = 40.0;

impl CameraPath {
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let text = files::read_text(path)?;
        Self::parse(&text).map_err(|message| SceneError::invalid(path, message))
    }

    pub fn parse(text: &str) -> Result<Self, String> {
        let file: CameraFile = toml::from_str(text).map_err(|err| err.to_string())?;
        Self::new(file.fov_y_deg, file.key)
    }

    pub fn new(fov_y_deg: f32, mut keys: Vec<CameraKey>) -> Result<Self, String> {
        if !(fov_y_deg > 0.0 && fov_y_deg < 180.0) {
            return Err(format!("fov_y_deg must be in (0, 180), got {fov_y_deg}"));
        }
        if keys.is_empty() {
            return Err("a camera path needs at least one [[key]]".into());
        }
        keys.sort_by_key(|key| key.frame);
        for pair in keys.windows(2) {
            if pair[0].frame == pair[1].frame {
                return Err(format!("two keys for frame {}", pair[0].frame));
            }
        }
        for key in &keys {
            if let Some(problem) = pose_problem(key.position, key.look_at, key.up) {
                return Err(format!("key at frame {}: {problem}", key.frame));
            }
        }
        Ok(Self { fov_y_deg, keys })
    }

    /// The keys, sorted by frame; never empty.
    pub fn keys(&self) -> &[CameraKey] {
        &self.keys
    }

    /// The frames of the first and the last key (the same for a still camera).
    pub fn key_frames(&self) -> (u32, u32) {
        (self.keys[0].frame, self.keys[self.keys.len() - 1].frame)
    }

    /// Checks the pose of every frame of `frames`: a path valid at its keys can
    /// still pass its look direction through zero or along up between them.
    pub fn check_frames(&self, frames: std::ops::Range<u32>) -> Result<(), String> {
        for frame in frames {
            let pose = self.at(frame);
            if let Some(problem) = pose_problem(pose.position, pose.look_at, pose.up) {
                return Err(format!("frame {frame}, between the camera path's keys: {problem}"));
            }
        }
        Ok(())
    }

    /// SHA-256 of the path's values (exact, as Rust prints floats to round-trip).
    pub fn digest(&self) -> String {
        use sha2::{Digest, Sha256};
        crate::hex(&Sha256::digest(format!("{self:?}").as_bytes()))
    }

    /// A still camera on the +Z side of the bounds, looking down -Z at their
    /// centre, far enough back that the bounding sphere fills the view height.
    pub fn framing(bounds: Bounds) -> Self {
        let center = bounds.center();
        let radius = bounds.radius().max(f32::MIN_POSITIVE);
        let distance = radius / (0.5 * DEFAULT_FOV_Y_DEG.to_radians()).sin();
        let key = CameraKey { frame: 0, position: center + Vec3::Z * distance, look_at: center, up: Vec3::Y };
        Self { fov_y_deg: DEFAULT_FOV_Y_DEG, keys: vec![key] }
    }

    /// The camera at `frame`: the keys' values at key frames, a Catmull-Rom
    /// spline between them (end keys repeated), held constant outside.
    pub fn at(&self, frame: u32) -> CameraPose {
        let keys = &self.keys;
        let last = keys.len() - 1;
        let segment = keys.partition_point(|key| key.frame <= frame).saturating_sub(1);
        if frame <= keys[0].frame || segment == last {
            let key = if frame <= keys[0].frame { keys[0] } else { keys[last] };
            return CameraPose { position: key.position, look_at: key.look_at, up: key.up, fov_y_deg: self.fov_y_deg };
        }
        let (k0, k1) = (keys[segment], keys[segment + 1]);
        let before = keys[segment.saturating_sub(1)];
        let after = keys[(segment + 2).min(last)];
        let t = (frame - k0.frame) as f32 / (k1.frame - k0.frame) as f32;
        CameraPose {
            position: catmull_rom(before.position, k0.position, k1.position, after.position, t),
            look_at: catmull_rom(before.look_at, k0.look_at, k1.look_at, after.look_at, t),
            up: k0.up.lerp(k1.up, t).normalize_or(Vec3::Y),
            fov_y_deg: self.fov_y_deg,
        }
    }
}

/// What makes a camera pose unusable, if anything. The tolerances are
/// relative: a look direction shorter than a millionth of the camera's
/// distance from the origin, or within about 0.006 degrees of up.
fn pose_problem(position: Vec3, look_at: Vec3, up: Vec3) -> Option<&'static str> {
    if !(position.is_finite() && look_at.is_finite() && up.is_finite()) {
        return Some("position, look_at and up must be finite");
    }
    let forward = look_at - position;
    let scale = position.length().max(look_at.length()).max(1.0);
    if forward.length() <= 1e-6 * scale {
        return Some("look_at must differ from position");
    }
    if up.length() == 0.0 || forward.normalize().cross(up.normalize()).length() < 1e-4 {
        return Some("up must not be zero or parallel to the view direction");
    }
    None
}

/// Uniform Catmull-Rom spline through p1 (t = 0) and p2 (t = 1).
fn catmull_rom(p0: Vec3, p1: Vec3, p2: Vec3, p3: Vec3, t: f32) -> Vec3 {
    let t2 = t * t;
    let t3 = t2 * t;
    0.5 * ((2.0 * p1)
        + (p2 - p0) * t
        + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * t2
        + (3.0 * p1 - p0 - 3.0 * p2 + p3) * t3)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO_KEYS: &str = r#"
        fov_y_deg = 39.3
        [[key]]
        frame = 10
        position = [0.0, 0.0, 0.0]
        look_at = [0.0, 0.0, -1.0]
        [[key]]
        frame = 0
        position = [1.0, 2.0, 3.0]
        look_at = [1.0, 2.0, 2.0]
        up = [0.0, 1.0, 0.0]
    "#;

    #[test]
    fn a_path_that_turns_its_view_through_zero_between_keys_names_the_frame() {
        // Two keys looking in opposite directions from one point: the
        // interpolated look-at passes through the position at the midpoint.
        let keys = [(0, -1.0), (2, 1.0)].map(|(frame, z)| CameraKey {
            frame,
            position: Vec3::ZERO,
            look_at: Vec3::new(0.0, 0.0, z),
            up: Vec3::Y,
        });
        let path = CameraPath::new(40.0, keys.to_vec()).unwrap();
        let message = path.check_frames(0..3).unwrap_err();
        assert!(message.starts_with("frame 1,") && message.contains("look_at must differ"), "{message}");
        path.check_frames(2..3).unwrap();
        CameraPath::parse(TWO_KEYS).unwrap().check_frames(0..20).unwrap();
    }

    #[test]
    fn keys_are_hit_exactly_and_held_outside_the_path() {
        let path = CameraPath::parse(TWO_KEYS).unwrap();
        assert_eq!(path.keys[0].frame, 0, "keys are sorted");
        assert_eq!(path.at(0).position, Vec3::new(1.0, 2.0, 3.0));
        assert_eq!(path.at(10).position, Vec3::ZERO);
        assert_eq!(path.at(500).position, Vec3::ZERO);
        assert_eq!(path.at(3).fov_y_deg, 39.3);
    }

    #[test]
    fn catmull_rom_between_two_keys_reproduces_a_straight_line_at_the_midpoint() {
        let path = CameraPath::parse(TWO_KEYS).unwrap();
        let mid = path.at(5).position;
        assert!((mid - Vec3::new(0.5, 1.0, 1.5)).length() < 1e-6, "{mid}");
    }

    #[test]
    fn catmull_rom_passes_through_evenly_spaced_points_on_a_line_uniformly() {
        let p = |x: f32| Vec3::new(x, 0.0, 0.0);
        for i in 0..=10 {
            let t = i as f32 / 10.0;
            let value = catmull_rom(p(0.0), p(1.0), p(2.0), p(3.0), t);
            assert!((value.x - (1.0 + t)).abs() < 1e-6);
        }
    }

    #[test]
    fn the_spline_is_smooth_across_an_interior_key() {
        let keys: Vec<CameraKey> = [(0, 0.0), (10, 1.0), (20, 4.0)]
            .into_iter()
            .map(|(frame, y)| CameraKey {
                frame,
                position: Vec3::new(frame as f32, y, 0.0),
                look_at: Vec3::new(frame as f32, y, -1.0),
                up: Vec3::Y,
            })
            .collect();
        let path = CameraPath::new(40.0, keys).unwrap();
        let velocity_in = path.at(10).position - path.at(9).position;
        let velocity_out = path.at(11).position - path.at(10).position;
        assert!((velocity_in - velocity_out).length() < 0.05 * velocity_in.length(), "{velocity_in} {velocity_out}");
    }

    #[test]
    fn invalid_paths_are_refused_with_the_reason() {
        assert!(CameraPath::parse("fov_y_deg = 40.0\nkey = []\n").unwrap_err().contains("at least one"));
        let looking_at_itself = "fov_y_deg = 40.0\n[[key]]\nframe = 0\nposition = [0,0,0]\nlook_at = [0,0,0]\n";
        assert!(CameraPath::parse(looking_at_itself).unwrap_err().contains("look_at"));
        let bad_fov = "fov_y_deg = 0.0\n[[key]]\nframe = 0\nposition = [0,0,1]\nlook_at = [0,0,0]\n";
        assert!(CameraPath::parse(bad_fov).unwrap_err().contains("fov_y_deg"));
        assert!(CameraPath::parse("fov = 40").is_err());
    }

    #[test]
    fn the_default_camera_sees_the_whole_bounding_sphere() {
        let bounds = Bounds { min: Vec3::splat(-1.0), max: Vec3::splat(1.0) };
        let pose = CameraPath::framing(bounds).at(0);
        let distance = pose.position.distance(Vec3::ZERO);
        let half_fov = (0.5 * pose.fov_y_deg).to_radians();
        assert!((bounds.radius() / distance - half_fov.sin()).abs() < 1e-5);
        assert_eq!(pose.look_at, Vec3::ZERO);
    }
}
