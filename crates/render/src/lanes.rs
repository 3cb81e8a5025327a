//! Paths side by side on SIMD lanes, for the integrator's and the BSDF's
//! lockstep stages: a [`Floats`] is N f32 values in SIMD registers, one a
//! lane, and a [`Vec3s`] N 3-vectors. Every operation is one SIMD
//! instruction (or one a register) doing its one-path counterpart (glam's
//! or the standard library's) on every lane, with no fused multiply-adds,
//! so each lane gets that counterpart's bits on every instruction set.
//! Each [`Lockstep`] has its own `Floats`: `wide`'s 8 lanes on the
//! instruction set the binary was built for, AVX2's 8 and AVX-512's 16 for
//! any x86-64 build, used only inside functions built for those
//! instructions, on a processor found to have them.

use std::ops::{Add, BitAnd, BitOr, Div, Mul, Neg, Not, Sub};

use glam::Vec3;

#[cfg(target_arch = "x86_64")]
pub(crate) mod avx2;
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512;
mod portable;

pub(crate) use portable::{Pair, Wide8};

/// How the integrator traces its paths side by side: how many at once, and
/// the instruction set their arithmetic runs on. Every choice gives every
/// sample the bits of the one-path estimator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Lockstep {
    /// 8 lanes on the instruction set the binary was built for (SSE2 on a
    /// plain x86-64 build, NEON on aarch64).
    Baseline8,
    /// 8 lanes on AVX2 (x86-64-v3).
    Avx2x8,
    /// 16 lanes on AVX2: two registers a value (for testing the 16-lane
    /// path's bits on a machine without AVX-512).
    Avx2x16,
    /// 16 lanes on AVX-512 (x86-64-v4: F, BW, DQ and VL), one register a value.
    Avx512x16,
}

impl Lockstep {
    pub const ALL: [Lockstep; 4] = [Lockstep::Baseline8, Lockstep::Avx2x8, Lockstep::Avx2x16, Lockstep::Avx512x16];

    /// What a renderer takes unless told otherwise: the widest registers
    /// the processor has, 16 lanes on AVX-512, else 8 on AVX2, else 8 on
    /// the baseline.
    pub fn preferred() -> Self {
        [Lockstep::Avx512x16, Lockstep::Avx2x8]
            .into_iter()
            .find(|lockstep| lockstep.is_supported())
            .unwrap_or(Lockstep::Baseline8)
    }

    /// Its variant's name in lower case (`avx2x8`), as command lines take it.
    pub fn name(self) -> String {
        format!("{self:?}").to_ascii_lowercase()
    }

    /// The lockstep [`Self::name`] names, in any case.
    pub fn from_name(name: &str) -> Option<Lockstep> {
        Self::ALL.into_iter().find(|lockstep| lockstep.name().eq_ignore_ascii_case(name))
    }

    /// Every lockstep this processor runs, in [`Self::ALL`]'s order.
    pub fn supported() -> Vec<Lockstep> {
        Self::ALL.into_iter().filter(|lockstep| lockstep.is_supported()).collect()
    }

    /// Whether this processor has the instructions it needs.
    pub fn is_supported(self) -> bool {
        match self {
            Lockstep::Baseline8 => true,
            #[cfg(target_arch = "x86_64")]
            Lockstep::Avx2x8 | Lockstep::Avx2x16 => has_avx2(),
            #[cfg(target_arch = "x86_64")]
            Lockstep::Avx512x16 => has_avx512(),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// Paths traced at once.
    pub fn lanes(self) -> usize {
        match self {
            Lockstep::Baseline8 | Lockstep::Avx2x8 => 8,
            Lockstep::Avx2x16 | Lockstep::Avx512x16 => 16,
        }
    }

    /// The instruction set, as `make bench` and `sppkit render` name it.
    pub fn instruction_set(self) -> &'static str {
        match self {
            Lockstep::Baseline8 => "baseline",
            Lockstep::Avx2x8 | Lockstep::Avx2x16 => "AVX2",
            Lockstep::Avx512x16 => "AVX-512",
        }
    }
}

impl std::fmt::Display for Lockstep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}, {} lanes", self.instruction_set(), self.lanes())
    }
}

/// The x86-64-v3 features the AVX2 lockstep is built with.
#[cfg(target_arch = "x86_64")]
pub(crate) fn has_avx2() -> bool {
    use std::arch::is_x86_feature_detected as has;
    has!("avx2") && has!("fma") && has!("bmi1") && has!("bmi2") && has!("lzcnt") && has!("popcnt")
}

/// The x86-64-v4 features the AVX-512 lockstep is built with.
#[cfg(target_arch = "x86_64")]
pub(crate) fn has_avx512() -> bool {
    use std::arch::is_x86_feature_detected as has;
    has_avx2() && has!("avx512f") && has!("avx512bw") && has!("avx512dq") && has!("avx512vl")
}

/// `value` of each lane, in lane order: a loop, which inlines where
/// `std::array::from_fn` (its drop guard) did not.
#[inline(always)]
pub(crate) fn each_lane<T: Copy, const N: usize>(mut value: impl FnMut(usize) -> T) -> [T; N] {
    let mut values = [value(0); N];
    for (lane, slot) in values.iter_mut().enumerate().skip(1) {
        *slot = value(lane);
    }
    values
}

/// The set bits of lanes where `condition` holds.
#[inline(always)]
pub(crate) fn lanes_where<const N: usize>(condition: impl Fn(usize) -> bool) -> u32 {
    (0..N).filter(|&lane| condition(lane)).fold(0, |bits, lane| bits | 1 << lane)
}

/// N f32 values, one a lane, in SIMD registers. Each operation does the
/// scalar one on every lane with its bits: `max` and `min` are `f32::max`
/// and `f32::min` (the other value where one is NaN), negation flips the
/// sign bit.
pub(crate) trait Floats<const N: usize>:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Mul<f32, Output = Self>
    + Neg<Output = Self>
{
    /// A condition of each lane, as this instruction set's comparisons give it.
    type Mask: Mask<Self, N>;
    const ZERO: Self;
    const ONE: Self;

    fn splat(value: f32) -> Self;
    fn from_array(values: [f32; N]) -> Self;
    fn to_array(self) -> [f32; N];
    fn sqrt(self) -> Self;
    fn abs(self) -> Self;
    fn max(self, other: Self) -> Self;
    fn min(self, other: Self) -> Self;
    fn copysign(self, sign: Self) -> Self;
    fn is_finite(self) -> Self::Mask;
    fn cmp_eq(self, other: Self) -> Self::Mask;
    fn cmp_gt(self, other: Self) -> Self::Mask;
    fn cmp_lt(self, other: Self) -> Self::Mask;
    fn cmp_le(self, other: Self) -> Self::Mask;

    /// Each lane's `value`.
    #[inline(always)]
    fn gather(value: impl FnMut(usize) -> f32) -> Self {
        Self::from_array(each_lane(value))
    }

    #[inline(always)]
    fn lane(&self, lane: usize) -> f32 {
        self.to_array()[lane]
    }

    #[inline(always)]
    fn set_lane(&mut self, lane: usize, value: f32) {
        let mut values = self.to_array();
        values[lane] = value;
        *self = Self::from_array(values);
    }
}

/// A condition of each of N lanes of `F`.
pub(crate) trait Mask<F, const N: usize>:
    Copy + BitAnd<Output = Self> + BitOr<Output = Self> + Not<Output = Self>
{
    /// The mask whose lanes are set where bit i of `lanes` is.
    fn from_bits(lanes: u32) -> Self;
    /// Bit i set where lane i is.
    fn bits(self) -> u32;
    /// `when_set` in the set lanes, `otherwise` elsewhere.
    fn blend(self, when_set: F, otherwise: F) -> F;
}

/// [`crate::sampling::luminance`], lane by lane.
#[inline(always)]
pub(crate) fn luminance_lanes<F: Floats<N>, const N: usize>(rgb: Vec3s<F, N>) -> F {
    rgb.dot(Vec3s::splat(Vec3::new(0.2126, 0.7152, 0.0722)))
}

/// [`crate::sampling::sample_cosine_hemisphere`] about each lane's `normal`,
/// whose [`basis_lanes`] is `basis`, for `u0` and the sine and cosine of
/// `TAU * u1` ([`crate::sincos::sin_cos_lanes`]).
#[inline(always)]
pub(crate) fn cosine_hemisphere_direction<F: Floats<N>, const N: usize>(
    normal: Vec3s<F, N>,
    (t, b): (Vec3s<F, N>, Vec3s<F, N>),
    u0: F,
    (sin, cos): (F, F),
) -> Vec3s<F, N> {
    let radius = u0.sqrt();
    let z = (F::ONE - u0).max(F::ZERO).sqrt();
    (t * (radius * cos) + b * (radius * sin) + normal * z).normalize()
}

/// [`crate::sampling::basis`], lane by lane.
#[inline(always)]
pub(crate) fn basis_lanes<F: Floats<N>, const N: usize>(n: Vec3s<F, N>) -> (Vec3s<F, N>, Vec3s<F, N>) {
    let one = F::ONE;
    let sign = one.copysign(n.z);
    let a = F::splat(-1.0) / (sign + n.z);
    let b = n.x * n.y * a;
    (
        Vec3s { x: one + sign * n.x * n.x * a, y: sign * b, z: -sign * n.x },
        Vec3s { x: b, y: sign + n.y * n.y * a, z: -n.y },
    )
}

/// N 3-vectors, one a lane, each coordinate in its own [`Floats`].
#[derive(Clone, Copy, Debug)]
pub(crate) struct Vec3s<F, const N: usize> {
    pub(crate) x: F,
    pub(crate) y: F,
    pub(crate) z: F,
}

impl<F: Floats<N>, const N: usize> Vec3s<F, N> {
    #[inline(always)]
    pub(crate) fn gather(value: impl FnMut(usize) -> Vec3) -> Self {
        let values: [Vec3; N] = each_lane(value);
        Self {
            x: F::from_array(values.map(|v| v.x)),
            y: F::from_array(values.map(|v| v.y)),
            z: F::from_array(values.map(|v| v.z)),
        }
    }

    #[inline(always)]
    pub(crate) fn splat(value: Vec3) -> Self {
        Self { x: F::splat(value.x), y: F::splat(value.y), z: F::splat(value.z) }
    }

    #[inline(always)]
    pub(crate) fn lane(&self, lane: usize) -> Vec3 {
        Vec3::new(self.x.lane(lane), self.y.lane(lane), self.z.lane(lane))
    }

    #[inline(always)]
    pub(crate) fn set_lane(&mut self, lane: usize, value: Vec3) {
        self.x.set_lane(lane, value.x);
        self.y.set_lane(lane, value.y);
        self.z.set_lane(lane, value.z);
    }

    /// The same value in all three coordinates of each lane.
    #[inline(always)]
    pub(crate) fn splat_lanes(value: F) -> Self {
        Self { x: value, y: value, z: value }
    }

    /// `other` in the lanes whose bit is set in `lanes`, `self` elsewhere.
    #[inline(always)]
    pub(crate) fn select(self, lanes: u32, other: Self) -> Self {
        self.select_mask(F::Mask::from_bits(lanes), other)
    }

    /// `other` in the lanes set in `mask`, `self` elsewhere.
    #[inline(always)]
    pub(crate) fn select_mask(self, mask: F::Mask, other: Self) -> Self {
        Self { x: mask.blend(other.x, self.x), y: mask.blend(other.y, self.y), z: mask.blend(other.z, self.z) }
    }

    /// glam's `Vec3::max`, coordinate by coordinate.
    #[inline(always)]
    pub(crate) fn max(self, other: Self) -> Self {
        Self { x: self.x.max(other.x), y: self.y.max(other.y), z: self.z.max(other.z) }
    }

    /// The bits of the lanes whose three coordinates are all zero.
    #[inline(always)]
    pub(crate) fn all_zero(self) -> u32 {
        let zero = F::ZERO;
        (self.x.cmp_eq(zero) & self.y.cmp_eq(zero) & self.z.cmp_eq(zero)).bits()
    }

    /// glam's `Vec3::cross`.
    #[inline(always)]
    pub(crate) fn cross(self, other: Self) -> Self {
        Self {
            x: self.y * other.z - other.y * self.z,
            y: self.z * other.x - other.z * self.x,
            z: self.x * other.y - other.x * self.y,
        }
    }

    /// glam's `Vec3::dot`: the products summed in the same order.
    #[inline(always)]
    pub(crate) fn dot(self, other: Self) -> F {
        self.x * other.x + self.y * other.y + self.z * other.z
    }

    #[inline(always)]
    pub(crate) fn length(self) -> F {
        self.dot(self).sqrt()
    }

    /// glam's `Vec3::normalize`: times the reciprocal of the length.
    #[inline(always)]
    pub(crate) fn normalize(self) -> Self {
        self * (F::ONE / self.length())
    }

    /// glam's `Vec3::normalize_or_zero`.
    #[inline(always)]
    pub(crate) fn normalize_or_zero(self) -> Self {
        self.normalize_or(Self::splat(Vec3::ZERO))
    }

    /// glam's `Vec3::normalize_or`: `fallback` where the reciprocal of the
    /// length is not finite and positive.
    #[inline(always)]
    pub(crate) fn normalize_or(self, fallback: Self) -> Self {
        let reciprocal = F::ONE / self.length();
        let usable = reciprocal.is_finite() & reciprocal.cmp_gt(F::ZERO);
        fallback.select_mask(usable, self * reciprocal)
    }
}

impl<F: Floats<N>, const N: usize> Neg for Vec3s<F, N> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        Self { x: -self.x, y: -self.y, z: -self.z }
    }
}

macro_rules! vector_arithmetic {
    ($($trait:ident $method:ident $op:tt),*) => {$(
        impl<F: Floats<N>, const N: usize> $trait for Vec3s<F, N> {
            type Output = Self;
            #[inline(always)]
            fn $method(self, other: Self) -> Self {
                Self { x: self.x $op other.x, y: self.y $op other.y, z: self.z $op other.z }
            }
        }
    )*};
}

vector_arithmetic!(Add add +, Sub sub -, Mul mul *, Div div /);

/// Each coordinate scaled by its lane's value.
macro_rules! vector_scaling {
    ($($trait:ident $method:ident $op:tt),*) => {$(
        impl<F: Floats<N>, const N: usize> $trait<F> for Vec3s<F, N> {
            type Output = Self;
            #[inline(always)]
            fn $method(self, scale: F) -> Self {
                Self { x: self.x $op scale, y: self.y $op scale, z: self.z $op scale }
            }
        }
    )*};
}

vector_scaling!(Mul mul *, Div div /);
