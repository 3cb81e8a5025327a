//! Pinhole camera: look-at as in gluLookAt, field of view over the image height,
//! row 0 at the top of the image.

use glam::Vec3;
use scene::CameraPose;

#[derive(Clone, Copy, Debug)]
pub struct Camera {
    pub position: Vec3,
    forward: Vec3,
    /// Scaled so that x in [-1, 1] spans the image width.
    right: Vec3,
    /// Scaled so that y in [-1, 1] spans the image height.
    up: Vec3,
    width: f32,
    height: f32,
}

impl Camera {
    pub fn new(pose: CameraPose, width: u32, height: u32) -> Self {
        let forward = (pose.look_at - pose.position).normalize();
        let right = forward.cross(pose.up).normalize();
        let up = right.cross(forward);
        let half_height = (0.5 * pose.fov_y_deg.to_radians()).tan();
        let half_width = half_height * width as f32 / height as f32;
        Self {
            position: pose.position,
            forward,
            right: right * half_width,
            up: up * half_height,
            width: width as f32,
            height: height as f32,
        }
    }

    /// Unit direction through film position (x, y) in pixels from the top-left corner.
    pub fn direction(&self, x: f32, y: f32) -> Vec3 {
        let ndc_x = 2.0 * x / self.width - 1.0;
        let ndc_y = 1.0 - 2.0 * y / self.height;
        (self.forward + ndc_x * self.right + ndc_y * self.up).normalize()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose() -> CameraPose {
        CameraPose { position: Vec3::ZERO, look_at: Vec3::new(0.0, 0.0, -1.0), up: Vec3::Y, fov_y_deg: 90.0 }
    }

    #[test]
    fn the_image_centre_looks_at_the_target_and_edges_span_the_field_of_view() {
        let camera = Camera::new(pose(), 200, 100);
        assert!((camera.direction(100.0, 50.0) - Vec3::new(0.0, 0.0, -1.0)).length() < 1e-6);
        // 90 degrees vertically: the top edge is 45 degrees up.
        let top = camera.direction(100.0, 0.0);
        assert!((top.y - top.z.abs()).abs() < 1e-6 && top.y > 0.0);
        // Aspect 2: the right edge is at x = 2 for z = -1; image right = forward x up = +X.
        let right = camera.direction(200.0, 50.0);
        assert!((right.x / -right.z - 2.0).abs() < 1e-5);
    }
}
