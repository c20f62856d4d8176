//! The walk of a [`Box4Tree`]: one ray, the four child boxes of a node in one SIMD slab
//! test (lanes of `wide::f32x4`), children met pushed far to near so the nearest is next,
//! and each popped entry skipped when it starts beyond the nearest answer so far.

use crate::accel::build::box4::Box4Tree;
use glam::Vec3;
use wide::f32x4;

/// Most entries on the stack: three a level (the fourth child goes next, not on it).
pub const STACK: usize = 192;

/// `γ₃ = 3ε / (1 − 3ε)`, ε = 2⁻²⁴: the far distance of each slab is scaled by `1 + 2γ₃`
/// (Ize, "Robust BVH Ray Traversal", JCGT 2013), so rounding never loses a box.
const GAMMA3: f32 = 3.0 * (f32::EPSILON * 0.5) / (1.0 - 3.0 * (f32::EPSILON * 0.5));

/// A walk's stack of `(node or first primitive, entry t, count)`, kept by the caller from
/// ray to ray (it is not cleared: the walk writes before it reads).
pub type Stack = [(u32, f32, u32); STACK];

/// A fresh [`Stack`].
pub fn stack() -> Box<Stack> {
    Box::new([(0, 0.0, 0); STACK])
}

/// Walks `tree` along `org + t dir` over `[tnear, tmax]`, nearest box first; `leaf(first,
/// count, tmax)` tests a leaf's primitives and returns the new `tmax` (the nearest answer
/// so far), or `None` to stop the walk (occlusion found).
pub fn walk(
    tree: &Box4Tree,
    stack: &mut Stack,
    org: Vec3,
    dir: Vec3,
    tnear: f32,
    mut tmax: f32,
    mut leaf: impl FnMut(u32, u32, f32) -> Option<f32>,
) {
    if tree.nodes.is_empty() {
        return;
    }
    // A zero direction component gets the largest finite reciprocal: (lo − o) · inv is
    // then ±inf or 0, never the NaN of 0 · inf.
    let inv = dir.recip();
    let inv = Vec3::select(
        inv.is_finite_mask(),
        inv,
        Vec3::splat(f32::MAX).copysign(dir),
    );
    let (ox, oy, oz) = (
        f32x4::splat(org.x),
        f32x4::splat(org.y),
        f32x4::splat(org.z),
    );
    let (ix, iy, iz) = (
        f32x4::splat(inv.x),
        f32x4::splat(inv.y),
        f32x4::splat(inv.z),
    );
    let grow = f32x4::splat(1.0 + 2.0 * GAMMA3);
    let mut top = 0usize;
    let mut next = Some((0u32, 0u32));
    loop {
        let (node, count) = match next.take() {
            Some(n) => n,
            None => loop {
                if top == 0 {
                    return;
                }
                top -= 1;
                let (n, t, c) = stack[top];
                if t <= tmax {
                    break (n, c);
                }
            },
        };
        if count > 0 {
            match leaf(node, count, tmax) {
                Some(t) => tmax = t,
                None => return,
            }
            continue;
        }
        let n = &tree.nodes[node as usize];
        let slab = |lo: &[f32; 4], hi: &[f32; 4], o: f32x4, i: f32x4| {
            let a = (f32x4::from(*lo) - o) * i;
            let b = (f32x4::from(*hi) - o) * i;
            (a.min(b), a.max(b))
        };
        let (x0, x1) = slab(&n.lo[0], &n.hi[0], ox, ix);
        let (y0, y1) = slab(&n.lo[1], &n.hi[1], oy, iy);
        let (z0, z1) = slab(&n.lo[2], &n.hi[2], oz, iz);
        let t0 = x0.max(y0).max(z0).max(f32x4::splat(tnear));
        let t1 = (x1.min(y1).min(z1) * grow).min(f32x4::splat(tmax));
        let hit = t0.simd_le(t1).to_bitmask() & n.live;
        if hit == 0 {
            continue;
        }
        let t0 = t0.to_array();
        // The met children, far to near onto the stack; the nearest is walked next.
        let mut met = [(0f32, 0usize); 4];
        let mut m = 0;
        for lane in 0..4 {
            if hit >> lane & 1 == 1 {
                met[m] = (t0[lane], lane);
                m += 1;
            }
        }
        met[..m].sort_unstable_by(|a, b| b.0.total_cmp(&a.0));
        for &(t, lane) in &met[..m - 1] {
            stack[top] = (n.index[lane], t, n.count[lane]);
            top += 1;
        }
        let lane = met[m - 1].1;
        next = Some((n.index[lane], n.count[lane]));
    }
}
