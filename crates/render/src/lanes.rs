//! Eight values at a time on SIMD lanes (`wide::f32x8`: AVX where the
//! binary is built for it, two SSE or NEON halves elsewhere), for the 8-wide
//! stages of the integrator and the BSDF. Every operation here does what its
//! one-path counterpart in glam or the standard library does, in the same
//! order and with no fused multiply-adds, so that each lane gets that
//! counterpart's bits.

use std::ops::{Add, Mul, Sub};

use glam::Vec3;
use wide::{CmpEq, CmpGt, f32x8};

/// Paths traced side by side.
pub const LANES: usize = 8;

/// `value` of each lane, in lane order: a loop, which inlines where
/// `std::array::from_fn` (its drop guard) did not.
#[inline(always)]
pub(crate) fn each_lane<T: Copy>(mut value: impl FnMut(usize) -> T) -> [T; LANES] {
    let mut values = [value(0); LANES];
    for (lane, slot) in values.iter_mut().enumerate().skip(1) {
        *slot = value(lane);
    }
    values
}

/// Each lane's `value`.
#[inline(always)]
pub(crate) fn gather(value: impl FnMut(usize) -> f32) -> f32x8 {
    f32x8::from(each_lane(value))
}

/// The set bits of lanes where `condition` holds.
#[inline(always)]
pub(crate) fn lanes_where(condition: impl Fn(usize) -> bool) -> u32 {
    (0..LANES).filter(|&lane| condition(lane)).fold(0, |bits, lane| bits | 1 << lane)
}
/// [`crate::sampling::luminance`], 8-wide.
#[inline(always)]
pub(crate) fn luminance_lanes(rgb: Vec3x8) -> f32x8 {
    rgb.dot(Vec3x8::splat(Vec3::new(0.2126, 0.7152, 0.0722)))
}

/// [`crate::sampling::sample_cosine_hemisphere`] about each lane's `normal`,
/// whose [`basis_lanes`] is `basis`, for `u0` and the sine and cosine of
/// `TAU * u1` ([`crate::sincos::sin_cos_lanes`]).
#[inline(always)]
pub(crate) fn cosine_hemisphere_direction(
    normal: Vec3x8,
    (t, b): (Vec3x8, Vec3x8),
    u0: f32x8,
    (sin, cos): (f32x8, f32x8),
) -> Vec3x8 {
    let radius = u0.sqrt();
    let z = (f32x8::ONE - u0).max(f32x8::ZERO).sqrt();
    (t * (radius * cos) + b * (radius * sin) + normal * z).normalize()
}

/// [`crate::sampling::basis`], 8-wide.
#[inline(always)]
pub(crate) fn basis_lanes(n: Vec3x8) -> (Vec3x8, Vec3x8) {
    let one = f32x8::ONE;
    let sign = one.copysign(n.z);
    let a = f32x8::splat(-1.0) / (sign + n.z);
    let b = n.x * n.y * a;
    (
        Vec3x8 { x: one + sign * n.x * n.x * a, y: sign * b, z: negate(sign) * n.x },
        Vec3x8 { x: b, y: sign + n.y * n.y * a, z: negate(n.y) },
    )
}

/// `-value`: flips the sign bit, as scalar negation does (0 - value would
/// give +0 for +0).
#[inline(always)]
pub(crate) fn negate(value: f32x8) -> f32x8 {
    value ^ f32x8::splat(-0.0)
}

/// Eight 3-vectors, one a lane, each coordinate in a SIMD register.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Vec3x8 {
    pub(crate) x: f32x8,
    pub(crate) y: f32x8,
    pub(crate) z: f32x8,
}

impl Vec3x8 {
    #[inline(always)]
    pub(crate) fn gather(value: impl FnMut(usize) -> Vec3) -> Self {
        let values: [Vec3; LANES] = each_lane(value);
        Self {
            x: f32x8::from(values.map(|v| v.x)),
            y: f32x8::from(values.map(|v| v.y)),
            z: f32x8::from(values.map(|v| v.z)),
        }
    }

    #[inline(always)]
    pub(crate) fn splat(value: Vec3) -> Self {
        Self { x: f32x8::splat(value.x), y: f32x8::splat(value.y), z: f32x8::splat(value.z) }
    }

    #[inline(always)]
    pub(crate) fn lane(&self, lane: usize) -> Vec3 {
        Vec3::new(self.x.lane(lane), self.y.lane(lane), self.z.lane(lane))
    }

    #[inline(always)]
    pub(crate) fn set_lane(&mut self, lane: usize, value: Vec3) {
        self.x.as_array_mut()[lane] = value.x;
        self.y.as_array_mut()[lane] = value.y;
        self.z.as_array_mut()[lane] = value.z;
    }

    /// The same value in all three coordinates of each lane.
    #[inline(always)]
    pub(crate) fn splat_lanes(value: f32x8) -> Self {
        Self { x: value, y: value, z: value }
    }

    /// The mask whose lanes are set where bit i of `lanes` is.
    #[inline(always)]
    pub(crate) fn lane_mask(lanes: u32) -> f32x8 {
        f32x8::from(each_lane(|lane| if lanes & 1 << lane != 0 { f32::from_bits(u32::MAX) } else { 0.0 }))
    }

    /// `other` in the lanes whose bit is set in `lanes`, `self` elsewhere.
    #[inline(always)]
    pub(crate) fn select(self, lanes: u32, other: Self) -> Self {
        self.select_mask(Self::lane_mask(lanes), other)
    }

    /// `other` in the lanes set in `mask`, `self` elsewhere.
    #[inline(always)]
    pub(crate) fn select_mask(self, mask: f32x8, other: Self) -> Self {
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
        let zero = f32x8::ZERO;
        (self.x.cmp_eq(zero) & self.y.cmp_eq(zero) & self.z.cmp_eq(zero)).move_mask() as u32
    }

    #[inline(always)]
    pub(crate) fn negate(self) -> Self {
        Self { x: negate(self.x), y: negate(self.y), z: negate(self.z) }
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
    pub(crate) fn dot(self, other: Self) -> f32x8 {
        self.x * other.x + self.y * other.y + self.z * other.z
    }

    #[inline(always)]
    pub(crate) fn length(self) -> f32x8 {
        self.dot(self).sqrt()
    }

    /// glam's `Vec3::normalize`: times the reciprocal of the length.
    #[inline(always)]
    pub(crate) fn normalize(self) -> Self {
        self * (f32x8::ONE / self.length())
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
        let reciprocal = f32x8::ONE / self.length();
        let usable = reciprocal.is_finite() & reciprocal.cmp_gt(f32x8::ZERO);
        let normalized = self * reciprocal;
        Self {
            x: usable.blend(normalized.x, fallback.x),
            y: usable.blend(normalized.y, fallback.y),
            z: usable.blend(normalized.z, fallback.z),
        }
    }
}

impl Add for Vec3x8 {
    type Output = Self;
    #[inline(always)]
    fn add(self, other: Self) -> Self {
        Self { x: self.x + other.x, y: self.y + other.y, z: self.z + other.z }
    }
}

impl Sub for Vec3x8 {
    type Output = Self;
    #[inline(always)]
    fn sub(self, other: Self) -> Self {
        Self { x: self.x - other.x, y: self.y - other.y, z: self.z - other.z }
    }
}

impl Mul for Vec3x8 {
    type Output = Self;
    #[inline(always)]
    fn mul(self, other: Self) -> Self {
        Self { x: self.x * other.x, y: self.y * other.y, z: self.z * other.z }
    }
}

impl Mul<f32x8> for Vec3x8 {
    type Output = Self;
    #[inline(always)]
    fn mul(self, scale: f32x8) -> Self {
        Self { x: self.x * scale, y: self.y * scale, z: self.z * scale }
    }
}

impl std::ops::Div for Vec3x8 {
    type Output = Self;
    #[inline(always)]
    fn div(self, divisor: Self) -> Self {
        Self { x: self.x / divisor.x, y: self.y / divisor.y, z: self.z / divisor.z }
    }
}

impl std::ops::Div<f32x8> for Vec3x8 {
    type Output = Self;
    #[inline(always)]
    fn div(self, divisor: f32x8) -> Self {
        Self { x: self.x / divisor, y: self.y / divisor, z: self.z / divisor }
    }
}

/// One lane of an `f32x8`.
pub(crate) trait Lane {
    fn lane(&self, lane: usize) -> f32;
}

impl Lane for f32x8 {
    #[inline(always)]
    fn lane(&self, lane: usize) -> f32 {
        self.as_array_ref()[lane]
    }
}
