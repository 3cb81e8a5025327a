//! The BVH's ray queries against testing every triangle, on random triangle
//! soups (thousands of rays, trees several levels deep, leaves of one to four
//! triangles) and on rays along the axes, which meet boxes of zero thickness;
//! and the emitter test that spares the last vertex's ray its closest hit.

use std::path::PathBuf;

use glam::{Vec2, Vec3};
use render::bvh::{Bvh, Hit};
use scene::{Environment, Material, Scene, Triangle};

struct Random(u64);

impl Random {
    fn next(&mut self) -> f32 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }

    fn point(&mut self, scale: f32) -> Vec3 {
        Vec3::new(self.next() - 0.5, self.next() - 0.5, self.next() - 0.5) * scale
    }

    /// A soup of `count` triangles of corners within `size` of centres
    /// spread over a box of side 10.
    fn triangles(&mut self, count: usize, size: f32) -> Vec<Triangle> {
        (0..count)
            .map(|_| {
                let centre = self.point(10.0);
                triangle([centre + self.point(size), centre + self.point(size), centre + self.point(size)])
            })
            .collect()
    }

    /// A ray from within a box of side 14 around the soup: origin,
    /// direction, and a bound on its length (infinite half the time).
    fn ray(&mut self) -> (Vec3, Vec3, f32) {
        let origin = self.point(14.0);
        let direction = self.point(1.0).normalize();
        let max_distance = if self.next() < 0.5 { f32::INFINITY } else { 20.0 * self.next() };
        (origin, direction, max_distance)
    }
}

fn scene(triangles: Vec<Triangle>) -> Scene {
    Scene {
        source: PathBuf::from("test"),
        triangles,
        materials: vec![Material::fallback("grey")],
        textures: Vec::new(),
        environment: Environment::default(),
        camera: None,
        camera_source: String::new(),
        warnings: Vec::new(),
        files: Vec::new(),
    }
}

fn triangle(positions: [Vec3; 3]) -> Triangle {
    let normal = (positions[1] - positions[0]).cross(positions[2] - positions[0]).normalize();
    Triangle { positions, normals: [normal; 3], uvs: [[Vec2::ZERO; 3]; 2], tangents: None, material: 0 }
}

/// Möller-Trumbore against every triangle: the nearest hit in (0, max_distance).
fn brute_force(scene: &Scene, origin: Vec3, direction: Vec3, max_distance: f32) -> Option<Hit> {
    let mut best: Option<Hit> = None;
    for (index, t) in scene.triangles.iter().enumerate() {
        let [v0, v1, v2] = t.positions;
        let (e1, e2) = (v1 - v0, v2 - v0);
        let p = direction.cross(e2);
        let det = e1.dot(p);
        if det.abs() < f32::MIN_POSITIVE {
            continue;
        }
        let inverse = 1.0 / det;
        let s = origin - v0;
        let b1 = s.dot(p) * inverse;
        let q = s.cross(e1);
        let b2 = direction.dot(q) * inverse;
        let distance = e2.dot(q) * inverse;
        let inside = b1 >= 0.0 && b2 >= 0.0 && b1 + b2 <= 1.0 && distance > 0.0 && distance < max_distance;
        if inside && best.is_none_or(|b| distance < b.distance) {
            best = Some(Hit { triangle: index as u32, distance, barycentric: Vec2::new(b1, b2) });
        }
    }
    best
}

fn check(scene: &Scene, bvh: &Bvh, origin: Vec3, direction: Vec3, max_distance: f32) {
    let expected = brute_force(scene, origin, direction, max_distance);
    let found = bvh.closest_hit(scene, origin, direction, max_distance);
    match (found, expected) {
        (Some(f), Some(e)) => {
            // Equal distances within rounding; the triangle may differ only
            // where two triangles are hit at the same distance.
            assert!((f.distance - e.distance).abs() <= 1e-4 * e.distance.max(1.0), "{f:?} against {e:?}");
            if f.triangle != e.triangle {
                let other = brute_force(&scene_with_only(scene, f.triangle), origin, direction, max_distance);
                assert!(other.is_some_and(|o| (o.distance - e.distance).abs() <= 1e-4 * e.distance.max(1.0)));
            }
        }
        (None, None) => {}
        (f, e) => panic!("ray {origin} {direction} up to {max_distance}: BVH {f:?}, brute force {e:?}"),
    }
    assert_eq!(bvh.occluded(scene, origin, direction, max_distance), expected.is_some());
}

fn scene_with_only(scene: &Scene, triangle: u32) -> Scene {
    self::scene(vec![scene.triangles[triangle as usize]])
}

#[test]
fn queries_match_testing_every_triangle() {
    let mut random = Random(3);
    for count in [1, 3, 4, 5, 17, 200, 3000] {
        let scene = scene(random.triangles(count, 1.5));
        let bvh = Bvh::build(&scene);
        let portable = Bvh::build(&scene).with_portable_traversal();
        for _ in 0..2000 {
            let (origin, direction, max_distance) = random.ray();
            check(&scene, &bvh, origin, direction, max_distance);
            check(&scene, &portable, origin, direction, max_distance);
        }
    }
}

#[test]
fn the_avx2_and_portable_traversals_give_the_same_bits() {
    let mut random = Random(11);
    let scene = scene(random.triangles(5000, 0.8));
    let fastest = Bvh::build(&scene);
    if !fastest.uses_avx2() {
        testing::skip_lacking(testing::AVX2, "this CPU has no AVX2, so only the portable traversal runs here");
        return;
    }
    let portable = Bvh::build(&scene).with_portable_traversal();
    let mut hits = 0;
    for _ in 0..20_000 {
        let (origin, direction, max_distance) = random.ray();
        let hit = fastest.closest_hit(&scene, origin, direction, max_distance);
        assert_eq!(hit, portable.closest_hit(&scene, origin, direction, max_distance), "{origin} {direction}");
        let occluded = fastest.occluded(&scene, origin, direction, max_distance);
        assert_eq!(occluded, portable.occluded(&scene, origin, direction, max_distance));
        hits += usize::from(hit.is_some());
    }
    assert!(hits > 2000, "only {hits} of the rays hit: the test would not test");
}

#[test]
fn axis_aligned_rays_and_flat_boxes() {
    // A grid of quads in the plane z = 0: every box has zero thickness in z.
    let mut triangles = Vec::new();
    for i in 0..8 {
        for j in 0..8 {
            let (x, y) = (i as f32, j as f32);
            let corners = [Vec3::new(x, y, 0.0), Vec3::new(x + 1.0, y, 0.0), Vec3::new(x + 1.0, y + 1.0, 0.0)];
            triangles.push(triangle(corners));
            triangles.push(triangle([corners[0], corners[2], Vec3::new(x, y + 1.0, 0.0)]));
        }
    }
    let scene = scene(triangles);
    let bvh = Bvh::build(&scene);
    let mut random = Random(5);
    for _ in 0..2000 {
        let origin = Vec3::new(random.next() * 10.0 - 1.0, random.next() * 10.0 - 1.0, 3.0);
        check(&scene, &bvh, origin, Vec3::NEG_Z, f32::INFINITY);
        check(&scene, &bvh, origin, Vec3::Z, f32::INFINITY);
        check(&scene, &bvh, origin.with_z(0.0), Vec3::X, f32::INFINITY);
    }
    assert!(bvh.closest_hit(&scene, Vec3::new(0.5, 0.25, 3.0), Vec3::NEG_Z, 2.0).is_none(), "beyond max_distance");
}

#[test]
fn an_empty_scene_has_no_hits() {
    let scene = scene(Vec::new());
    let bvh = Bvh::build(&scene);
    assert!(bvh.closest_hit(&scene, Vec3::ZERO, Vec3::X, f32::INFINITY).is_none());
    assert!(!bvh.occluded(&scene, Vec3::ZERO, Vec3::X, f32::INFINITY));
}

/// `scene` with its first `count` triangles emissive.
fn with_emitters(mut scene: Scene, count: usize) -> Scene {
    scene.materials.push(Material { emission: Vec3::ONE, ..Material::fallback("lamp") });
    for triangle in &mut scene.triangles[..count] {
        triangle.material = 1;
    }
    scene
}

#[test]
fn a_ray_whose_closest_hit_is_an_emitter_may_always_meet_one() {
    let mut random = Random(17);
    for emitters in [0, 1, 8, 9, 32, 33] {
        let scene = with_emitters(scene(random.triangles(400, 1.2)), emitters);
        for bvh in [Bvh::build(&scene), Bvh::build(&scene).with_portable_traversal()] {
            let (mut emitters_hit, mut ruled_out) = (0, 0);
            for ray in 0..6000 {
                let (origin, direction) = if emitters > 0 && ray % 2 == 0 {
                    // Aimed at a corner or an edge of an emitter, where a ray
                    // meets two triangles at one distance, or from a point on one.
                    let [v0, v1, v2] = scene.triangles[ray / 2 % emitters].positions;
                    let target = [v0, (v0 + v1) * 0.5, (v1 + v2) * 0.5, v0 * 0.2 + v1 * 0.3 + v2 * 0.5][ray / 2 % 4];
                    let origin = if ray % 6 == 0 { (v0 + v1 + v2) / 3.0 } else { random.point(14.0) };
                    (origin, (target - origin + random.point(1e-3)).normalize())
                } else {
                    let (origin, direction, _) = random.ray();
                    (origin, direction)
                };
                let meets = bvh.may_meet_emitter(origin, direction);
                let hit = bvh.closest_hit(&scene, origin, direction, f32::INFINITY);
                if let Some(hit) = hit.filter(|hit| (hit.triangle as usize) < emitters) {
                    assert!(meets, "{emitters} emitters: the ray {origin} {direction} hits emitter {hit:?}");
                    emitters_hit += 1;
                }
                ruled_out += usize::from(!meets);
            }
            if emitters <= 32 {
                assert!(ruled_out > 1000, "{emitters} emitters: only {ruled_out} of 6000 rays ruled out");
            } else {
                assert_eq!(ruled_out, 0, "more than 32 emitters are not listed, so no ray is ruled out");
            }
            if emitters > 0 {
                assert!(emitters_hit > 500, "{emitters} emitters: only {emitters_hit} rays hit one");
            }
        }
    }
}
