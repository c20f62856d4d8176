//! Single-ray BVH2 traversal: ordered (near child first), with the far child's entry
//! distance kept on the stack to skip it once a nearer hit is known. Leaves are tested
//! `LANES` triangles at a time from the SoA columns.

use glam::Vec3;

use super::bvh::{Bvh, Node, MAX_DEPTH};
use super::stats::Stats;
use super::triangles::{intersect_lanes, refine_bary, ShearedRays};
use super::{Hit, Ray};
use crate::math::lanes::{bits, F32s, Vec3s, LANES};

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

/// Ray prepared for traversal.
struct Prepared {
    o: Vec3,
    d: Vec3,
    inv: Vec3,
    tnear: f32,
}

impl Prepared {
    fn new(r: &Ray) -> Self {
        Self {
            o: r.org,
            d: r.dir,
            inv: Vec3::new(safe_inv(r.dir.x), safe_inv(r.dir.y), safe_inv(r.dir.z)),
            tnear: r.tnear,
        }
    }

    /// Entry distance into the node's box within `[tnear, tfar]`, if the ray meets it.
    #[inline(always)]
    fn slab(&self, n: &Node, tfar: f32) -> Option<f32> {
        let t0 = (Vec3::from(n.min) - self.o) * self.inv;
        let t1 = (Vec3::from(n.max) - self.o) * self.inv;
        let tmin = t0.min(t1).max_element().max(self.tnear);
        let tmax = (t0.max(t1).min_element() * ROBUST_SCALE).min(tfar);
        (tmin <= tmax).then_some(tmin)
    }
}

/// Nearest hit of one ray.
pub fn intersect<S: Stats>(bvh: &Bvh, ray: &Ray, stats: &mut S) -> Hit {
    let mut best = Hit::MISS;
    if !ray.is_valid() {
        return best;
    }
    let p = Prepared::new(ray);
    let mut tfar = ray.tfar;
    let mut row = -1i64;
    let sr = ShearedRays::new(Vec3s::splat(p.o), &Vec3s::splat(p.d));
    walk(bvh, &p, &mut tfar, stats, |first, count, tfar| {
        let mut found = false;
        for start in (first..first + count).step_by(LANES) {
            let left = (first + count - start).min(LANES);
            let tri = bvh.tris.load_lanes(start);
            let h = intersect_lanes(&sr, &tri, F32s::splat(p.tnear), F32s::splat(*tfar));
            let mut m = bits(h.mask) & ((1u32 << left) - 1);
            while m != 0 {
                let l = m.trailing_zeros() as usize;
                m &= m - 1;
                let t = h.t.as_array()[l];
                if t < *tfar || row < 0 {
                    *tfar = t;
                    best.u = h.u.as_array()[l];
                    best.v = h.v.as_array()[l];
                    row = (start + l) as i64;
                    found = true;
                }
            }
        }
        found
    });
    if row >= 0 {
        best.t = tfar;
        best.prim = bvh.tris.prim[row as usize];
        (best.u, best.v) = refine_bary(
            ray.org,
            ray.dir,
            &bvh.tris.row(row as usize),
            (best.u, best.v),
        );
    }
    best
}

/// Whether anything lies within `[tnear, tfar]` along the ray.
pub fn occluded<S: Stats>(bvh: &Bvh, ray: &Ray, stats: &mut S) -> bool {
    if !ray.is_valid() {
        return false;
    }
    let p = Prepared::new(ray);
    let mut tfar = ray.tfar;
    let sr = ShearedRays::new(Vec3s::splat(p.o), &Vec3s::splat(p.d));
    let mut hit = false;
    walk(bvh, &p, &mut tfar, stats, |first, count, tfar| {
        for start in (first..first + count).step_by(LANES) {
            let left = (first + count - start).min(LANES);
            let tri = bvh.tris.load_lanes(start);
            let h = intersect_lanes(&sr, &tri, F32s::splat(p.tnear), F32s::splat(*tfar));
            if bits(h.mask) & ((1u32 << left) - 1) != 0 {
                hit = true;
                // An empty interval ends the walk.
                *tfar = f32::NEG_INFINITY;
                return true;
            }
        }
        false
    });
    hit
}

/// Ordered traversal; `leaf(first, count, &mut tfar)` tests a leaf and may shrink `tfar`.
#[inline(always)]
fn walk<S: Stats>(
    bvh: &Bvh,
    p: &Prepared,
    tfar: &mut f32,
    stats: &mut S,
    mut leaf: impl FnMut(usize, usize, &mut f32) -> bool,
) {
    let nodes = &bvh.nodes;
    if p.slab(&nodes[0], *tfar).is_none() {
        return;
    }
    let mut stack = [(0u32, 0f32); MAX_DEPTH + 2];
    let mut sp = 0usize;
    let mut node = 0usize;
    loop {
        let n = &nodes[node];
        stats.node(1);
        if n.is_leaf() {
            stats.tris(n.count, 1);
            leaf(n.first as usize, n.count as usize, tfar);
        } else {
            let l = n.first as usize;
            let hl = p.slab(&nodes[l], *tfar);
            let hr = p.slab(&nodes[l + 1], *tfar);
            match (hl, hr) {
                (Some(a), Some(b)) => {
                    let (near, far, tf) = if a <= b { (l, l + 1, b) } else { (l + 1, l, a) };
                    stack[sp] = (far as u32, tf);
                    sp += 1;
                    node = near;
                    continue;
                }
                (Some(_), None) => {
                    node = l;
                    continue;
                }
                (None, Some(_)) => {
                    node = l + 1;
                    continue;
                }
                (None, None) => {}
            }
        }
        // Pop the next node still in front of the nearest hit.
        loop {
            if sp == 0 {
                return;
            }
            sp -= 1;
            let (i, t) = stack[sp];
            if t <= *tfar {
                node = i as usize;
                break;
            }
        }
    }
}
