//! SIMD lane width and 3-vectors of lanes.
//!
//! The lane count follows the enabled target features (`.cargo/config.toml` builds for the
//! native CPU): 16 lanes where AVX-512F is on, 8 otherwise. Without AVX a `f32x8` is two SSE
//! halves, which is still correct, only slower.

use std::ops::{Add, Mul, Neg, Sub};

#[cfg(target_feature = "avx512f")]
mod width {
    /// One SIMD register of `f32` lanes.
    pub type F32s = wide::f32x16;
    /// One SIMD register of `i32` lanes, as many as [`F32s`].
    pub type I32s = wide::i32x16;
    /// Number of lanes in [`F32s`].
    pub const LANES: usize = 16;
}
#[cfg(not(target_feature = "avx512f"))]
mod width {
    /// One SIMD register of `f32` lanes.
    pub type F32s = wide::f32x8;
    /// One SIMD register of `i32` lanes, as many as [`F32s`].
    pub type I32s = wide::i32x8;
    /// Number of lanes in [`F32s`].
    pub const LANES: usize = 8;
}
pub use width::{F32s, I32s, LANES};

/// A lane mask: all bits set in a lane that is true (the result of a `simd_*` comparison).
pub type Mask = F32s;

/// Bit set of the true lanes of a mask (bit i = lane i).
#[inline(always)]
pub fn bits(m: Mask) -> u32 {
    m.to_bitmask()
}

/// `1 << i` in lane `i`.
const LANE_BITS: [i32; LANES] = {
    let mut a = [0i32; LANES];
    let mut i = 0;
    while i < LANES {
        a[i] = 1 << i;
        i += 1;
    }
    a
};

/// The mask whose lane i is true when bit i of `b` is set (the inverse of [`bits`]): one
/// AND and one compare.
#[inline(always)]
pub fn mask_from_bits(b: u32) -> Mask {
    let lane = I32s::new(LANE_BITS);
    let m = (I32s::splat(b as i32) & lane).simd_eq(lane);
    wide::bytemuck::cast(m)
}

/// The lanes whose bit is set in `m`, lowest first.
#[inline(always)]
pub fn set_lanes(m: u32) -> SetLanes {
    SetLanes(m)
}

/// Iterator of [`set_lanes`]; its exact length lets `Vec::extend` reserve once.
#[derive(Clone, Copy, Debug)]
pub struct SetLanes(u32);

impl Iterator for SetLanes {
    type Item = usize;
    #[inline(always)]
    fn next(&mut self) -> Option<usize> {
        if self.0 == 0 {
            return None;
        }
        let j = self.0.trailing_zeros() as usize;
        self.0 &= self.0 - 1;
        Some(j)
    }
    #[inline(always)]
    fn size_hint(&self) -> (usize, Option<usize>) {
        let n = self.0.count_ones() as usize;
        (n, Some(n))
    }
}

impl ExactSizeIterator for SetLanes {}

/// For each mask of 8 lanes, the lanes that hold its set bits, lowest first, then zeros: the
/// index vector with which one `vpermps` packs a register's chosen lanes to its front
/// (AVX2 has no compress instruction). 2 KB, so the masks in use stay in L1.
#[cfg(all(target_feature = "avx2", not(target_feature = "avx512f")))]
static LEFT_PACK: [[u8; 8]; 256] = {
    let mut t = [[0u8; 8]; 256];
    let mut m = 0;
    while m < 256 {
        let (mut j, mut k) = (0, 0);
        while j < 8 {
            if m >> j & 1 == 1 {
                t[m][k] = j as u8;
                k += 1;
            }
            j += 1;
        }
        m += 1;
    }
    t
};

/// [`LEFT_PACK`]'s entry for `m` (bits above the eighth are ignored) as eight `i32` lane
/// indices.
#[cfg(all(target_feature = "avx2", not(target_feature = "avx512f")))]
#[inline(always)]
fn left_pack(m: u32) -> std::arch::x86_64::__m256i {
    use std::arch::x86_64::{_mm256_cvtepu8_epi32, _mm_loadl_epi64};
    let entry = &LEFT_PACK[m as usize & 0xFF];
    // SAFETY: AVX2 is enabled at compile time (this function's cfg); the 8-byte load reads
    // exactly the eight bytes of `entry`.
    unsafe { _mm256_cvtepu8_epi32(_mm_loadl_epi64(entry.as_ptr().cast())) }
}

/// Appends to `col` the lanes of `v` whose bit is set in `m`, lowest first. With AVX-512 a
/// register compress and one full-width store into reserved room (the store to memory of
/// `vcompressps` is microcoded on Zen 4 in the published instruction tables); with AVX2
/// the same through a `LEFT_PACK` permutation; otherwise lane by lane.
#[inline(always)]
pub fn append_lanes(col: &mut Vec<f32>, v: F32s, m: u32) {
    #[cfg(target_feature = "avx512f")]
    {
        use std::arch::x86_64::{_mm512_maskz_compress_ps, _mm512_storeu_ps};
        col.reserve(LANES);
        let len = col.len();
        // SAFETY: AVX-512F is enabled at compile time (this branch's cfg). `reserve` left
        // room for LANES more floats after `len`, so the unaligned 16-float store stays in
        // the allocation; its first `m.count_ones()` floats are the compressed lanes, which
        // initialise exactly the elements `set_len` then admits.
        unsafe {
            let packed = _mm512_maskz_compress_ps(m as u16, v.into());
            _mm512_storeu_ps(col.as_mut_ptr().add(len), packed);
            col.set_len(len + m.count_ones() as usize);
        }
    }
    #[cfg(all(target_feature = "avx2", not(target_feature = "avx512f")))]
    {
        use std::arch::x86_64::{_mm256_loadu_ps, _mm256_permutevar8x32_ps, _mm256_storeu_ps};
        col.reserve(LANES);
        let len = col.len();
        // SAFETY: AVX2 is enabled at compile time (this branch's cfg). The load reads the 8
        // floats of `v`; `reserve` left room for LANES more floats after `len`, so the
        // unaligned 8-float store stays in the allocation; its first `m.count_ones()`
        // floats are the packed lanes, which initialise exactly the elements `set_len`
        // then admits.
        unsafe {
            let x = _mm256_loadu_ps(v.as_array().as_ptr());
            let packed = _mm256_permutevar8x32_ps(x, left_pack(m));
            _mm256_storeu_ps(col.as_mut_ptr().add(len), packed);
            col.set_len(len + m.count_ones() as usize);
        }
    }
    #[cfg(not(target_feature = "avx2"))]
    col.extend(set_lanes(m).map(|j| v.as_array()[j]));
}

/// [`append_lanes`] for a block of `u32`s.
#[inline(always)]
pub fn append_lanes_u32(col: &mut Vec<u32>, v: &[u32; LANES], m: u32) {
    #[cfg(target_feature = "avx512f")]
    {
        use std::arch::x86_64::{
            _mm512_loadu_si512, _mm512_maskz_compress_epi32, _mm512_storeu_si512,
        };
        col.reserve(LANES);
        let len = col.len();
        // SAFETY: as in `append_lanes`: AVX-512F is enabled at compile time, the load reads
        // the 16 u32 of `v`, and the full-width store lands in the room `reserve` left,
        // initialising the `m.count_ones()` elements `set_len` admits.
        unsafe {
            let x = _mm512_loadu_si512(v.as_ptr().cast());
            let packed = _mm512_maskz_compress_epi32(m as u16, x);
            _mm512_storeu_si512(col.as_mut_ptr().add(len).cast(), packed);
            col.set_len(len + m.count_ones() as usize);
        }
    }
    #[cfg(all(target_feature = "avx2", not(target_feature = "avx512f")))]
    {
        use std::arch::x86_64::{
            _mm256_loadu_si256, _mm256_permutevar8x32_epi32, _mm256_storeu_si256,
        };
        col.reserve(LANES);
        let len = col.len();
        // SAFETY: as in `append_lanes`: AVX2 is enabled at compile time, the load reads the
        // 8 u32 of `v`, and the full-width store lands in the room `reserve` left,
        // initialising the `m.count_ones()` elements `set_len` admits.
        unsafe {
            let x = _mm256_loadu_si256(v.as_ptr().cast());
            let packed = _mm256_permutevar8x32_epi32(x, left_pack(m));
            _mm256_storeu_si256(col.as_mut_ptr().add(len).cast(), packed);
            col.set_len(len + m.count_ones() as usize);
        }
    }
    #[cfg(not(target_feature = "avx2"))]
    col.extend(set_lanes(m).map(|j| v[j]));
}

/// Largest lane of `x`, which holds no NaN (the AVX reduction's max would pass a NaN on
/// only from some lanes).
#[inline(always)]
pub fn hmax(x: F32s) -> f32 {
    #[cfg(target_feature = "avx512f")]
    {
        // SAFETY: AVX-512F is enabled at compile time (this branch's cfg), so the
        // instruction exists on every CPU this build runs on.
        unsafe { std::arch::x86_64::_mm512_reduce_max_ps(x.into()) }
    }
    #[cfg(all(target_feature = "avx", not(target_feature = "avx512f")))]
    {
        use std::arch::x86_64::{
            __m256, _mm256_castps256_ps128, _mm256_extractf128_ps, _mm_cvtss_f32, _mm_max_ps,
            _mm_max_ss, _mm_movehl_ps, _mm_shuffle_ps,
        };
        // SAFETY: F32s (wide's f32x8) and __m256 are both 32 bytes of eight f32 lanes,
        // plain vector data valid for any bits.
        let v = unsafe { std::mem::transmute::<F32s, __m256>(x) };
        // SAFETY: AVX is enabled at compile time (this branch's cfg), so these
        // instructions exist on every CPU this build runs on. Three halvings, no lane
        // loop: the callers' lanes are never NaN (masked-out lanes hold −∞).
        unsafe {
            let m = _mm_max_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
            let m = _mm_max_ps(m, _mm_movehl_ps(m, m));
            _mm_cvtss_f32(_mm_max_ss(m, _mm_shuffle_ps::<0b01>(m, m)))
        }
    }
    #[cfg(not(target_feature = "avx"))]
    {
        x.to_array().into_iter().fold(f32::NEG_INFINITY, f32::max)
    }
}

/// Smallest lane of `x`.
#[inline(always)]
pub fn hmin(x: F32s) -> f32 {
    -hmax(-x)
}

/// Largest lane of `x` among the lanes in `m` (−∞ when `m` is empty): no loop over lanes.
#[inline(always)]
pub fn max_in(x: F32s, m: u32) -> f32 {
    hmax(mask_from_bits(m).select(x, F32s::splat(f32::NEG_INFINITY)))
}

/// Smallest lane of `x` among the lanes in `m` (+∞ when `m` is empty).
#[inline(always)]
pub fn min_in(x: F32s, m: u32) -> f32 {
    hmin(mask_from_bits(m).select(x, F32s::splat(f32::INFINITY)))
}

/// Loads `LANES` floats starting at `i`; the slice must hold `i + LANES` values.
#[inline(always)]
pub fn load(s: &[f32], i: usize) -> F32s {
    let a: [f32; LANES] = s[i..i + LANES].try_into().expect("padded SoA array");
    F32s::new(a)
}

/// The operations the one triangle kernel needs, over any register of `N` f32 lanes: the
/// single-ray test runs it on `f32x8` (one ray, eight triangle rows), the packet test on
/// [`F32s`] (one triangle, a packet of rays). Every method is the `wide` method of the same
/// name, so both instantiations perform the same IEEE operations in the same order.
pub trait Lanes<const N: usize>:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + std::ops::Div<Output = Self>
    + std::ops::BitAnd<Output = Self>
    + std::ops::BitOr<Output = Self>
    + std::ops::BitXor<Output = Self>
    + std::ops::Not<Output = Self>
{
    fn splat(x: f32) -> Self;
    fn from_array(a: [f32; N]) -> Self;
    fn to_array(self) -> [f32; N];
    fn simd_eq(self, o: Self) -> Self;
    fn simd_ne(self, o: Self) -> Self;
    fn simd_lt(self, o: Self) -> Self;
    fn simd_gt(self, o: Self) -> Self;
    fn simd_le(self, o: Self) -> Self;
    fn simd_ge(self, o: Self) -> Self;
    fn abs(self) -> Self;
    fn is_finite(self) -> Self;
    /// Bit `i` set where lane `i` of a mask is true.
    fn to_bitmask(self) -> u32;
}

macro_rules! lanes_impl {
    ($t:ty, $n:literal) => {
        impl Lanes<$n> for $t {
            #[inline(always)]
            fn splat(x: f32) -> Self {
                <$t>::splat(x)
            }
            #[inline(always)]
            fn from_array(a: [f32; $n]) -> Self {
                <$t>::new(a)
            }
            #[inline(always)]
            fn to_array(self) -> [f32; $n] {
                <$t>::to_array(self)
            }
            #[inline(always)]
            fn simd_eq(self, o: Self) -> Self {
                <$t>::simd_eq(self, o)
            }
            #[inline(always)]
            fn simd_ne(self, o: Self) -> Self {
                <$t>::simd_ne(self, o)
            }
            #[inline(always)]
            fn simd_lt(self, o: Self) -> Self {
                <$t>::simd_lt(self, o)
            }
            #[inline(always)]
            fn simd_gt(self, o: Self) -> Self {
                <$t>::simd_gt(self, o)
            }
            #[inline(always)]
            fn simd_le(self, o: Self) -> Self {
                <$t>::simd_le(self, o)
            }
            #[inline(always)]
            fn simd_ge(self, o: Self) -> Self {
                <$t>::simd_ge(self, o)
            }
            #[inline(always)]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            #[inline(always)]
            fn is_finite(self) -> Self {
                <$t>::is_finite(self)
            }
            #[inline(always)]
            fn to_bitmask(self) -> u32 {
                <$t>::to_bitmask(self) as u32
            }
        }
    };
}
lanes_impl!(wide::f32x8, 8);
#[cfg(target_feature = "avx512f")]
lanes_impl!(wide::f32x16, 16);

/// A 3-vector whose components are SIMD lanes (one vector per lane).
#[derive(Clone, Copy, Debug)]
pub struct Vec3s {
    pub x: F32s,
    pub y: F32s,
    pub z: F32s,
}

impl Vec3s {
    #[inline(always)]
    pub fn new(x: F32s, y: F32s, z: F32s) -> Self {
        Self { x, y, z }
    }
    /// The same vector in every lane.
    #[inline(always)]
    pub fn splat(v: glam::Vec3) -> Self {
        Self::new(F32s::splat(v.x), F32s::splat(v.y), F32s::splat(v.z))
    }
    #[inline(always)]
    pub fn dot(self, o: Self) -> F32s {
        self.x.mul_add(o.x, self.y.mul_add(o.y, self.z * o.z))
    }
    /// glam's `Vec3::dot` lane by lane: `(x·x' + y·y') + z·z'`, unfused, so each lane has
    /// the scalar path's bits ([`dot`](Self::dot) fuses).
    #[inline(always)]
    pub fn dot_glam(self, o: Self) -> F32s {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    /// glam's `Vec3::normalize` lane by lane: `self · (1 / √(self·self))`, unfused.
    #[inline(always)]
    pub fn normalize_glam(self) -> Self {
        self * (F32s::splat(1.0) / self.dot_glam(self).sqrt())
    }
    #[inline(always)]
    pub fn cross(self, o: Self) -> Self {
        Self::new(
            self.y * o.z - self.z * o.y,
            self.z * o.x - self.x * o.z,
            self.x * o.y - self.y * o.x,
        )
    }
    /// Lane `i` as a scalar vector.
    #[inline(always)]
    pub fn lane(&self, i: usize) -> glam::Vec3 {
        glam::Vec3::new(
            self.x.as_array()[i],
            self.y.as_array()[i],
            self.z.as_array()[i],
        )
    }
}

impl Add for Vec3s {
    type Output = Self;
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        Self::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}
impl Sub for Vec3s {
    type Output = Self;
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        Self::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}
impl Mul<F32s> for Vec3s {
    type Output = Self;
    #[inline(always)]
    fn mul(self, s: F32s) -> Self {
        Self::new(self.x * s, self.y * s, self.z * s)
    }
}
impl Neg for Vec3s {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        Self::new(-self.x, -self.y, -self.z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_lanes_lists_the_set_bits_lowest_first() {
        for m in [0u32, 1, 0b1011_0000_0000_0101, 0xffff, 1 << 15] {
            let got: Vec<usize> = set_lanes(m).collect();
            let want: Vec<usize> = (0..32).filter(|&j| m >> j & 1 == 1).collect();
            assert_eq!(got, want);
            assert_eq!(set_lanes(m).len(), m.count_ones() as usize);
        }
    }

    #[test]
    fn append_lanes_appends_the_masked_lanes_in_order() {
        let v = F32s::new(std::array::from_fn(|j| j as f32 + 0.5));
        let u: [u32; LANES] = std::array::from_fn(|j| 100 + j as u32);
        let mut col = vec![-1.0f32];
        let mut ucol = vec![7u32];
        // Every mask of 8 lanes (all the AVX2 permutation table holds), and at 16 lanes the
        // same over both halves; each append starts at a length the last one left, so the
        // full-width stores land at every offset of a growing column.
        let masks = (0u32..256).chain((0u32..256).map(|m| m.rotate_left(LANES as u32 / 2)));
        let masks = masks.map(|m| m & ((1u64 << LANES) - 1) as u32);
        let (mut want, mut uwant) = (col.clone(), ucol.clone());
        for m in masks {
            append_lanes(&mut col, v, m);
            append_lanes_u32(&mut ucol, &u, m);
            want.extend(set_lanes(m).map(|j| j as f32 + 0.5));
            uwant.extend(set_lanes(m).map(|j| 100 + j as u32));
            assert_eq!(col, want);
            assert_eq!(ucol, uwant);
        }
    }

    #[test]
    fn cross_and_dot_match_glam_per_lane() {
        let a = glam::Vec3::new(1.0, -2.0, 0.5);
        let b = glam::Vec3::new(0.25, 3.0, -1.0);
        let c = Vec3s::splat(a).cross(Vec3s::splat(b));
        let d = Vec3s::splat(a).dot(Vec3s::splat(b));
        for i in 0..LANES {
            assert_eq!(c.lane(i), a.cross(b));
            assert!((d.as_array()[i] - a.dot(b)).abs() < 1e-6);
        }
    }

    #[test]
    fn masked_lane_extremes_match_a_scalar_scan() {
        let mut r = crate::math::rng::SplitMix(3);
        for _ in 0..200 {
            let a: [f32; LANES] = std::array::from_fn(|_| r.next_f32() * 200.0 - 100.0);
            let m = (r.next_f32() * (1u64 << LANES) as f32) as u32 & ((1u64 << LANES) - 1) as u32;
            let x = F32s::new(a);
            let want_max = (0..LANES)
                .filter(|i| m >> i & 1 == 1)
                .map(|i| a[i])
                .fold(f32::NEG_INFINITY, f32::max);
            let want_min = (0..LANES)
                .filter(|i| m >> i & 1 == 1)
                .map(|i| a[i])
                .fold(f32::INFINITY, f32::min);
            assert_eq!(max_in(x, m), want_max, "{a:?} {m:b}");
            assert_eq!(min_in(x, m), want_min, "{a:?} {m:b}");
        }
        assert_eq!(max_in(F32s::splat(1.0), 0), f32::NEG_INFINITY);
        assert_eq!(hmax(F32s::splat(-0.5)), -0.5);
    }

    #[test]
    fn mask_round_trips_through_bits() {
        for b in [0u32, 1, 0b1010, (1u32 << LANES) - 1] {
            assert_eq!(bits(mask_from_bits(b)), b);
        }
    }
}
