//! Ray queries over the scene's triangles through an obvhs compressed wide BVH,
//! with cut-out surfaces skipped where their opacity is below the cutoff.

use std::time::{Duration, Instant};

use glam::{Vec2, Vec3, Vec3A};
use obvhs::{BvhBuildParams, cwbvh::CwBvh, cwbvh::builder::build_cwbvh_from_tris, ray::Ray, ray::RayHit};
use scene::Scene;

use crate::material;
use crate::sampler::hash_unit;

/// A triangle as the intersection test wants it, in BVH leaf order.
#[derive(Clone, Copy)]
struct PackedTriangle {
    v0: Vec3A,
    edge1: Vec3A,
    edge2: Vec3A,
}

/// The closest surface along a ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Index into the scene's triangles.
    pub triangle: u32,
    pub distance: f32,
    /// Barycentric weights of the triangle's second and third vertex.
    pub barycentric: Vec2,
}

pub struct Bvh {
    cwbvh: CwBvh,
    packed: Vec<PackedTriangle>,
    /// Leaf order to scene triangle index.
    scene_index: Vec<u32>,
    /// Per leaf: whether its material is a cut-out that rays must test.
    cut_out: Vec<bool>,
    pub build_time: Duration,
}

impl Bvh {
    /// Builds in parallel on rayon's pool.
    pub fn build(scene: &Scene) -> Self {
        let start = Instant::now();
        let triangles: Vec<obvhs::triangle::Triangle> = scene
            .triangles
            .iter()
            .map(|triangle| {
                let [v0, v1, v2] = triangle.positions.map(Vec3A::from);
                obvhs::triangle::Triangle { v0, v1, v2 }
            })
            .collect();
        let cwbvh = build_cwbvh_from_tris(&triangles, BvhBuildParams::medium_build(), &mut Duration::default());
        let scene_index = cwbvh.primitive_indices.clone();
        let packed = scene_index
            .iter()
            .map(|&i| {
                let t = triangles[i as usize];
                PackedTriangle { v0: t.v0, edge1: t.v1 - t.v0, edge2: t.v2 - t.v0 }
            })
            .collect();
        let cut_out = scene_index
            .iter()
            .map(|&i| scene.materials[scene.triangles[i as usize].material as usize].is_cut_out())
            .collect();
        Self { cwbvh, packed, scene_index, cut_out, build_time: start.elapsed() }
    }

    /// The nearest opaque surface in (0, max_distance).
    pub fn closest_hit(&self, scene: &Scene, origin: Vec3, direction: Vec3, max_distance: f32) -> Option<Hit> {
        let ray = Ray::new(origin.into(), direction.into(), 0.0, max_distance);
        let mut ray_hit = RayHit::none();
        let mut barycentric = Vec2::ZERO;
        self.cwbvh.ray_traverse(ray, &mut ray_hit, |ray, leaf| match self.intersect(scene, ray, leaf) {
            Some((t, b)) if t < ray.tmax => {
                barycentric = b;
                t
            }
            _ => f32::INFINITY,
        });
        (ray_hit.t < max_distance).then(|| Hit {
            triangle: self.scene_index[ray_hit.primitive_id as usize],
            distance: ray_hit.t,
            barycentric,
        })
    }

    /// Whether any opaque surface lies in (0, max_distance).
    pub fn occluded(&self, scene: &Scene, origin: Vec3, direction: Vec3, max_distance: f32) -> bool {
        let ray = Ray::new(origin.into(), direction.into(), 0.0, max_distance);
        !self
            .cwbvh
            .ray_traverse_miss(ray, |ray, leaf| self.intersect(scene, ray, leaf).map_or(f32::INFINITY, |(t, _)| t))
    }

    /// Möller-Trumbore, then the cut-out test for masked materials.
    #[inline(always)]
    fn intersect(&self, scene: &Scene, ray: &Ray, leaf: usize) -> Option<(f32, Vec2)> {
        let PackedTriangle { v0, edge1, edge2 } = self.packed[leaf];
        let p = ray.direction.cross(edge2);
        let determinant = edge1.dot(p);
        if determinant.abs() < f32::MIN_POSITIVE {
            return None;
        }
        let inverse = 1.0 / determinant;
        let to_origin = ray.origin - v0;
        let b1 = to_origin.dot(p) * inverse;
        if !(0.0..=1.0).contains(&b1) {
            return None;
        }
        let q = to_origin.cross(edge1);
        let b2 = ray.direction.dot(q) * inverse;
        if b2 < 0.0 || b1 + b2 > 1.0 {
            return None;
        }
        let t = edge2.dot(q) * inverse;
        if !(t > ray.tmin && t < ray.tmax) {
            return None;
        }
        let barycentric = Vec2::new(b1, b2);
        if self.cut_out[leaf] {
            let triangle_index = self.scene_index[leaf];
            let triangle = &scene.triangles[triangle_index as usize];
            let uv = triangle.uvs.map(|set| interpolate(set, barycentric));
            let material = &scene.materials[triangle.material as usize];
            let threshold = if material.stochastic_opacity {
                let [ox, oy, oz] = ray.origin.to_array().map(|v| v.to_bits() as u64);
                let [dx, dy, dz] = ray.direction.to_array().map(|v| v.to_bits() as u64);
                hash_unit(&[ox | (oy << 32), oz | (dx << 32), dy | (dz << 32), triangle_index as u64])
            } else {
                0.0
            };
            if !material::is_opaque(material, &scene.textures, uv, threshold) {
                return None;
            }
        }
        Some((t, barycentric))
    }
}

/// Attribute at barycentric (b1, b2) of the second and third vertex.
pub fn interpolate<T>(values: [T; 3], barycentric: Vec2) -> T
where
    T: std::ops::Mul<f32, Output = T> + std::ops::Add<Output = T> + Copy,
{
    values[0] * (1.0 - barycentric.x - barycentric.y) + values[1] * barycentric.x + values[2] * barycentric.y
}
