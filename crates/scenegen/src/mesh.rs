//! Triangle meshes built from boxes, quads, cylinders and leaves.

use glam::{Mat4, Quat, Vec2, Vec3};

/// Vertices with flat or smooth normals and UVs, and triangle indices.
#[derive(Clone, Debug, Default)]
pub struct Mesh {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub uvs: Vec<Vec2>,
    pub indices: Vec<u32>,
}

impl Mesh {
    pub fn triangle_count(&self) -> usize {
        self.indices.len() / 3
    }

    /// A planar quad p0 p1 p2 p3 (counter-clockwise seen from its front),
    /// textured with `uv_scale` repetitions per metre.
    pub fn quad(&mut self, corners: [Vec3; 4], uv_scale: f32) {
        let normal = (corners[1] - corners[0]).cross(corners[3] - corners[0]).normalize();
        let (width, height) = ((corners[1] - corners[0]).length(), (corners[3] - corners[0]).length());
        let uvs = [Vec2::new(0.0, height), Vec2::new(width, height), Vec2::new(width, 0.0), Vec2::ZERO]
            .map(|uv| uv * uv_scale);
        let base = self.positions.len() as u32;
        for (position, uv) in corners.into_iter().zip(uvs) {
            self.positions.push(position);
            self.normals.push(normal);
            self.uvs.push(uv);
        }
        self.indices.extend([base, base + 1, base + 2, base, base + 2, base + 3]);
    }

    /// An axis-aligned box from `min` to `max`, faces outwards (or inwards for rooms).
    pub fn cuboid(&mut self, min: Vec3, max: Vec3, uv_scale: f32, inwards: bool) {
        let c = |x: bool, y: bool, z: bool| {
            Vec3::new(if x { max.x } else { min.x }, if y { max.y } else { min.y }, if z { max.z } else { min.z })
        };
        let faces = [
            [c(false, false, true), c(true, false, true), c(true, true, true), c(false, true, true)],
            [c(true, false, false), c(false, false, false), c(false, true, false), c(true, true, false)],
            [c(true, false, true), c(true, false, false), c(true, true, false), c(true, true, true)],
            [c(false, false, false), c(false, false, true), c(false, true, true), c(false, true, false)],
            [c(false, true, true), c(true, true, true), c(true, true, false), c(false, true, false)],
            [c(false, false, false), c(true, false, false), c(true, false, true), c(false, false, true)],
        ];
        for mut face in faces {
            if inwards {
                face.reverse();
            }
            self.quad(face, uv_scale);
        }
    }

    /// A vertical cylinder (smooth sides, flat caps) standing on `base`.
    pub fn cylinder(&mut self, base: Vec3, radius: f32, height: f32, segments: u32) {
        let first = self.positions.len() as u32;
        for i in 0..=segments {
            let angle = std::f32::consts::TAU * i as f32 / segments as f32;
            let normal = Vec3::new(angle.cos(), 0.0, -angle.sin());
            for (y, v) in [(0.0, 1.0), (height, 0.0)] {
                self.positions.push(base + normal * radius + Vec3::Y * y);
                self.normals.push(normal);
                self.uvs.push(Vec2::new(i as f32 / segments as f32 * 2.0, v * height));
            }
        }
        for i in 0..segments {
            let a = first + 2 * i;
            self.indices.extend([a, a + 2, a + 3, a, a + 3, a + 1]);
        }
        for (y, normal) in [(height, Vec3::Y), (0.0, Vec3::NEG_Y)] {
            let centre = self.positions.len() as u32;
            self.positions.push(base + Vec3::Y * y);
            self.normals.push(normal);
            self.uvs.push(Vec2::splat(0.5));
            for i in 0..segments {
                let angle = |i: u32| std::f32::consts::TAU * i as f32 / segments as f32;
                let rim = |i: u32| base + Vec3::new(angle(i).cos(), 0.0, -angle(i).sin()) * radius + Vec3::Y * y;
                let start = self.positions.len() as u32;
                for point in [rim(i), rim(i + 1)] {
                    self.positions.push(point);
                    self.normals.push(normal);
                    self.uvs.push(Vec2::new(
                        0.5 + (point.x - base.x) / radius * 0.5,
                        0.5 + (point.z - base.z) / radius * 0.5,
                    ));
                }
                if normal.y > 0.0 {
                    self.indices.extend([centre, start, start + 1]);
                } else {
                    self.indices.extend([centre, start + 1, start]);
                }
            }
        }
    }

    /// A leaf: a quad of size `size` with the whole leaf texture on it.
    pub fn leaf(&mut self, centre: Vec3, rotation: Quat, size: f32) {
        let corners =
            [Vec3::new(-0.5, 0.0, 0.0), Vec3::new(0.5, 0.0, 0.0), Vec3::new(0.5, 1.0, 0.0), Vec3::new(-0.5, 1.0, 0.0)]
                .map(|c| centre + rotation * (c * size));
        let normal = (rotation * Vec3::Z).normalize();
        let base = self.positions.len() as u32;
        for (corner, uv) in
            corners.into_iter().zip([Vec2::new(0.0, 1.0), Vec2::new(1.0, 1.0), Vec2::new(1.0, 0.0), Vec2::ZERO])
        {
            self.positions.push(corner);
            self.normals.push(normal);
            self.uvs.push(uv);
        }
        self.indices.extend([base, base + 1, base + 2, base, base + 2, base + 3]);
    }

    pub fn transformed(&self, transform: Mat4) -> Mesh {
        let normal_matrix = glam::Mat3::from_mat4(transform).inverse().transpose();
        Mesh {
            positions: self.positions.iter().map(|&p| transform.transform_point3(p)).collect(),
            normals: self.normals.iter().map(|&n| (normal_matrix * n).normalize()).collect(),
            uvs: self.uvs.clone(),
            indices: self.indices.clone(),
        }
    }

    pub fn append(&mut self, other: &Mesh) {
        let base = self.positions.len() as u32;
        self.positions.extend_from_slice(&other.positions);
        self.normals.extend_from_slice(&other.normals);
        self.uvs.extend_from_slice(&other.uvs);
        self.indices.extend(other.indices.iter().map(|i| i + base));
    }
}
