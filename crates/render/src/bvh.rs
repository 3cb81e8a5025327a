//! Ray queries over the scene's triangles through an 8-wide BVH traversed
//! with SIMD, with cut-out surfaces skipped where their opacity is below the
//! cutoff.
//!
//! obvhs builds the tree (PLOC, reinsertion, SAH leaf collapse to at most
//! eight triangles per leaf) as a binary BVH; it is collapsed here to nodes of
//! eight children whose boxes are stored lane by lane, so that one ray meets
//! all eight boxes, or a leaf's eight triangles, in a few 8-wide operations:
//! AVX where the CPU has AVX2 (checked at run time), two SSE or NEON halves
//! through the `wide` crate elsewhere, the same bits either way. Against
//! obvhs's own compressed wide BVH, whose traversal tests a leaf's triangles
//! one at a time, the first 4-wide form of this traversal rendered one-bounce
//! paths 23% faster on the Cornell box and 15% faster in Sponza, and the
//! 8-wide one is 11-17% faster again on large scenes (bench/README.md).

use std::mem::MaybeUninit;
use std::time::{Duration, Instant};

use glam::{Vec2, Vec3, Vec3A};
use obvhs::{BvhBuildParams, bvh2::Bvh2, bvh2::builder::build_bvh2_from_tris};
use scene::Scene;
use std::ops::{Add, Div, Mul, Sub};

use wide::{CmpGe, CmpGt, CmpLe, CmpLt, f32x8};

use crate::material;
use crate::memory::{prefer_huge_pages, prefetch_lines};
use crate::sampler::hash_unit;

/// Children per node and triangles per leaf: one per lane of a box or
/// triangle test.
const LANES: usize = 8;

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
    /// The boxes' lower bounds (`[0]`) and upper bounds (`[1]`), per axis.
    bounds: [[[f32; LANES]; 3]; 2],
    children: [Child; LANES],
    /// Bit i set where lane i holds a child.
    used_lanes: i32,
    /// The lanes by decreasing box area, the used ones first: the order of
    /// [`Order::LargestFirst`]. Kept beside the lanes rather than sorting
    /// them, since reordering them would change which of two equally near
    /// boxes a closest-hit query visits first, and with it which of two
    /// triangles at the same distance it returns (the atrium has such rays).
    largest_first: [u8; LANES],
    /// Each lane's place in `largest_first`.
    area_rank: [u8; LANES],
}

const _: () = assert!(size_of::<Node>() == 4 * 64);

/// Up to eight triangles as Möller-Trumbore wants them, lane by lane, and
/// which scene triangles they are: five cache lines, the references in what
/// would otherwise be the last line's padding, so that a hit needs no load
/// beyond the leaf's own (a separate array of them cost a cache miss a hit).
/// Unused lanes hold a triangle with zero edges, which no ray hits.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct Leaf {
    v0: [[f32; LANES]; 3],
    edge1: [[f32; LANES]; 3],
    edge2: [[f32; LANES]; 3],
    triangles: [LeafTriangle; LANES],
}

const _: () = assert!(size_of::<Leaf>() == 5 * 64);

/// The most emissive triangles [`Bvh::may_meet_emitter`] tests one by one:
/// four leaves, a few box tests' worth of work; a scene with more queries
/// the tree as before.
const LISTED_EMITTERS_AT_MOST: usize = 4 * LANES;

/// A scene triangle's index, with [`CUT_OUT`] set where its material is a
/// cut-out that rays must test.
type LeafTriangle = u32;
const CUT_OUT: LeafTriangle = 1 << 31;

pub struct Bvh {
    nodes: Vec<Node>,
    leaves: Vec<Leaf>,
    /// Every emissive triangle, in leaves of their own, where the scene has
    /// at most [`LISTED_EMITTERS_AT_MOST`]: [`Bvh::may_meet_emitter`] tests
    /// them all.
    emitters: Option<Vec<Leaf>>,
    /// The root: a node, a leaf, or `EMPTY` for a scene without triangles.
    root: Child,
    /// Whether queries take the AVX2 traversal (never off x86-64).
    has_avx2: bool,
    pub build_time: Duration,
}

/// One ray as the box and triangle tests read it.
struct Ray {
    origin: Vec3,
    direction: Vec3,
    inverse_direction: Vec3,
    /// Per axis, which of a box's bounds the ray meets first: 0 (the lower)
    /// where it runs towards +axis, 1 where it runs towards -axis.
    near_bound: [usize; 3],
}

impl Ray {
    fn new(origin: Vec3, direction: Vec3) -> Self {
        // A zero component would make 0 * inf = NaN in the slab test; a tiny
        // one gives the same boxes hit and finite products.
        let safe = |d: f32| if d.abs() < 1e-30 { 1e-30f32.copysign(d) } else { d };
        let inverse_direction = direction.map(|d| 1.0 / safe(d));
        let near_bound = inverse_direction.to_array().map(|inverse| usize::from(inverse < 0.0));
        Self { origin, direction, inverse_direction, near_bound }
    }
}

/// Eight f32 lanes: what the box and triangle tests need of a SIMD type.
/// Both kinds do each operation as the same instruction on every lane (no
/// fused multiply-adds), so they give the same bits.
trait Lanes: Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self> {
    fn splat(value: f32) -> Self;
    fn load(values: &[f32; LANES]) -> Self;
    fn to_array(self) -> [f32; LANES];
    /// `_mm_min_ps`'s rule: `other` where either is NaN.
    fn min(self, other: Self) -> Self;
    fn max(self, other: Self) -> Self;
    fn abs(self) -> Self;
    /// Lanes where both conditions hold, as a mask.
    fn and(self, other: Self) -> Self;
    fn ge(self, other: Self) -> Self;
    fn gt(self, other: Self) -> Self;
    fn le(self, other: Self) -> Self;
    fn lt(self, other: Self) -> Self;
    /// Bit i set where lane i of a mask is.
    fn bits(self) -> i32;
}

/// The `Lanes` methods of two operands, each as the function given.
macro_rules! binary_lanes {
    ($($name:ident => $function:expr),* $(,)?) => {
        $(
            #[inline(always)]
            fn $name(self, other: Self) -> Self {
                ($function)(self, other)
            }
        )*
    };
}

/// Through `wide`: two SSE or NEON halves, or AVX where the build targets it.
impl Lanes for f32x8 {
    #[inline(always)]
    fn splat(value: f32) -> Self {
        f32x8::splat(value)
    }
    #[inline(always)]
    fn load(values: &[f32; LANES]) -> Self {
        f32x8::from(*values)
    }
    #[inline(always)]
    fn to_array(self) -> [f32; LANES] {
        f32x8::to_array(self)
    }
    binary_lanes! {
        min => Self::fast_min,
        max => Self::fast_max,
        and => std::ops::BitAnd::bitand,
        ge => Self::cmp_ge,
        gt => Self::cmp_gt,
        le => Self::cmp_le,
        lt => Self::cmp_lt,
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f32x8::abs(self)
    }
    #[inline(always)]
    fn bits(self) -> i32 {
        self.move_mask()
    }
}

/// AVX's 8-wide registers, for a build that targets baseline x86-64 running
/// on a CPU that has them: used only inside [`Bvh::closest_hit_avx2`] and
/// [`Bvh::occluded_avx2`], which the CPU check guards, and inlined there.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct Avx(std::arch::x86_64::__m256);

/// An `Avx` is only made inside the AVX2 traversal, which runs only on a CPU
/// found to have AVX2: what each `unsafe` block below rests on.
#[cfg(target_arch = "x86_64")]
mod avx {
    use std::arch::x86_64::*;
    use std::ops::{Add, Div, Mul, Sub};

    use super::{Avx, LANES, Lanes};

    macro_rules! arithmetic {
        ($trait:ident, $method:ident, $intrinsic:ident) => {
            impl $trait for Avx {
                type Output = Avx;
                #[inline(always)]
                fn $method(self, other: Avx) -> Avx {
                    // SAFETY: an `Avx` exists only in the AVX2 traversal, which runs only where the CPU has AVX2.
                    Avx(unsafe { $intrinsic(self.0, other.0) })
                }
            }
        };
    }
    arithmetic!(Add, add, _mm256_add_ps);
    arithmetic!(Sub, sub, _mm256_sub_ps);
    arithmetic!(Mul, mul, _mm256_mul_ps);
    arithmetic!(Div, div, _mm256_div_ps);

    impl Lanes for Avx {
        #[inline(always)]
        fn splat(value: f32) -> Self {
            // SAFETY: an `Avx` exists only in the AVX2 traversal, which runs only where the CPU has AVX2.
            Avx(unsafe { _mm256_set1_ps(value) })
        }
        #[inline(always)]
        fn load(values: &[f32; LANES]) -> Self {
            // SAFETY: an `Avx` exists only in the AVX2 traversal, which runs only where the CPU has AVX2.
            Avx(unsafe { _mm256_loadu_ps(values.as_ptr()) })
        }
        #[inline(always)]
        fn to_array(self) -> [f32; LANES] {
            let mut values = [0.0; LANES];
            // SAFETY: an `Avx` exists only in the AVX2 traversal, which runs only where the CPU has AVX2.
            unsafe { _mm256_storeu_ps(values.as_mut_ptr(), self.0) };
            values
        }
        binary_lanes! {
            // SAFETY: an `Avx` exists only in the AVX2 traversal, which runs only where the CPU has AVX2.
            min => |a: Avx, b: Avx| Avx(unsafe { _mm256_min_ps(a.0, b.0) }),
            // SAFETY: an `Avx` exists only in the AVX2 traversal, which runs only where the CPU has AVX2.
            max => |a: Avx, b: Avx| Avx(unsafe { _mm256_max_ps(a.0, b.0) }),
            // SAFETY: an `Avx` exists only in the AVX2 traversal, which runs only where the CPU has AVX2.
            and => |a: Avx, b: Avx| Avx(unsafe { _mm256_and_ps(a.0, b.0) }),
            // SAFETY: an `Avx` exists only in the AVX2 traversal, which runs only where the CPU has AVX2.
            ge => |a: Avx, b: Avx| Avx(unsafe { _mm256_cmp_ps::<_CMP_GE_OQ>(a.0, b.0) }),
            // SAFETY: an `Avx` exists only in the AVX2 traversal, which runs only where the CPU has AVX2.
            gt => |a: Avx, b: Avx| Avx(unsafe { _mm256_cmp_ps::<_CMP_GT_OQ>(a.0, b.0) }),
            // SAFETY: an `Avx` exists only in the AVX2 traversal, which runs only where the CPU has AVX2.
            le => |a: Avx, b: Avx| Avx(unsafe { _mm256_cmp_ps::<_CMP_LE_OQ>(a.0, b.0) }),
            // SAFETY: an `Avx` exists only in the AVX2 traversal, which runs only where the CPU has AVX2.
            lt => |a: Avx, b: Avx| Avx(unsafe { _mm256_cmp_ps::<_CMP_LT_OQ>(a.0, b.0) }),
        }
        #[inline(always)]
        fn abs(self) -> Self {
            // SAFETY: an `Avx` exists only in the AVX2 traversal, which runs only where the CPU has AVX2.
            Avx(unsafe { _mm256_and_ps(self.0, _mm256_castsi256_ps(_mm256_set1_epi32(i32::MAX))) })
        }
        #[inline(always)]
        fn bits(self) -> i32 {
            // SAFETY: an `Avx` exists only in the AVX2 traversal, which runs only where the CPU has AVX2.
            unsafe { _mm256_movemask_ps(self.0) }
        }
    }
}

/// The slab test of a ray against a node's eight boxes: the entry distance
/// into each, and the lanes whose box the ray meets within (0, max_distance).
/// Each axis reads the bound the ray meets first as the near one, which is
/// what the smaller of the two distances would be (the inverse direction is
/// never zero, so the order of the bounds decides the order of the
/// distances), without the minimum and maximum that would find it.
#[inline(always)]
fn boxes<L: Lanes>(ray: &Ray, node: &Node, max_distance: f32) -> ([f32; LANES], i32) {
    let mut enter = L::splat(0.0);
    let mut exit = L::splat(max_distance);
    for axis in 0..3 {
        let origin = L::splat(ray.origin[axis]);
        let inverse = L::splat(ray.inverse_direction[axis]);
        // `& 1` shows the compiler the index in range.
        let near_bound = ray.near_bound[axis] & 1;
        let near = (L::load(&node.bounds[near_bound][axis]) - origin) * inverse;
        let far = (L::load(&node.bounds[near_bound ^ 1][axis]) - origin) * inverse;
        enter = enter.max(near);
        exit = exit.min(far);
    }
    (enter.to_array(), enter.le(exit).bits() & node.used_lanes)
}

/// Möller-Trumbore against a leaf's triangles: distances, barycentrics and
/// the lanes hit within (0, max_distance).
#[inline(always)]
fn triangles<L: Lanes>(ray: &Ray, leaf: &Leaf, max_distance: f32) -> ([f32; LANES], [f32; LANES], [f32; LANES], i32) {
    let [dx, dy, dz] = ray.direction.to_array().map(L::splat);
    let [ox, oy, oz] = ray.origin.to_array().map(L::splat);
    let [e1x, e1y, e1z] = leaf.edge1.each_ref().map(L::load);
    let [e2x, e2y, e2z] = leaf.edge2.each_ref().map(L::load);
    let [v0x, v0y, v0z] = leaf.v0.each_ref().map(L::load);
    let (px, py, pz) = (dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x);
    let determinant = e1x * px + e1y * py + e1z * pz;
    let inverse = L::splat(1.0) / determinant;
    let (sx, sy, sz) = (ox - v0x, oy - v0y, oz - v0z);
    let b1 = (sx * px + sy * py + sz * pz) * inverse;
    let (qx, qy, qz) = (sy * e1z - sz * e1y, sz * e1x - sx * e1z, sx * e1y - sy * e1x);
    let b2 = (dx * qx + dy * qy + dz * qz) * inverse;
    let t = (e2x * qx + e2y * qy + e2z * qz) * inverse;
    let zero = L::splat(0.0);
    let hit = determinant
        .abs()
        .ge(L::splat(f32::MIN_POSITIVE))
        .and(b1.ge(zero))
        .and(b2.ge(zero))
        .and((b1 + b2).le(L::splat(1.0)))
        .and(t.gt(zero))
        .and(t.lt(L::splat(max_distance)));
    (t.to_array(), b1.to_array(), b2.to_array(), hit.bits())
}

/// The order in which a traversal visits the children of a node.
#[derive(Clone, Copy)]
enum Order {
    /// Nearest box first: a closest-hit query's first hits are then near
    /// ones, which cull the farther boxes.
    NearestFirst,
    /// Largest box first: any hit ends an occlusion query, and a ray meets a
    /// larger box's surfaces more often (its chance to meet a box grows with
    /// the box's area). Against nearest first, about 1.6x the occlusion
    /// queries a second on Sponza's scattered rays, with the same answers,
    /// since any hit gives the same one.
    LargestFirst,
}

const STACK_SLOTS: usize = 64;

/// Slots of a traversal stack, left uninitialised: filling them took 17
/// AVX stores a query. They are the caller's local, not a field of
/// [`Stack`]: a stack built with them inside was zeroed whole by a
/// `memset` call.
type StackSlots = MaybeUninit<[(Child, f32); STACK_SLOTS]>;

/// A traversal stack that lives on the machine stack, spilling to the heap
/// only for trees deeper than any real scene's.
struct Stack<'a> {
    fixed: &'a mut StackSlots,
    /// The slots of `fixed` below it are initialised.
    len: usize,
    spilled: Vec<(Child, f32)>,
}

impl<'a> Stack<'a> {
    fn new(fixed: &'a mut StackSlots) -> Self {
        Self { fixed, len: 0, spilled: Vec::new() }
    }

    #[inline(always)]
    fn push(&mut self, child: Child, distance: f32) {
        if self.len < STACK_SLOTS {
            // SAFETY: `len` is in bounds.
            unsafe { self.fixed.as_mut_ptr().cast::<(Child, f32)>().add(self.len).write((child, distance)) };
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
        // SAFETY: `push` wrote every slot below the old `len`.
        Some(unsafe { self.fixed.as_ptr().cast::<(Child, f32)>().add(self.len).read() })
    }
}

impl Bvh {
    /// Builds in parallel on rayon's pool.
    pub fn build(scene: &Scene) -> Self {
        // Loading that many triangles (over 300 GB of them) fails first, so
        // this is a broken invariant, not an input to report.
        assert!(
            scene.triangles.len() < CUT_OUT as usize,
            "{} triangles: the BVH indexes at most 2^31",
            scene.triangles.len()
        );
        let start = Instant::now();
        let triangles: Vec<obvhs::triangle::Triangle> = scene
            .triangles
            .iter()
            .map(|triangle| {
                let [v0, v1, v2] = triangle.positions.map(Vec3A::from);
                obvhs::triangle::Triangle { v0, v1, v2 }
            })
            .collect();
        let params = BvhBuildParams { max_prims_per_leaf: LANES as u32, ..BvhBuildParams::medium_build() };
        // One past the most listed: enough to tell that a scene has more.
        let emissive: Vec<u32> = (0..scene.triangles.len() as u32)
            .filter(|&index| scene.materials[scene.triangles[index as usize].material as usize].is_emissive())
            .take(LISTED_EMITTERS_AT_MOST + 1)
            .collect();
        let emitters = (emissive.len() <= LISTED_EMITTERS_AT_MOST)
            .then(|| emissive.chunks(LANES).map(|chunk| leaf_of(scene, &triangles, chunk)).collect());
        let mut builder = Builder { scene, triangles: &triangles, nodes: Vec::new(), leaves: Vec::new() };
        let root = if triangles.is_empty() {
            EMPTY
        } else {
            let bvh2 = build_bvh2_from_tris(&triangles, params, &mut Duration::default());
            builder.child(&bvh2, 0)
        };
        let Builder { nodes, leaves, .. } = builder;
        prefer_huge_pages(&nodes);
        prefer_huge_pages(&leaves);
        Self { nodes, leaves, emitters, root, has_avx2: cpu_has_avx2(), build_time: start.elapsed() }
    }

    /// The same tree traversed with the portable box test even where the CPU
    /// has AVX2: for comparing the two, which must give the same bits.
    pub fn with_portable_traversal(self) -> Self {
        Self { has_avx2: false, ..self }
    }

    /// The same tree with no list of emitters, so that every ray
    /// [`Bvh::may_meet_emitter`] is asked about takes the closest hit: for
    /// comparing the two, which must give the same frames.
    pub fn without_emitter_list(self) -> Self {
        Self { emitters: None, ..self }
    }

    /// Whether queries take the AVX2 traversal.
    pub fn uses_avx2(&self) -> bool {
        self.has_avx2
    }

    /// The nearest opaque surface in (0, max_distance).
    pub fn closest_hit(&self, scene: &Scene, origin: Vec3, direction: Vec3, max_distance: f32) -> Option<Hit> {
        #[cfg(target_arch = "x86_64")]
        if self.has_avx2 {
            // SAFETY: the CPU was found to have AVX2 when the tree was built.
            return unsafe { self.closest_hit_avx2(scene, origin, direction, max_distance) };
        }
        self.closest_hit_with::<f32x8>(scene, origin, direction, max_distance)
    }

    /// Whether any opaque surface lies in (0, max_distance).
    pub fn occluded(&self, scene: &Scene, origin: Vec3, direction: Vec3, max_distance: f32) -> bool {
        #[cfg(target_arch = "x86_64")]
        if self.has_avx2 {
            // SAFETY: as in `closest_hit`.
            return unsafe { self.occluded_avx2(scene, origin, direction, max_distance) };
        }
        self.occluded_with::<f32x8>(scene, origin, direction, max_distance)
    }

    /// Whether a ray could meet an emissive surface. False only where the
    /// scene's emissive triangles are listed and Möller-Trumbore misses every
    /// one of them: a closest-hit query tests a triangle with the same
    /// arithmetic on the same ray, so it cannot return one either, and
    /// whatever it would return emits nothing. Cut-outs are not tested, so a
    /// transparent point still answers true. True without a test where the
    /// scene has more than [`LISTED_EMITTERS_AT_MOST`] emissive triangles.
    pub fn may_meet_emitter(&self, origin: Vec3, direction: Vec3) -> bool {
        let Some(emitters) = &self.emitters else { return true };
        #[cfg(target_arch = "x86_64")]
        if self.has_avx2 {
            // SAFETY: as in `closest_hit`.
            return unsafe { Self::meets_any_avx2(emitters, origin, direction) };
        }
        Self::meets_any::<f32x8>(emitters, origin, direction)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn meets_any_avx2(leaves: &[Leaf], origin: Vec3, direction: Vec3) -> bool {
        Self::meets_any::<Avx>(leaves, origin, direction)
    }

    #[inline(always)]
    fn meets_any<L: Lanes>(leaves: &[Leaf], origin: Vec3, direction: Vec3) -> bool {
        let ray = Ray::new(origin, direction);
        leaves.iter().any(|leaf| triangles::<L>(&ray, leaf, f32::INFINITY).3 != 0)
    }

    /// The traversal compiled for AVX2, the leaf tests and cut-outs inlined
    /// into it.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn closest_hit_avx2(&self, scene: &Scene, origin: Vec3, direction: Vec3, max_distance: f32) -> Option<Hit> {
        self.closest_hit_with::<Avx>(scene, origin, direction, max_distance)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn occluded_avx2(&self, scene: &Scene, origin: Vec3, direction: Vec3, max_distance: f32) -> bool {
        self.occluded_with::<Avx>(scene, origin, direction, max_distance)
    }

    #[inline(always)]
    fn closest_hit_with<L: Lanes>(
        &self,
        scene: &Scene,
        origin: Vec3,
        direction: Vec3,
        max_distance: f32,
    ) -> Option<Hit> {
        let ray = Ray::new(origin, direction);
        let mut hit = None;
        self.traverse::<L>(&ray, max_distance, Order::NearestFirst, |leaf, closest| {
            let leaf = &self.leaves[leaf];
            let (t, b1, b2, mut mask) = triangles::<L>(&ray, leaf, *closest);
            while mask != 0 {
                let lane = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                let triangle = leaf.triangles[lane];
                let barycentric = Vec2::new(b1[lane], b2[lane]);
                if t[lane] < *closest && self.opaque_at(scene, &ray, triangle, barycentric) {
                    *closest = t[lane];
                    hit = Some(Hit { triangle: triangle & !CUT_OUT, distance: t[lane], barycentric });
                }
            }
            false
        });
        hit
    }

    #[inline(always)]
    fn occluded_with<L: Lanes>(&self, scene: &Scene, origin: Vec3, direction: Vec3, max_distance: f32) -> bool {
        let ray = Ray::new(origin, direction);
        let mut occluded = false;
        self.traverse::<L>(&ray, max_distance, Order::LargestFirst, |leaf, max_distance| {
            let leaf = &self.leaves[leaf];
            let (_, b1, b2, mut mask) = triangles::<L>(&ray, leaf, *max_distance);
            while mask != 0 {
                let lane = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                if self.opaque_at(scene, &ray, leaf.triangles[lane], Vec2::new(b1[lane], b2[lane])) {
                    occluded = true;
                    return true;
                }
            }
            false
        });
        occluded
    }

    /// Calls `visit(leaf, max_distance)` for every leaf whose box the ray
    /// enters before `max_distance`, in `order`; `visit` may shorten
    /// `max_distance` (a closer hit) and returns true to stop.
    #[inline(always)]
    fn traverse<L: Lanes>(
        &self,
        ray: &Ray,
        max_distance: f32,
        order: Order,
        mut visit: impl FnMut(usize, &mut f32) -> bool,
    ) {
        let mut max_distance = max_distance;
        let mut slots = StackSlots::uninit();
        let mut stack = Stack::new(&mut slots);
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
                let (enter, mask) = boxes::<L>(ray, node, max_distance);
                if mask != 0 {
                    current = match order {
                        Order::NearestFirst => self.descend_nearest_first(&mut stack, node, enter, mask),
                        Order::LargestFirst => self.descend_largest_first(&mut stack, node, enter, mask),
                    };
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

    /// The largest of a node's hit children, to visit next; the others are
    /// pushed so that they pop largest first, and their loads started.
    #[inline(always)]
    fn descend_largest_first(&self, stack: &mut Stack<'_>, node: &Node, distances: [f32; LANES], mask: i32) -> Child {
        if mask & (mask - 1) == 0 {
            return node.children[mask.trailing_zeros() as usize];
        }
        // The hit lanes as a mask of their places in `largest_first`.
        let mut ranks = 0u32;
        let mut lanes = mask;
        while lanes != 0 {
            ranks |= 1 << node.area_rank[lanes.trailing_zeros() as usize];
            lanes &= lanes - 1;
        }
        let first = node.largest_first[ranks.trailing_zeros() as usize] as usize;
        ranks &= ranks - 1;
        while ranks != 0 {
            let rank = (u32::BITS - 1 - ranks.leading_zeros()) as usize;
            ranks &= !(1 << rank);
            let lane = node.largest_first[rank] as usize;
            self.prefetch(node.children[lane]);
            stack.push(node.children[lane], distances[lane]);
        }
        node.children[first]
    }

    /// The nearest of a node's hit children, to visit next; the others are
    /// pushed farthest first, and their loads started.
    #[inline(always)]
    fn descend_nearest_first(
        &self,
        stack: &mut Stack<'_>,
        node: &Node,
        distances: [f32; LANES],
        mut mask: i32,
    ) -> Child {
        if mask & (mask - 1) == 0 {
            return node.children[mask.trailing_zeros() as usize];
        }
        let mut hits = [(EMPTY, 0.0f32); LANES];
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
        if child & LEAF == 0 {
            prefetch_lines(&self.nodes[child as usize]);
        } else {
            prefetch_lines(&self.leaves[(child & !LEAF) as usize]);
        }
    }

    /// The cut-out test for masked materials; other surfaces are opaque.
    #[inline(always)]
    fn opaque_at(&self, scene: &Scene, ray: &Ray, leaf_triangle: LeafTriangle, barycentric: Vec2) -> bool {
        leaf_triangle & CUT_OUT == 0 || Self::cut_out_is_opaque(scene, ray, leaf_triangle & !CUT_OUT, barycentric)
    }

    /// Kept out of line: inlined, the compiler hoisted the ray's part of the
    /// stochastic threshold's hash (a dozen 64-bit multiplies) out of the
    /// traversal loop, so that every ray paid for it, cut-outs met or not:
    /// 15% of the Cornell box's closest hits.
    #[cold]
    #[inline(never)]
    fn cut_out_is_opaque(scene: &Scene, ray: &Ray, triangle_index: u32, barycentric: Vec2) -> bool {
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

fn cpu_has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx2");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Collapses obvhs's binary tree into 8-wide nodes and leaves of up to eight
/// triangles.
struct Builder<'a> {
    scene: &'a Scene,
    triangles: &'a [obvhs::triangle::Triangle],
    nodes: Vec<Node>,
    leaves: Vec<Leaf>,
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
        while children.len() < LANES {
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
            bounds: [[[0.0; LANES]; 3]; 2],
            children: [EMPTY; LANES],
            used_lanes: 0,
            largest_first: [0; LANES],
            area_rank: [0; LANES],
        });
        let mut bounds = [[[f32::INFINITY; LANES]; 3]; 2];
        let mut references = [EMPTY; LANES];
        let mut largest_first: [u8; LANES] = std::array::from_fn(|lane| lane as u8);
        let area = |lane: u8| bvh2.nodes[children[lane as usize]].aabb.half_area();
        largest_first[..children.len()].sort_by(|&a, &b| area(b).total_cmp(&area(a)));
        let mut area_rank = [0; LANES];
        for (rank, &lane) in largest_first.iter().enumerate() {
            area_rank[lane as usize] = rank as u8;
        }
        // Built largest first, so that the subtree an occlusion query
        // visits first lies next in memory.
        for lane in largest_first[..children.len()].iter().map(|&lane| usize::from(lane)) {
            let c = children[lane];
            let aabb = bvh2.nodes[c].aabb;
            for (side, corner) in [aabb.min, aabb.max].into_iter().enumerate() {
                for (axis, value) in corner.to_array().into_iter().enumerate() {
                    bounds[side][axis][lane] = value;
                }
            }
            references[lane] = self.child(bvh2, c);
        }
        self.nodes[slot] =
            Node { bounds, children: references, used_lanes: (1 << children.len()) - 1, largest_first, area_rank };
        slot as Child
    }

    fn leaf(&mut self, primitives: &[u32]) -> Child {
        self.leaves.push(leaf_of(self.scene, self.triangles, primitives));
        LEAF | (self.leaves.len() - 1) as Child
    }
}

/// The leaf of up to eight of `triangles`, the scene's triangles as obvhs
/// reads them.
fn leaf_of(scene: &Scene, triangles: &[obvhs::triangle::Triangle], primitives: &[u32]) -> Leaf {
    // obvhs's collapse honours max_prims_per_leaf; a larger leaf would
    // lose triangles here, so it is a broken invariant, not a case.
    assert!(primitives.len() <= LANES, "a leaf of {} triangles, above {LANES}", primitives.len());
    let mut lanes = [[[0.0f32; LANES]; 3]; 3];
    let mut references: [LeafTriangle; LANES] = [!CUT_OUT; LANES];
    for (lane, &primitive) in primitives.iter().enumerate() {
        let t = triangles[primitive as usize];
        let corners = [t.v0, t.v1 - t.v0, t.v2 - t.v0];
        for (part, corner) in corners.iter().enumerate() {
            for axis in 0..3 {
                lanes[part][axis][lane] = corner[axis];
            }
        }
        let triangle = &scene.triangles[primitive as usize];
        let cut_out = scene.materials[triangle.material as usize].is_cut_out();
        references[lane] = if cut_out { primitive | CUT_OUT } else { primitive };
    }
    let [v0, edge1, edge2] = lanes;
    Leaf { v0, edge1, edge2, triangles: references }
}

/// Attribute at barycentric (b1, b2) of the second and third vertex.
pub fn interpolate<T>(values: [T; 3], barycentric: Vec2) -> T
where
    T: std::ops::Mul<f32, Output = T> + std::ops::Add<Output = T> + Copy,
{
    values[0] * (1.0 - barycentric.x - barycentric.y) + values[1] * barycentric.x + values[2] * barycentric.y
}
