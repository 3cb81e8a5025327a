//! Ray queries over the scene's triangles through an 8-wide BVH traversed
//! with SIMD, with cut-out surfaces skipped where their opacity is below the
//! cutoff.
//!
//! obvhs builds the tree (PLOC, reinsertion, SAH leaf collapse to at most four
//! triangles per leaf) as a binary BVH; it is collapsed here to nodes of eight
//! children whose boxes are stored lane by lane, so that one ray meets all
//! eight boxes in a few 8-wide operations, and a leaf's four triangles in
//! 4-wide ones (through the `wide` crate: AVX where the build targets it,
//! two SSE or NEON halves otherwise). Against obvhs's own
//! compressed wide BVH, whose traversal tests a leaf's triangles one at a
//! time, one-bounce paths render 23% faster on the Cornell box and 15% faster
//! in Sponza (bench/README.md).

use std::time::{Duration, Instant};

use glam::{Vec2, Vec3, Vec3A};
use obvhs::{BvhBuildParams, bvh2::Bvh2, bvh2::builder::build_bvh2_from_tris};
use scene::Scene;
use wide::{CmpGe, CmpGt, CmpLe, CmpLt, f32x4, f32x8};

use crate::material;
use crate::sampler::hash_unit;

/// Children per node, one per lane of a node's box test.
type NodeLanes = f32x8;
const NODE_LANES: usize = 8;
/// Triangles per leaf, one per lane of a leaf's triangle test.
type LeafLanes = f32x4;
const LEAF_LANES: usize = 4;

/// The closest surface along a ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Index into the scene's triangles.
    pub triangle: u32,
    pub distance: f32,
    /// Barycentric weights of the triangle's second and third vertex.
    pub barycentric: Vec2,
}

/// A child reference: an inner node's index, a leaf's index with
/// [`LEAF`] set, or [`EMPTY`].
type Child = u32;
const LEAF: Child = 1 << 31;
const EMPTY: Child = u32::MAX;

/// Eight children's boxes, lane i for child i; four cache lines.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct Node {
    min: [[f32; NODE_LANES]; 3],
    max: [[f32; NODE_LANES]; 3],
    children: [Child; NODE_LANES],
    /// Bit i set where lane i holds a child.
    used_lanes: i32,
}

/// Up to four triangles as Möller-Trumbore wants them, lane by lane. Unused
/// lanes hold a triangle with zero edges, which no ray hits.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct Leaf {
    v0: [LeafLanes; 3],
    edge1: [LeafLanes; 3],
    edge2: [LeafLanes; 3],
}

/// Per leaf lane: the scene triangle, and whether its material is a cut-out
/// that rays must test.
#[derive(Clone, Copy)]
struct LeafTriangle {
    scene_index: u32,
    cut_out: bool,
}

pub struct Bvh {
    nodes: Vec<Node>,
    leaves: Vec<Leaf>,
    leaf_triangles: Vec<[LeafTriangle; LEAF_LANES]>,
    /// The root: a node, a leaf, or `EMPTY` for a scene without triangles.
    root: Child,
    /// Whether this CPU runs the AVX2 traversal.
    #[cfg(target_arch = "x86_64")]
    has_avx2: bool,
    pub build_time: Duration,
}

/// One ray, splatted across lanes for the box and triangle tests.
struct SplatRay {
    origin: Vec3,
    direction: Vec3,
    origin_leaf: [LeafLanes; 3],
    direction_leaf: [LeafLanes; 3],
    inverse_direction: [f32; 3],
}

impl SplatRay {
    fn new(origin: Vec3, direction: Vec3) -> Self {
        // A zero component would make 0 * inf = NaN in the slab test; a tiny
        // one gives the same boxes hit and finite products.
        let safe = |d: f32| if d.abs() < 1e-30 { 1e-30f32.copysign(d) } else { d };
        let inverse_direction = [direction.x, direction.y, direction.z].map(|d| 1.0 / safe(d));
        Self {
            origin,
            direction,
            origin_leaf: origin.to_array().map(LeafLanes::splat),
            direction_leaf: direction.to_array().map(LeafLanes::splat),
            inverse_direction,
        }
    }

    /// Möller-Trumbore against a leaf's four triangles: distances,
    /// barycentrics and the lanes hit within (0, max_distance).
    #[inline(always)]
    fn triangles(&self, leaf: &Leaf, max_distance: f32) -> (LeafLanes, LeafLanes, LeafLanes, i32) {
        let [dx, dy, dz] = self.direction_leaf;
        let [e1x, e1y, e1z] = leaf.edge1;
        let [e2x, e2y, e2z] = leaf.edge2;
        let (px, py, pz) = (dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x);
        let determinant = e1x * px + e1y * py + e1z * pz;
        let inverse = LeafLanes::splat(1.0) / determinant;
        let (sx, sy, sz) =
            (self.origin_leaf[0] - leaf.v0[0], self.origin_leaf[1] - leaf.v0[1], self.origin_leaf[2] - leaf.v0[2]);
        let b1 = (sx * px + sy * py + sz * pz) * inverse;
        let (qx, qy, qz) = (sy * e1z - sz * e1y, sz * e1x - sx * e1z, sx * e1y - sy * e1x);
        let b2 = (dx * qx + dy * qy + dz * qz) * inverse;
        let t = (e2x * qx + e2y * qy + e2z * qz) * inverse;
        let zero = LeafLanes::splat(0.0);
        let hit = determinant.abs().cmp_ge(LeafLanes::splat(f32::MIN_POSITIVE))
            & b1.cmp_ge(zero)
            & b2.cmp_ge(zero)
            & (b1 + b2).cmp_le(LeafLanes::splat(1.0))
            & t.cmp_gt(zero)
            & t.cmp_lt(LeafLanes::splat(max_distance));
        (t, b1, b2, hit.move_mask())
    }
}

/// Entry distances into a node's boxes, lane by lane.
type NodeDistances = [f32; NODE_LANES];

/// The slab test of one ray against a node's eight boxes: the entry distance
/// into each, and the lanes whose box the ray meets within (0, max_distance).
/// Both forms compute the same bits (the same operations in the same order).
trait BoxTest {
    fn boxes(ray: &SplatRay, node: &Node, max_distance: f32) -> (NodeDistances, i32);
}

/// Through `wide`: two SSE or NEON halves, or AVX where the build targets it.
struct PortableBoxes;

impl BoxTest for PortableBoxes {
    #[inline(always)]
    fn boxes(ray: &SplatRay, node: &Node, max_distance: f32) -> (NodeDistances, i32) {
        let mut enter = NodeLanes::splat(0.0);
        let mut exit = NodeLanes::splat(max_distance);
        for axis in 0..3 {
            let origin = NodeLanes::splat(ray.origin[axis]);
            let inverse = NodeLanes::splat(ray.inverse_direction[axis]);
            let near = (NodeLanes::from(node.min[axis]) - origin) * inverse;
            let far = (NodeLanes::from(node.max[axis]) - origin) * inverse;
            enter = enter.fast_max(near.fast_min(far));
            exit = exit.fast_min(near.fast_max(far));
        }
        (enter.to_array(), enter.cmp_le(exit).move_mask() & node.used_lanes)
    }
}

/// AVX's 8-wide registers, for a build that targets baseline x86-64 running
/// on a CPU that has them: only inside [`Bvh::closest_hit_avx2`] and
/// [`Bvh::occluded_avx2`], which the CPU check guards.
#[cfg(target_arch = "x86_64")]
struct AvxBoxes;

#[cfg(target_arch = "x86_64")]
impl BoxTest for AvxBoxes {
    #[inline(always)]
    fn boxes(ray: &SplatRay, node: &Node, max_distance: f32) -> (NodeDistances, i32) {
        use std::arch::x86_64::*;
        // SAFETY: reached only from functions compiled for AVX2 and called
        // after the CPU was found to have it; the loads read 32-byte-aligned
        // rows of a 64-byte-aligned node.
        unsafe {
            let mut enter = _mm256_setzero_ps();
            let mut exit = _mm256_set1_ps(max_distance);
            for axis in 0..3 {
                let origin = _mm256_set1_ps(ray.origin[axis]);
                let inverse = _mm256_set1_ps(ray.inverse_direction[axis]);
                let near = _mm256_mul_ps(_mm256_sub_ps(_mm256_load_ps(node.min[axis].as_ptr()), origin), inverse);
                let far = _mm256_mul_ps(_mm256_sub_ps(_mm256_load_ps(node.max[axis].as_ptr()), origin), inverse);
                enter = _mm256_max_ps(enter, _mm256_min_ps(near, far));
                exit = _mm256_min_ps(exit, _mm256_max_ps(near, far));
            }
            let mut distances = [0.0; NODE_LANES];
            _mm256_storeu_ps(distances.as_mut_ptr(), enter);
            let hit = _mm256_cmp_ps::<_CMP_LE_OQ>(enter, exit);
            (distances, _mm256_movemask_ps(hit) & node.used_lanes)
        }
    }
}

/// A traversal stack that lives on the machine stack, spilling to the heap
/// only for trees deeper than any real scene's.
struct Stack {
    fixed: [(Child, f32); 64],
    len: usize,
    spilled: Vec<(Child, f32)>,
}

impl Stack {
    fn new() -> Self {
        Self { fixed: [(EMPTY, 0.0); 64], len: 0, spilled: Vec::new() }
    }

    #[inline(always)]
    fn push(&mut self, child: Child, distance: f32) {
        if self.len < self.fixed.len() {
            self.fixed[self.len] = (child, distance);
            self.len += 1;
        } else {
            self.spilled.push((child, distance));
        }
    }

    #[inline(always)]
    fn pop(&mut self) -> Option<(Child, f32)> {
        if let Some(entry) = self.spilled.pop() {
            return Some(entry);
        }
        if self.len == 0 {
            return None;
        }
        self.len -= 1;
        Some(self.fixed[self.len])
    }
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
        let params = BvhBuildParams { max_prims_per_leaf: LEAF_LANES as u32, ..BvhBuildParams::medium_build() };
        let mut builder =
            Builder { scene, triangles: &triangles, nodes: Vec::new(), leaves: Vec::new(), leaf_triangles: Vec::new() };
        let root = if triangles.is_empty() {
            EMPTY
        } else {
            let bvh2 = build_bvh2_from_tris(&triangles, params, &mut Duration::default());
            builder.child(&bvh2, 0)
        };
        let Builder { nodes, leaves, leaf_triangles, .. } = builder;
        Self {
            nodes,
            leaves,
            leaf_triangles,
            root,
            #[cfg(target_arch = "x86_64")]
            has_avx2: std::arch::is_x86_feature_detected!("avx2"),
            build_time: start.elapsed(),
        }
    }

    /// The same tree traversed with the portable box test even where the CPU
    /// has AVX2: for comparing the two, which must give the same bits.
    pub fn with_portable_traversal(self) -> Self {
        Self {
            #[cfg(target_arch = "x86_64")]
            has_avx2: false,
            ..self
        }
    }

    /// Whether queries take the AVX2 traversal.
    pub fn uses_avx2(&self) -> bool {
        #[cfg(target_arch = "x86_64")]
        return self.has_avx2;
        #[cfg(not(target_arch = "x86_64"))]
        false
    }

    /// The nearest opaque surface in (0, max_distance).
    pub fn closest_hit(&self, scene: &Scene, origin: Vec3, direction: Vec3, max_distance: f32) -> Option<Hit> {
        #[cfg(target_arch = "x86_64")]
        if self.has_avx2 {
            // SAFETY: the CPU was found to have AVX2 when the tree was built.
            return unsafe { self.closest_hit_avx2(scene, origin, direction, max_distance) };
        }
        self.closest_hit_with::<PortableBoxes>(scene, origin, direction, max_distance)
    }

    /// Whether any opaque surface lies in (0, max_distance).
    pub fn occluded(&self, scene: &Scene, origin: Vec3, direction: Vec3, max_distance: f32) -> bool {
        #[cfg(target_arch = "x86_64")]
        if self.has_avx2 {
            // SAFETY: as in `closest_hit`.
            return unsafe { self.occluded_avx2(scene, origin, direction, max_distance) };
        }
        self.occluded_with::<PortableBoxes>(scene, origin, direction, max_distance)
    }

    /// The traversal compiled for AVX2, the leaf tests and cut-outs inlined
    /// into it.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn closest_hit_avx2(&self, scene: &Scene, origin: Vec3, direction: Vec3, max_distance: f32) -> Option<Hit> {
        self.closest_hit_with::<AvxBoxes>(scene, origin, direction, max_distance)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn occluded_avx2(&self, scene: &Scene, origin: Vec3, direction: Vec3, max_distance: f32) -> bool {
        self.occluded_with::<AvxBoxes>(scene, origin, direction, max_distance)
    }

    #[inline(always)]
    fn closest_hit_with<Boxes: BoxTest>(
        &self,
        scene: &Scene,
        origin: Vec3,
        direction: Vec3,
        max_distance: f32,
    ) -> Option<Hit> {
        let ray = SplatRay::new(origin, direction);
        let mut hit = None;
        self.traverse::<Boxes>(&ray, max_distance, |leaf, closest| {
            let (t, b1, b2, mut mask) = ray.triangles(&self.leaves[leaf], *closest);
            let (t, b1, b2) = (t.to_array(), b1.to_array(), b2.to_array());
            while mask != 0 {
                let lane = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                let triangle = self.leaf_triangles[leaf][lane];
                let barycentric = Vec2::new(b1[lane], b2[lane]);
                if t[lane] < *closest && self.opaque_at(scene, &ray, triangle, barycentric) {
                    *closest = t[lane];
                    hit = Some(Hit { triangle: triangle.scene_index, distance: t[lane], barycentric });
                }
            }
            false
        });
        hit
    }

    #[inline(always)]
    fn occluded_with<Boxes: BoxTest>(&self, scene: &Scene, origin: Vec3, direction: Vec3, max_distance: f32) -> bool {
        let ray = SplatRay::new(origin, direction);
        let mut occluded = false;
        self.traverse::<Boxes>(&ray, max_distance, |leaf, max_distance| {
            let (_, b1, b2, mut mask) = ray.triangles(&self.leaves[leaf], *max_distance);
            let (b1, b2) = (b1.to_array(), b2.to_array());
            while mask != 0 {
                let lane = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                if self.opaque_at(scene, &ray, self.leaf_triangles[leaf][lane], Vec2::new(b1[lane], b2[lane])) {
                    occluded = true;
                    return true;
                }
            }
            false
        });
        occluded
    }

    /// Calls `visit(leaf, max_distance)` for every leaf whose box the ray
    /// enters before `max_distance`, nearest box first; `visit` may shorten
    /// `max_distance` (a closer hit) and returns true to stop.
    #[inline(always)]
    fn traverse<Boxes: BoxTest>(
        &self,
        ray: &SplatRay,
        max_distance: f32,
        mut visit: impl FnMut(usize, &mut f32) -> bool,
    ) {
        let mut max_distance = max_distance;
        let mut stack = Stack::new();
        let mut current = self.root;
        if current == EMPTY {
            return;
        }
        loop {
            if current & LEAF != 0 {
                if visit((current & !LEAF) as usize, &mut max_distance) {
                    return;
                }
            } else {
                let node = &self.nodes[current as usize];
                let (enter, mask) = Boxes::boxes(ray, node, max_distance);
                if mask != 0 {
                    current = self.descend(&mut stack, node, enter, mask);
                    continue;
                }
            }
            current = loop {
                match stack.pop() {
                    None => return,
                    Some((child, distance)) if distance < max_distance => break child,
                    Some(_) => {}
                }
            };
        }
    }

    /// The nearest of a node's hit children, to visit next; the others are
    /// pushed farthest first, and their loads started.
    #[inline(always)]
    fn descend(&self, stack: &mut Stack, node: &Node, distances: NodeDistances, mut mask: i32) -> Child {
        if mask & (mask - 1) == 0 {
            return node.children[mask.trailing_zeros() as usize];
        }
        let mut hits = [(EMPTY, 0.0f32); NODE_LANES];
        let mut count = 0;
        while mask != 0 {
            let lane = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            let entry = (node.children[lane], distances[lane]);
            self.prefetch(entry.0);
            // Insertion into `hits`, kept in decreasing distance.
            let mut at = count;
            while at > 0 && hits[at - 1].1 < entry.1 {
                hits[at] = hits[at - 1];
                at -= 1;
            }
            hits[at] = entry;
            count += 1;
        }
        for &(child, distance) in &hits[..count - 1] {
            stack.push(child, distance);
        }
        hits[count - 1].0
    }

    /// Starts loading a child that traversal will visit, so that the loads of
    /// all of a node's hit children overlap instead of each waiting in turn.
    #[inline(always)]
    fn prefetch(&self, child: Child) {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
            let (start, size) = if child & LEAF == 0 {
                (std::ptr::from_ref(&self.nodes[child as usize]).cast::<i8>(), size_of::<Node>())
            } else {
                (std::ptr::from_ref(&self.leaves[(child & !LEAF) as usize]).cast::<i8>(), size_of::<Leaf>())
            };
            for offset in (0..size).step_by(64) {
                // SAFETY: a prefetch is a hint that never faults, and the
                // address lies inside the node or leaf.
                unsafe { _mm_prefetch::<_MM_HINT_T0>(start.wrapping_add(offset)) };
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = child;
    }

    /// The cut-out test for masked materials; other surfaces are opaque.
    #[inline(always)]
    fn opaque_at(&self, scene: &Scene, ray: &SplatRay, leaf_triangle: LeafTriangle, barycentric: Vec2) -> bool {
        if !leaf_triangle.cut_out {
            return true;
        }
        let triangle_index = leaf_triangle.scene_index;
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
        material::is_opaque(material, &scene.textures, uv, threshold)
    }
}

/// Collapses obvhs's binary tree into 8-wide nodes and 4-wide leaves.
struct Builder<'a> {
    scene: &'a Scene,
    triangles: &'a [obvhs::triangle::Triangle],
    nodes: Vec<Node>,
    leaves: Vec<Leaf>,
    leaf_triangles: Vec<[LeafTriangle; LEAF_LANES]>,
}

impl Builder<'_> {
    /// The reference to binary node `index`, built with everything below it.
    fn child(&mut self, bvh2: &Bvh2, index: usize) -> Child {
        let node = &bvh2.nodes[index];
        if node.prim_count > 0 {
            let first = node.first_index as usize;
            let primitives = &bvh2.primitive_indices[first..first + node.prim_count as usize];
            return self.leaf(primitives);
        }
        // Open the largest inner child until there are eight.
        let mut children = vec![node.first_index as usize, node.first_index as usize + 1];
        while children.len() < NODE_LANES {
            let widest = children
                .iter()
                .enumerate()
                .filter(|&(_, &c)| bvh2.nodes[c].prim_count == 0)
                .max_by(|(_, a), (_, b)| bvh2.nodes[**a].aabb.half_area().total_cmp(&bvh2.nodes[**b].aabb.half_area()))
                .map(|(position, _)| position);
            let Some(position) = widest else { break };
            let opened = children.swap_remove(position);
            let first = bvh2.nodes[opened].first_index as usize;
            children.extend([first, first + 1]);
        }
        let slot = self.nodes.len();
        // A placeholder, so that children get the later slots.
        self.nodes.push(Node {
            min: [[0.0; NODE_LANES]; 3],
            max: [[0.0; NODE_LANES]; 3],
            children: [EMPTY; NODE_LANES],
            used_lanes: 0,
        });
        let mut min = [[f32::INFINITY; NODE_LANES]; 3];
        let mut max = [[f32::INFINITY; NODE_LANES]; 3];
        let mut references = [EMPTY; NODE_LANES];
        for (lane, &c) in children.iter().enumerate() {
            let aabb = bvh2.nodes[c].aabb;
            for axis in 0..3 {
                min[axis][lane] = aabb.min[axis];
                max[axis][lane] = aabb.max[axis];
            }
            references[lane] = self.child(bvh2, c);
        }
        self.nodes[slot] = Node { min, max, children: references, used_lanes: (1 << children.len()) - 1 };
        slot as Child
    }

    fn leaf(&mut self, primitives: &[u32]) -> Child {
        // obvhs's collapse honours max_prims_per_leaf; a larger leaf would
        // lose triangles here, so it is a broken invariant, not a case.
        assert!(
            primitives.len() <= LEAF_LANES,
            "obvhs made a leaf of {} triangles, above {LEAF_LANES}",
            primitives.len()
        );
        let mut lanes = [[[0.0f32; LEAF_LANES]; 3]; 3];
        let mut leaf_triangles = [LeafTriangle { scene_index: u32::MAX, cut_out: false }; LEAF_LANES];
        for (lane, &primitive) in primitives.iter().enumerate() {
            let t = self.triangles[primitive as usize];
            let corners = [t.v0, t.v1 - t.v0, t.v2 - t.v0];
            for (part, corner) in corners.iter().enumerate() {
                for axis in 0..3 {
                    lanes[part][axis][lane] = corner[axis];
                }
            }
            let triangle = &self.scene.triangles[primitive as usize];
            leaf_triangles[lane] = LeafTriangle {
                scene_index: primitive,
                cut_out: self.scene.materials[triangle.material as usize].is_cut_out(),
            };
        }
        let [v0, edge1, edge2] = lanes.map(|part| part.map(LeafLanes::new));
        self.leaves.push(Leaf { v0, edge1, edge2 });
        self.leaf_triangles.push(leaf_triangles);
        LEAF | (self.leaves.len() - 1) as Child
    }
}

/// Attribute at barycentric (b1, b2) of the second and third vertex.
pub fn interpolate<T>(values: [T; 3], barycentric: Vec2) -> T
where
    T: std::ops::Mul<f32, Output = T> + std::ops::Add<Output = T> + Copy,
{
    values[0] * (1.0 - barycentric.x - barycentric.y) + values[1] * barycentric.x + values[2] * barycentric.y
}
