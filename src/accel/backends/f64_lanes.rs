//! The exact re-test's data movement: a packet's f32 lanes widened to f64 and back, and a
//! leaf's triangle rows gathered as f64, one instruction sequence per ISA.

use crate::accel::build::blocks::TriangleSoa;
use crate::math::lanes::{F32s, Vec3s, LANES};
use wide::f64x8;

/// Lanes `g .. g + 8` of a packet's 3-vector, widened to f64.
#[inline(always)]
pub(crate) fn half_f64(x: &Vec3s, g: usize) -> [f64x8; 3] {
    [x.x, x.y, x.z].map(|c| widen(c, g))
}

/// Lanes `g .. g + 8` of `c` as f64: one conversion instruction with AVX-512.
#[cfg(target_feature = "avx512f")]
#[inline(always)]
pub(crate) fn widen(c: F32s, g: usize) -> f64x8 {
    use std::arch::x86_64::{__m256, _mm512_cvtps_pd};
    // SAFETY: F32s (wide's f32x16) is 64 bytes of sixteen f32 lanes, [__m256; 2] the same
    // lanes as two halves; both are plain vector data, valid for any bits.
    let halves: [__m256; 2] = unsafe { std::mem::transmute::<F32s, [__m256; 2]>(c) };
    // SAFETY: the conversion needs AVX-512F, which this build enables (the cfg above).
    m512d_lanes(unsafe { _mm512_cvtps_pd(halves[g / 8]) })
}

/// An `__m512d` as wide's `f64x8` (the same eight f64 lanes).
#[cfg(target_feature = "avx512f")]
#[inline(always)]
pub(crate) fn m512d_lanes(x: std::arch::x86_64::__m512d) -> f64x8 {
    // SAFETY: both are 64 bytes of eight f64 lanes in lane order, plain vector data
    // valid for any bits.
    unsafe { std::mem::transmute::<std::arch::x86_64::__m512d, f64x8>(x) }
}

/// Lanes `g .. g + 8` of `c` as f64 (`g` is 0: eight lanes): two conversion instructions.
#[cfg(all(target_feature = "avx2", not(target_feature = "avx512f")))]
#[inline(always)]
pub(crate) fn widen(c: F32s, g: usize) -> f64x8 {
    use std::arch::x86_64::{__m128, _mm256_cvtps_pd};
    debug_assert_eq!(g, 0);
    // SAFETY: F32s (wide's f32x8) is 32 bytes of eight f32 lanes, [__m128; 2] the same
    // lanes as two halves; both are plain vector data, valid for any bits.
    let halves: [__m128; 2] = unsafe { std::mem::transmute::<F32s, [__m128; 2]>(c) };
    // SAFETY: the conversion needs AVX, which this build enables (AVX2, the cfg above).
    m256d_lanes(halves.map(|h| unsafe { _mm256_cvtps_pd(h) }))
}

/// Two `__m256d` as wide's `f64x8` (its halves, lanes in order).
#[cfg(all(target_feature = "avx2", not(target_feature = "avx512f")))]
#[inline(always)]
pub(crate) fn m256d_lanes(x: [std::arch::x86_64::__m256d; 2]) -> f64x8 {
    // SAFETY: without AVX-512, f64x8 is repr(C) { a: f64x4, b: f64x4 }, each f64x4 one
    // __m256d: 64 bytes of eight f64 lanes in lane order, plain data valid for any bits.
    unsafe { std::mem::transmute::<[std::arch::x86_64::__m256d; 2], f64x8>(x) }
}

#[cfg(not(target_feature = "avx2"))]
#[inline(always)]
pub(crate) fn widen(c: F32s, g: usize) -> f64x8 {
    let a = c.to_array();
    f64x8::new(std::array::from_fn(|l| a[g + l] as f64))
}

/// F32 lanes from the f64 halves of a packet's lanes (half `k` holds lanes `8k .. 8k + 8`),
/// each rounded to nearest as `as f32` rounds: with AVX-512 two conversions and one insert.
#[cfg(target_feature = "avx512f")]
#[inline(always)]
pub(crate) fn narrow(x: [f64x8; LANES / 8]) -> F32s {
    use std::arch::x86_64::{
        __m512d, _mm256_castps_pd, _mm512_castpd_ps, _mm512_castps256_ps512, _mm512_castps_pd,
        _mm512_cvtpd_ps, _mm512_insertf64x4,
    };
    // SAFETY: wide's f64x8 is one __m512d with AVX-512 (eight f64 lanes in order), and
    // F32s (f32x16) one __m512: plain vector data, valid for any bits. The conversions and
    // the insert need AVX-512F, which this build enables (the cfg above).
    unsafe {
        let [lo, hi] = x.map(|h| _mm512_cvtpd_ps(std::mem::transmute::<f64x8, __m512d>(h)));
        let lo = _mm512_castps_pd(_mm512_castps256_ps512(lo));
        let both = _mm512_insertf64x4::<1>(lo, _mm256_castps_pd(hi));
        std::mem::transmute::<std::arch::x86_64::__m512, F32s>(_mm512_castpd_ps(both))
    }
}

/// [`narrow`] with AVX2: two conversions of four lanes and one join.
#[cfg(all(target_feature = "avx2", not(target_feature = "avx512f")))]
#[inline(always)]
pub(crate) fn narrow(x: [f64x8; LANES / 8]) -> F32s {
    use std::arch::x86_64::{__m256d, _mm256_cvtpd_ps, _mm256_set_m128};
    // SAFETY: without AVX-512, f64x8 is two f64x4, each one __m256d (lanes in order), and
    // F32s (f32x8) one __m256: plain vector data, valid for any bits. The conversions and
    // the join need AVX, which this build enables (AVX2, the cfg above).
    unsafe {
        let [lo, hi] = std::mem::transmute::<f64x8, [__m256d; 2]>(x[0]).map(|q| _mm256_cvtpd_ps(q));
        std::mem::transmute::<std::arch::x86_64::__m256, F32s>(_mm256_set_m128(hi, lo))
    }
}

#[cfg(not(target_feature = "avx2"))]
#[inline(always)]
pub(crate) fn narrow(x: [f64x8; LANES / 8]) -> F32s {
    let mut a = [0.0f32; LANES];
    for (k, h) in x.iter().enumerate() {
        for (l, &y) in h.to_array().iter().enumerate() {
            a[8 * k + l] = y as f32;
        }
    }
    F32s::new(a)
}

/// The f32 offset of column 0 of each row in the blocks, for the gathers of [`rows_f64`]:
/// row r's column c lies at 72·(r / 8) + 8·c + r % 8; row −1 (no hit) reads row 0.
#[cfg(target_feature = "avx2")]
#[inline(always)]
pub(crate) fn gather_index(rows: &[i32; 8]) -> [i64; 8] {
    use crate::accel::build::blocks::{Block, BLOCK};
    let per_block = (std::mem::size_of::<Block>() / 4) as i64;
    std::array::from_fn(|l| {
        let r = rows[l].max(0) as i64;
        (r / BLOCK as i64) * per_block + r % BLOCK as i64
    })
}

/// The blocks `(b0, b1)` that hold every hit row of the eight lanes (`b0 == b1` when one
/// does), or `None` when the rows lie in three blocks or more (or no lane has a hit). A
/// coherent packet's hits come from a few leaves, and a leaf is one block.
#[cfg(all(target_feature = "avx512f", target_feature = "avx512vl"))]
#[inline(always)]
pub(crate) fn two_blocks(rows: &[i32; 8]) -> Option<(usize, usize)> {
    use wide::i32x8;
    let r = i32x8::new(*rows);
    let hit = r.simd_gt(i32x8::splat(-1)).to_bitmask();
    if hit == 0 {
        return None;
    }
    let block: i32x8 = r >> 3_u32; // BLOCK rows a block: the row's block, −1 without a hit
    let b0 = rows[hit.trailing_zeros() as usize] >> 3;
    let rest = hit & !block.simd_eq(i32x8::splat(b0)).to_bitmask();
    if rest == 0 {
        return Some((b0 as usize, b0 as usize));
    }
    let b1 = rows[rest.trailing_zeros() as usize] >> 3;
    (rest & !block.simd_eq(i32x8::splat(b1)).to_bitmask() == 0)
        .then_some((b0 as usize, b1 as usize))
}

/// The triangles of eight hit rows as f64 lanes (`[vertex][axis]`); a lane without a hit
/// (row −1) gets another row's, and its result is ignored. With AVX-512, when the rows lie
/// in at most two blocks ([`two_blocks`]: almost always on camera rays), each coordinate is
/// one two-source permute of the two blocks' columns; otherwise nine gathers straight from
/// the blocks (on this Zen 4 the gathers were 11 % of the recursive scene's camera-packet
/// kernel). Filling f64 lanes by scalar stores made the vector loads that read them wait on
/// failed store-to-load forwarding.
#[cfg(target_feature = "avx512f")]
#[inline(always)]
pub(crate) fn rows_f64(tris: &TriangleSoa, rows: &[i32; 8]) -> [[f64x8; 3]; 3] {
    use crate::accel::build::blocks::BLOCK;
    use std::arch::x86_64::{__m512i, _mm512_cvtps_pd, _mm512_i64gather_ps};
    #[cfg(target_feature = "avx512vl")]
    if let Some((b0, b1)) = two_blocks(rows) {
        use std::arch::x86_64::{__m256i, _mm256_loadu_ps, _mm256_permutex2var_ps};
        // Lane l takes slot r % 8 of block b0's column, or of b1's (index bit 3) when its
        // row lies there.
        let sel = rows.map(|r| (r & 7) | if r >> 3 == b1 as i32 { 8 } else { 0 });
        // SAFETY: [i32; 8] and __m256i are both 32 bytes of plain integer data.
        let sel = unsafe { std::mem::transmute::<[i32; 8], __m256i>(sel) };
        let (x, y) = (&tris.blocks[b0].0, &tris.blocks[b1].0);
        return std::array::from_fn(|v| {
            std::array::from_fn(|a| {
                let c = 3 * v + a;
                // SAFETY: x[c] and y[c] are eight f32 each, the 32 bytes the loads read;
                // AVX-512F and VL, which the permute and the conversion need, are on (cfg).
                m512d_lanes(unsafe {
                    _mm512_cvtps_pd(_mm256_permutex2var_ps(
                        _mm256_loadu_ps(x[c].as_ptr()),
                        sel,
                        _mm256_loadu_ps(y[c].as_ptr()),
                    ))
                })
            })
        });
    }
    // SAFETY: [i64; 8] and __m512i are both 64 bytes of plain integer data.
    let idx = unsafe { std::mem::transmute::<[i64; 8], __m512i>(gather_index(rows)) };
    let base = tris.blocks.as_ptr() as *const f32;
    std::array::from_fn(|v| {
        std::array::from_fn(|a| {
            let col = (3 * v + a) * BLOCK;
            // SAFETY: a hit row r is a row of the blocks (r < 8·blocks.len(), the
            // TriangleSoa invariant), as is row 0 (a hit exists, so blocks is not empty):
            // index 72·(r / 8) + col + r % 8 with col + r % 8 < 72 is inside block r / 8.
            // AVX-512F, which the gather and the conversion need, is on (the cfg above).
            m512d_lanes(unsafe { _mm512_cvtps_pd(_mm512_i64gather_ps::<4>(idx, base.add(col))) })
        })
    })
}

/// [`rows_f64`] with AVX2: eighteen four-lane gathers straight from the blocks (the
/// scalar fill below stalls on failed store-to-load forwarding, as it did with AVX-512).
#[cfg(all(target_feature = "avx2", not(target_feature = "avx512f")))]
#[inline(always)]
pub(crate) fn rows_f64(tris: &TriangleSoa, rows: &[i32; 8]) -> [[f64x8; 3]; 3] {
    use crate::accel::build::blocks::BLOCK;
    use std::arch::x86_64::{__m256i, _mm256_cvtps_pd, _mm256_i64gather_ps};
    // SAFETY: [i64; 8] and [__m256i; 2] are both 64 bytes of plain integer data.
    let idx = unsafe { std::mem::transmute::<[i64; 8], [__m256i; 2]>(gather_index(rows)) };
    let base = tris.blocks.as_ptr() as *const f32;
    std::array::from_fn(|v| {
        std::array::from_fn(|a| {
            let col = (3 * v + a) * BLOCK;
            // SAFETY: a hit row r is a row of the blocks (r < 8·blocks.len(), the
            // TriangleSoa invariant), as is row 0 (a hit exists, so blocks is not empty):
            // index 72·(r / 8) + col + r % 8 with col + r % 8 < 72 is inside block r / 8.
            // AVX2, which the gather and the conversion need, is on (the cfg above).
            m256d_lanes(
                idx.map(|h| unsafe { _mm256_cvtps_pd(_mm256_i64gather_ps::<4>(base.add(col), h)) }),
            )
        })
    })
}

#[cfg(not(target_feature = "avx2"))]
#[inline(always)]
pub(crate) fn rows_f64(tris: &TriangleSoa, rows: &[i32; 8]) -> [[f64x8; 3]; 3] {
    let mut tri = [[[0.0f64; 8]; 3]; 3];
    for l in 0..8 {
        let t = tris.row(rows[l].max(0) as usize);
        for (vx, pv) in tri.iter_mut().zip(t) {
            for a in 0..3 {
                vx[a][l] = pv[a] as f64;
            }
        }
    }
    tri.map(|vx| vx.map(f64x8::new))
}
