//! What the single-ray and packet walks share for one ray: the conservative slab-test
//! constants, the sheared set-up of the watertight test, and the one-ray test of a leaf's
//! eight rows.

use glam::Vec3;
use wide::f32x8;

use crate::accel::build::blocks::TriangleSoa;
use crate::accel::traverse::triangle::{watertight, ShearedRays};

/// `1 + 2γ₃`: scaling the far slab distance by it makes the box test conservative under
/// rounding (Ize 2013, "Robust BVH ray traversal").
pub const ROBUST_SCALE: f32 =
    1.0 + 2.0 * (3.0 * f32::EPSILON * 0.5) / (1.0 - 3.0 * f32::EPSILON * 0.5);

/// Reciprocal direction for slab tests, with zero or denormal components replaced by a tiny
/// signed value so that no `0 · ∞ = NaN` can arise; the box test stays conservative.
#[inline(always)]
pub fn safe_inv(d: f32) -> f32 {
    let tiny = 1e-30f32;
    if d.abs() < tiny {
        1.0 / tiny.copysign(d)
    } else {
        1.0 / d
    }
}

/// The factor on the reciprocal direction of the far planes: with it, a far distance
/// `fl(fl(p − o) · fl(fl(1/d) · FAR_SCALE))` bounds the exact `(p − o)/d` from above by at
/// least the relative error of a near distance `fl(fl(p − o) · fl(1/d))` (each at most
/// three roundings of `u = 2⁻²⁴` away), so a box the exact ray meets is never missed:
/// `(1 + u)³ ≤ FAR_SCALE · (1 − u)⁴` needs `1 + 7u`, and `1 + 16u` is exact in f32.
/// [`ROBUST_SCALE`] does the same with one multiplication of the far distance per node
/// (Ize 2013); folding it into the reciprocal takes that multiplication off every node's
/// dependency chain.
pub const FAR_SCALE: f32 = 1.0 + 16.0 * (f32::EPSILON * 0.5);

/// One ray prepared for the watertight test of [`intersect_lanes`]: its axes `kx, ky, kz`
/// and shear as scalars, so the eight triangles of a leaf are read straight from the
/// columns of those axes, without the per-lane selects a packet needs.
pub(crate) struct Sheared1 {
    o: [f32; 3],
    k: [usize; 3],
    s: [f32; 3],
}

impl Sheared1 {
    /// Lane `l` of a packet's setup: the same axes and shear [`Sheared1::new`] computes.
    #[inline(always)]
    pub(crate) fn from_lane(r: &ShearedRays, l: usize) -> Self {
        let (o, k, s) = r.lane(l);
        Self { o, k, s }
    }

    // `!(a.x > a.y)` is the packet setup's mask logic lane for lane (NaN included), so a
    // single ray picks the axes its packet lane would.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub(crate) fn new(o: Vec3, d: Vec3) -> Self {
        // Branch-free: random directions make every branch here a coin toss. `c0` and `c1`
        // exclude each other, so `kz = 2 − 2·c0 − c1`.
        let a = d.abs();
        let c0 = (a.x > a.y) & (a.x > a.z);
        let c1 = !(a.x > a.y) & (a.y > a.z);
        let kz = 2 - 2 * c0 as usize - c1 as usize;
        let d = d.to_array();
        let neg = (d[kz] < 0.0) as usize;
        // `[kz + 1, kz + 2] mod 3`, swapped when `d[kz] < 0`.
        let (kx, ky) = ((kz + 1 + neg) % 3, (kz + 2 - neg) % 3);
        let dz = if d[kz] == 0.0 { 1.0 } else { d[kz] };
        Self {
            o: o.to_array(),
            k: [kx, ky, kz],
            s: [d[kx] / dz, d[ky] / dz, 1.0 / dz],
        }
    }
}

/// One ray against the eight SoA rows of the block from `start`: [`watertight`] on `f32x8`
/// (so the same watertightness argument holds). Returns the hit rows among `live` (a bit
/// set), t and barycentrics.
#[inline(always)]
pub(crate) fn leaf8(
    tris: &TriangleSoa,
    start: usize,
    r: &Sheared1,
    tnear: f32,
    tfar: f32,
    live: u32,
) -> (u32, f32x8, f32x8, f32x8) {
    let ld = |col: usize| f32x8::new(*tris.column(start, col));
    let [kx, ky, kz] = r.k;
    let sp = f32x8::splat;
    let (sx, sy) = (sp(r.s[0]), sp(r.s[1]));
    let shear = |v: usize| {
        let az = ld(3 * v + kz) - sp(r.o[kz]);
        let ax = ld(3 * v + kx) - sp(r.o[kx]);
        let ay = ld(3 * v + ky) - sp(r.o[ky]);
        (ax - sx * az, ay - sy * az, az)
    };
    let h = watertight(
        &[shear(0), shear(1), shear(2)],
        sp(r.s[2]),
        sp(tnear),
        sp(tfar),
        live,
    );
    (h.mask.to_bitmask() & live, h.t, h.u, h.v)
}
