//! The wavefront's sort (stage 2 of a bounce): a 12-bit key per ray (direction octant,
//! then the origin's Morton cell), a stable counting sort over its 4096 cells, and the test
//! that keeps an already coherent queue as given.

use crate::accel::RayBatch;
use crate::math::lanes::{load, F32s, I32s, LANES};
use glam::Vec3;

/// Sort key of a ray, 12 bits: the direction octant first (opposite octants never share a
/// packet), then the origin's 3-bit-per-axis Morton code within `[lo, lo + 1/inv_ext]`.
/// 4096 cells hold about 16 rays each in a 64 k-ray queue: a packet's worth. Finer keys
/// (7-bit Morton, quantised direction) measured no faster in packets and cost radix passes.
#[inline]
pub fn sort_key(o: Vec3, d: Vec3, lo: Vec3, inv_ext: Vec3) -> u32 {
    let oct = (d.x < 0.0) as u32 | ((d.y < 0.0) as u32) << 1 | ((d.z < 0.0) as u32) << 2;
    let g = ((o - lo) * (inv_ext * 7.999)).clamp(Vec3::ZERO, Vec3::splat(7.0));
    let (x, y, z) = (g.x as u32, g.y as u32, g.z as u32);
    let morton = spread3(x) | spread3(y) << 1 | spread3(z) << 2;
    oct << 9 | morton
}

/// Spreads 3 bits so that two zero bits follow each.
#[inline]
fn spread3(x: u32) -> u32 {
    (x & 1) | (x & 2) << 2 | (x & 4) << 4
}

/// Number of distinct keys.
const CELLS: usize = 1 << 12;

/// Stage 2: the permutation that orders `rays` by [`sort_key`], a stable counting sort over
/// 4096 cells (bounds, keys, count, place). 64 k-ray reflection queue of the teapot:
/// 5 ns/ray (it was 28 ns/ray before the SIMD key loop and the run-wise count).
#[must_use]
pub fn sort_order(rays: &RayBatch) -> Vec<u32> {
    order_of(&keys(rays))
}

/// A queue whose rays, in the order given, form runs of one [`sort_key`] this long on
/// average is traced as given: its packets are already coherent.
pub const COHERENT_RUN: usize = 2 * LANES;

/// Stage 2 of a bounce: the order in which a queue is traced, `None` for the order given.
/// The keys are computed either way (1.5 ns/ray); when the queue's rays already come in runs
/// of one key averaging [`COHERENT_RUN`] or more, sorting them only breaks packets up at
/// cell boundaries. Teapot 262 k, bench queues of 64 k rays (then): reflection, refraction and
/// shadow rays from the camera hits run 80-240 rays long and are kept as given; gens 2-4
/// run 6-19 and random rays 1, and are sorted.
#[must_use]
pub fn queue_order(rays: &RayBatch) -> Option<Vec<u32>> {
    let k = keys(rays);
    let runs = runs(&k).count();
    if runs * COHERENT_RUN <= k.len() {
        None
    } else {
        Some(order_of(&k))
    }
}

/// [`sort_key`] of every ray of the batch, within the bounds of its origins.
fn keys(rays: &RayBatch) -> Vec<u16> {
    let (lo, hi) = origin_bounds(rays);
    let inv = Vec3::ONE / (hi - lo).max(Vec3::splat(1e-30));
    let mut keys = vec![0u16; rays.len()];
    origin_keys(rays, lo, inv, &mut keys);
    keys
}

/// The stable counting sort of `keys`: the permutation that orders them.
fn order_of(keys: &[u16]) -> Vec<u32> {
    let n = keys.len();
    // Coherent queues hold long runs of one key; counting and placing a run at once keeps
    // the per-ray increments of one counter from queueing behind each other in memory.
    let mut start = vec![0u32; CELLS + 1];
    for (k, len) in runs(keys) {
        start[k as usize + 1] += len;
    }
    for c in 0..CELLS {
        start[c + 1] += start[c];
    }
    let mut out = vec![0u32; n];
    let mut i = 0u32;
    for (k, len) in runs(keys) {
        let s = start[k as usize] as usize;
        for (j, o) in out[s..s + len as usize].iter_mut().enumerate() {
            *o = i + j as u32;
        }
        start[k as usize] += len;
        i += len;
    }
    out
}

/// The runs of equal keys, in order: (key, length).
fn runs(keys: &[u16]) -> impl Iterator<Item = (u16, u32)> + '_ {
    keys.chunk_by(|a, b| a == b).map(|r| (r[0], r.len() as u32))
}

/// Bounds of the finite ray origins, per axis (a non-finite coordinate is skipped).
pub(crate) fn origin_bounds(rays: &RayBatch) -> (Vec3, Vec3) {
    let axis = |c: &[f32]| {
        let (inf, ninf) = (F32s::splat(f32::INFINITY), F32s::splat(f32::NEG_INFINITY));
        let (mut lo, mut hi) = (inf, ninf);
        let mut blocks = c.chunks_exact(LANES);
        for b in &mut blocks {
            let x = F32s::new(b.try_into().expect("LANES floats"));
            let ok = x.is_finite();
            lo = lo.fast_min(ok.select(x, inf));
            hi = hi.fast_max(ok.select(x, ninf));
        }
        let lanes = lo.to_array().into_iter().zip(hi.to_array());
        let r = lanes.fold((f32::INFINITY, f32::NEG_INFINITY), |r, (l, h)| {
            (r.0.min(l), r.1.max(h))
        });
        let tail = blocks.remainder().iter().filter(|x| x.is_finite());
        tail.fold(r, |r, &x| (r.0.min(x), r.1.max(x)))
    };
    let (x, y, z) = (axis(&rays.ox), axis(&rays.oy), axis(&rays.oz));
    (Vec3::new(x.0, y.0, z.0), Vec3::new(x.1, y.1, z.1))
}

/// [`sort_key`] of every ray, `LANES` rays at a time (the tail one by one). Measured on
/// 64 k-ray reflection queues: 1.5 ns/ray, against 7.3 for the scalar loop
/// (and 8.5 → 1.4 ns/ray for [`origin_bounds`]).
pub(crate) fn origin_keys(rays: &RayBatch, lo: Vec3, inv: Vec3, keys: &mut [u16]) {
    let n = rays.len();
    let full = n - n % LANES;
    let zero = F32s::splat(0.0);
    let seven = F32s::splat(7.0);
    // `fast_max(x, 0)` returns 0 for a NaN `x`, as `sort_key`'s clamp and cast do.
    let cell = |c: &[f32], i: usize, lo: f32, inv: f32| -> I32s {
        ((load(c, i) - F32s::splat(lo)) * F32s::splat(inv * 7.999))
            .fast_max(zero)
            .fast_min(seven)
            .fast_trunc_int()
    };
    let spread3 =
        |x: I32s| (x & I32s::splat(1)) | (x & I32s::splat(2)) << 2 | (x & I32s::splat(4)) << 4;
    let neg =
        |c: &[f32], i: usize, bit: f32| load(c, i).simd_lt(zero).select(F32s::splat(bit), zero);
    for i in (0..full).step_by(LANES) {
        let oct: I32s = (neg(&rays.dx, i, 1.0) + neg(&rays.dy, i, 2.0) + neg(&rays.dz, i, 4.0))
            .fast_trunc_int();
        let (x, y, z) = (
            cell(&rays.ox, i, lo.x, inv.x),
            cell(&rays.oy, i, lo.y, inv.y),
            cell(&rays.oz, i, lo.z, inv.z),
        );
        let k: I32s = oct << 9 | spread3(x) | spread3(y) << 1 | spread3(z) << 2;
        for (dst, &k) in keys[i..i + LANES].iter_mut().zip(k.to_array().iter()) {
            *dst = k as u16;
        }
    }
    for i in full..n {
        let r = rays.get(i);
        keys[i] = sort_key(r.org, r.dir, lo, inv) as u16;
    }
}
