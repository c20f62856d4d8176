//! Triangles in structure-of-arrays layout, in BVH leaf order, and the watertight
//! ray–triangle test shared by the single-ray and the packet kernels.

use crate::math::lanes::{F32s, Mask, Vec3s, LANES};
use glam::Vec3;

/// Triangle vertices as nine contiguous `f32` columns, ordered so that every BVH leaf is a
/// contiguous range. Each column is padded with `LANES` copies of a degenerate triangle so
/// that a lane-wide load at any leaf start stays in bounds.
///
/// Invariant: `prim[i]` is the index of row `i` in the caller's input triangle list.
#[derive(Clone, Debug, Default)]
pub struct TriangleSoa {
    pub p0: [Vec<f32>; 3],
    pub p1: [Vec<f32>; 3],
    pub p2: [Vec<f32>; 3],
    pub prim: Vec<i32>,
    len: usize,
}

impl TriangleSoa {
    /// Rows of `tris` in the order `order` (indices into `tris`).
    pub fn gather(tris: &[[Vec3; 3]], order: impl Iterator<Item = u32>) -> Self {
        let mut s = TriangleSoa::default();
        for i in order {
            let t = &tris[i as usize];
            s.push_row(t, i as i32);
        }
        s.len = s.prim.len();
        for _ in 0..LANES {
            s.push_row(&[Vec3::ZERO; 3], -1);
        }
        s
    }

    fn push_row(&mut self, t: &[Vec3; 3], id: i32) {
        for a in 0..3 {
            self.p0[a].push(t[0][a]);
            self.p1[a].push(t[1][a]);
            self.p2[a].push(t[2][a]);
        }
        self.prim.push(id);
    }

    /// Number of real (unpadded) rows.
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// `LANES` triangles starting at row `i`, as lanes.
    #[inline(always)]
    pub fn load_lanes(&self, i: usize) -> [Vec3s; 3] {
        use crate::math::lanes::load;
        let v = |c: &[Vec<f32>; 3]| Vec3s::new(load(&c[0], i), load(&c[1], i), load(&c[2], i));
        [v(&self.p0), v(&self.p1), v(&self.p2)]
    }

    /// Row `i` splatted into every lane.
    #[inline(always)]
    pub fn splat_row(&self, i: usize) -> [Vec3s; 3] {
        let s = |c: &[Vec<f32>; 3]| {
            Vec3s::new(
                F32s::splat(c[0][i]),
                F32s::splat(c[1][i]),
                F32s::splat(c[2][i]),
            )
        };
        [s(&self.p0), s(&self.p1), s(&self.p2)]
    }
}

/// Result of [`intersect_lanes`]: per lane, whether the ray hits within `(tnear, tfar)`, and
/// the hit's t and barycentrics.
pub struct LaneHits {
    pub mask: Mask,
    pub t: F32s,
    pub u: F32s,
    pub v: F32s,
}

/// Watertight ray–triangle test in Plücker form (as Embree's robust mode), lane by lane:
/// either the rays or the triangles (or both) vary across lanes.
///
/// With `v_k = p_k − o` the vertices relative to the ray origin, the edge functions are
/// `U = ((v2 − v0) × (v2 + v0))·d`, `V = ((v0 − v1) × (v0 + v1))·d`,
/// `W = ((v1 − v2) × (v1 + v2))·d`. A shared edge is evaluated from the same two vertices in
/// the same arithmetic by both of its triangles, only with the operands of the subtraction
/// swapped, so its value is exactly negated: no ray slips between two triangles, and a ray
/// through a shared vertex or edge hits at least one of them. Zero counts as inside.
///
/// `U + V + W = 2 N·d` with `N = (p1 − p0) × (p2 − p0)`, so `u = U / (U+V+W)` and
/// `v = V / (U+V+W)` are the barycentrics of p1 and p2, and `t = N·v0 / N·d`.
#[inline(always)]
pub fn intersect_lanes(
    o: &Vec3s,
    d: &Vec3s,
    tri: &[Vec3s; 3],
    tnear: F32s,
    tfar: F32s,
) -> LaneHits {
    let v0 = tri[0] - *o;
    let v1 = tri[1] - *o;
    let v2 = tri[2] - *o;
    let e0 = v2 - v0;
    let e1 = v0 - v1;
    let e2 = v1 - v2;
    let uu = e0.cross(v2 + v0).dot(*d);
    let vv = e1.cross(v0 + v1).dot(*d);
    let ww = e2.cross(v1 + v2).dot(*d);
    let zero = F32s::splat(0.0);
    let min_uvw = uu.min(vv).min(ww);
    let max_uvw = uu.max(vv).max(ww);
    let inside = min_uvw.simd_ge(zero) | max_uvw.simd_le(zero);
    let n = e0.cross(e1);
    let den = n.dot(*d);
    let tn = n.dot(v0);
    let t = tn / den;
    let sum = uu + vv + ww;
    let inv_sum = F32s::splat(1.0) / sum;
    let mask = inside & den.simd_ne(zero) & t.simd_ge(tnear) & t.simd_le(tfar);
    LaneHits {
        mask,
        t,
        u: (uu * inv_sum).min(F32s::splat(1.0)).max(zero),
        v: (vv * inv_sum).min(F32s::splat(1.0)).max(zero),
    }
}

/// Scalar version of [`intersect_lanes`] for one ray and one triangle (tests and tools):
/// `Some((t, u, v))` on a hit in `[tnear, tfar]`.
pub fn intersect_one(
    o: Vec3,
    d: Vec3,
    p: &[Vec3; 3],
    tnear: f32,
    tfar: f32,
) -> Option<(f32, f32, f32)> {
    let h = intersect_lanes(
        &Vec3s::splat(o),
        &Vec3s::splat(d),
        &[Vec3s::splat(p[0]), Vec3s::splat(p[1]), Vec3s::splat(p[2])],
        F32s::splat(tnear),
        F32s::splat(tfar),
    );
    if h.mask.to_bitmask() & 1 == 1 {
        Some((h.t.as_array()[0], h.u.as_array()[0], h.v.as_array()[0]))
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TRI: [Vec3; 3] = [
        Vec3::new(0.0, 0.0, 0.0),
        Vec3::new(1.0, 0.0, 0.0),
        Vec3::new(0.0, 1.0, 0.0),
    ];

    #[test]
    fn known_hit_gives_t_and_embree_barycentrics() {
        let o = Vec3::new(0.25, 0.5, 2.0);
        let (t, u, v) =
            intersect_one(o, Vec3::new(0.0, 0.0, -2.0), &TRI, 0.0, f32::INFINITY).unwrap();
        assert!(
            (t - 1.0).abs() < 1e-6,
            "t in units of the unnormalised direction"
        );
        assert!((u - 0.25).abs() < 1e-6 && (v - 0.5).abs() < 1e-6);
        let p = (1.0 - u - v) * TRI[0] + u * TRI[1] + v * TRI[2];
        assert!((p - Vec3::new(0.25, 0.5, 0.0)).length() < 1e-6);
        // Both faces hit (no culling).
        assert!(intersect_one(Vec3::new(0.25, 0.5, -2.0), Vec3::Z, &TRI, 0.0, 10.0).is_some());
    }

    #[test]
    fn misses_outside_and_beyond_interval() {
        let d = Vec3::new(0.0, 0.0, -1.0);
        assert!(intersect_one(Vec3::new(0.6, 0.6, 1.0), d, &TRI, 0.0, 10.0).is_none());
        assert!(intersect_one(Vec3::new(0.2, 0.2, 1.0), d, &TRI, 0.0, 0.5).is_none());
        assert!(intersect_one(Vec3::new(0.2, 0.2, 1.0), d, &TRI, 1.5, 10.0).is_none());
        // Parallel to the plane.
        assert!(intersect_one(Vec3::new(0.2, 0.2, 0.0), Vec3::X, &TRI, 0.0, 10.0).is_none());
    }

    /// A square cut into four triangles around its centre: rays aimed exactly at the shared
    /// centre vertex and at points of the shared spokes all hit one of the triangles.
    #[test]
    fn shared_edges_and_vertices_never_leak() {
        let c = Vec3::new(0.5, 0.5, 0.0);
        let rim = [Vec3::ZERO, Vec3::X, Vec3::new(1.0, 1.0, 0.0), Vec3::Y];
        let fan: Vec<[Vec3; 3]> = (0..4).map(|k| [c, rim[k], rim[(k + 1) % 4]]).collect();
        let mut rng = crate::math::rng::SplitMix(7);
        for k in 0..4000 {
            let s = rng.next_f32();
            let target = match k % 2 {
                0 => c,
                _ => c + (rim[k / 2 % 4] - c) * s,
            };
            let o = Vec3::new(
                rng.next_f32() * 4.0 - 2.0,
                rng.next_f32() * 4.0 - 2.0,
                (1.0 + rng.next_f32() * 3.0) * if k % 3 == 0 { -1.0 } else { 1.0 },
            );
            let d = target - o;
            let h = fan
                .iter()
                .find_map(|t| intersect_one(o, d, t, 0.0, f32::INFINITY));
            let (t, _, _) = h.unwrap_or_else(|| panic!("ray {o:?} -> {target:?} slipped through"));
            assert!((t - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn degenerate_triangle_is_never_hit() {
        let z = [Vec3::ZERO, Vec3::X, Vec3::X * 2.0];
        assert!(intersect_one(Vec3::new(0.5, 0.0, 1.0), -Vec3::Z, &z, 0.0, 10.0).is_none());
        let p = [Vec3::ONE; 3];
        assert!(intersect_one(Vec3::new(1.0, 1.0, 2.0), -Vec3::Z, &p, 0.0, 10.0).is_none());
    }
}
