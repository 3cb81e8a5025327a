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

    /// The unit `forward` axis, and the `right` and `up` axes scaled so that
    /// the ray through film position (x, y) is `forward + ndc_x right +
    /// ndc_y up` ([`Camera::direction`]), normalised.
    pub fn axes(&self) -> [Vec3; 3] {
        [self.forward, self.right, self.up]
    }

    /// Unit direction through film position (x, y) in pixels from the top-left corner.
    pub fn direction(&self, x: f32, y: f32) -> Vec3 {
        let ndc_x = 2.0 * x / self.width - 1.0;
        let ndc_y = 1.0 - 2.0 * y / self.height;
        (self.forward + ndc_x * self.right + ndc_y * self.up).normalize()
    }

    /// The film position (x, y), in pixels from the top-left corner, whose
    /// ray passes through `point`: the inverse of [`Camera::direction`].
    /// `None` for a point behind the camera or on its plane.
    pub fn project(&self, point: Vec3) -> Option<(f32, f32)> {
        let offset = point - self.position;
        let along = offset.dot(self.forward);
        if along <= 0.0 {
            return None;
        }
        let ndc_x = offset.dot(self.right) / (self.right.length_squared() * along);
        let ndc_y = offset.dot(self.up) / (self.up.length_squared() * along);
        Some((0.5 * (ndc_x + 1.0) * self.width, 0.5 * (1.0 - ndc_y) * self.height))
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

    #[test]
    fn a_point_on_a_pixels_ray_projects_back_onto_that_pixel() {
        let pose = CameraPose {
            position: Vec3::new(1.0, 2.0, 3.0),
            look_at: Vec3::new(-2.0, 0.5, -4.0),
            up: Vec3::Y,
            fov_y_deg: 50.0,
        };
        let camera = Camera::new(pose, 160, 90);
        for (x, y) in [(0.5, 0.5), (80.0, 45.0), (159.5, 12.25), (3.0, 89.0)] {
            for distance in [0.1, 2.0, 40.0] {
                let (px, py) = camera.project(camera.position + distance * camera.direction(x, y)).unwrap();
                assert!((px - x).abs() < 1e-3 && (py - y).abs() < 1e-3, "({x}, {y}) at {distance}: ({px}, {py})");
            }
        }
        assert_eq!(camera.project(camera.position - camera.direction(80.0, 45.0)), None, "behind the camera");
    }
}
