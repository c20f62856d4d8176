//! The watertight ray–triangle test (Woop, Benthin and Wald 2013), the one kernel that the
//! single-ray and packet walks share, and the f64 refinement of the barycentrics of a hit.

use crate::math::lanes::{bits, F32s, Lanes, Mask, Vec3s, LANES};

use glam::Vec3;
use wide::f64x8;

/// The nearest barycentrics inside the triangle (clamped, then scaled onto `u + v <= 1`): a
/// ray accepted at an edge may cross the plane a rounding error outside it.
pub fn onto_triangle(u: f64, v: f64) -> (f64, f64) {
    let (u, v) = (u.clamp(0.0, 1.0), v.clamp(0.0, 1.0));
    if u + v > 1.0 {
        (u / (u + v), v / (u + v))
    } else {
        (u, v)
    }
}

/// Rays prepared for the watertight test (Woop, Benthin and Wald 2013): per lane the axis
/// `kz` of the largest direction component, `kx`, `ky` the next two (swapped when `d[kz] < 0`
/// to keep the winding), and the shear `S = (d[kx]/d[kz], d[ky]/d[kz], 1/d[kz])` that maps the
/// ray onto the +z axis. Each axis choice is held as two masks: "is x", "is y". When every
/// lane has the same axes (coherent packets, single rays) `perm` holds them and the
/// per-lane selects are skipped.
#[derive(Clone, Copy)]
pub struct ShearedRays {
    pub o: Vec3s,
    sx: F32s,
    sy: F32s,
    sz: F32s,
    kx: [Mask; 2],
    ky: [Mask; 2],
    kz: [Mask; 2],
    perm: Option<[u8; 3]>,
}

#[inline(always)]
fn pick(v: &Vec3s, k: &[Mask; 2]) -> F32s {
    k[0].select(v.x, k[1].select(v.y, v.z))
}

#[inline(always)]
fn comp(v: &Vec3s, k: u8) -> F32s {
    match k {
        0 => v.x,
        1 => v.y,
        _ => v.z,
    }
}

impl ShearedRays {
    /// Per-lane setup from origins and directions. Lanes with a zero direction get a
    /// harmless shear and must be masked by the caller.
    #[inline(always)]
    pub fn new(o: Vec3s, d: &Vec3s) -> Self {
        let (ax, ay, az) = (d.x.abs(), d.y.abs(), d.z.abs());
        let kz0 = ax.simd_gt(ay) & ax.simd_gt(az);
        let kz1 = !ax.simd_gt(ay) & ay.simd_gt(az);
        let kz2 = !(kz0 | kz1);
        let kz = [kz0, kz1];
        let dkz = pick(d, &kz);
        let sw = dkz.simd_lt(F32s::splat(0.0));
        let kx = [(kz2 & !sw) | (kz1 & sw), (kz0 & !sw) | (kz2 & sw)];
        let ky = [(kz1 & !sw) | (kz2 & sw), (kz2 & !sw) | (kz0 & sw)];
        let one = F32s::splat(1.0);
        let dz = dkz.simd_eq(F32s::splat(0.0)).select(one, dkz);
        let perm = Self::uniform(&kx, &ky, &kz);
        Self {
            o,
            sx: pick(d, &kx) / dz,
            sy: pick(d, &ky) / dz,
            sz: one / dz,
            kx,
            ky,
            kz,
            perm,
        }
    }

    /// The axes as indices when every lane agrees.
    fn uniform(kx: &[Mask; 2], ky: &[Mask; 2], kz: &[Mask; 2]) -> Option<[u8; 3]> {
        let all = (1u32 << LANES) - 1;
        let idx = |k: &[Mask; 2]| -> Option<u8> {
            let (b0, b1) = (bits(k[0]), bits(k[1]));
            match (b0, b1) {
                (b, 0) if b == all => Some(0),
                (0, b) if b == all => Some(1),
                (0, 0) => Some(2),
                _ => None,
            }
        };
        Some([idx(kx)?, idx(ky)?, idx(kz)?])
    }

    /// Lane `l` as scalars: origin, axes `[kx, ky, kz]` and shear `[sx, sy, sz]`.
    #[inline(always)]
    pub fn lane(&self, l: usize) -> ([f32; 3], [usize; 3], [f32; 3]) {
        let axis = |k: &[Mask; 2]| {
            if bits(k[0]) >> l & 1 == 1 {
                0
            } else if bits(k[1]) >> l & 1 == 1 {
                1
            } else {
                2
            }
        };
        let o = self.o.lane(l).to_array();
        // Read in place: an array of the three registers would copy them first.
        let s = [
            self.sx.as_array()[l],
            self.sy.as_array()[l],
            self.sz.as_array()[l],
        ];
        (o, [axis(&self.kx), axis(&self.ky), axis(&self.kz)], s)
    }

    /// Vertex relative to the origin, permuted and sheared: `(x, y, z_unscaled)`.
    #[inline(always)]
    fn transform(&self, p: &Vec3s) -> (F32s, F32s, F32s) {
        let a = *p - self.o;
        let (ax, ay, az) = match self.perm {
            Some(k) => (comp(&a, k[0]), comp(&a, k[1]), comp(&a, k[2])),
            None => (pick(&a, &self.kx), pick(&a, &self.ky), pick(&a, &self.kz)),
        };
        (ax - self.sx * az, ay - self.sy * az, az)
    }
}

/// Recomputes in f64 the edge functions `[U, V, W]` of the lanes in `zeros` (those whose
/// f32 value is exactly zero), from the sheared 2D vertices `a, b, c` (`[x lanes, y lanes]`).
#[cold]
pub fn exact_zero_edges<const N: usize>(
    zeros: u32,
    a: &[[f32; N]; 2],
    b: &[[f32; N]; 2],
    c: &[[f32; N]; 2],
    uvw: [&mut [f32; N]; 3],
) {
    let [u, v, w] = uvw;
    let mut m = zeros;
    while m != 0 {
        let l = m.trailing_zeros() as usize;
        m &= m - 1;
        u[l] = edge_f64(c[0][l], c[1][l], b[0][l], b[1][l]);
        v[l] = edge_f64(a[0][l], a[1][l], c[0][l], c[1][l]);
        w[l] = edge_f64(b[0][l], b[1][l], a[0][l], a[1][l]);
    }
}

/// The 2D edge function `b.x·a.y − b.y·a.x` in f64 (exact products, so the sign is exact),
/// used where the f32 value is exactly zero.
#[inline(never)]
pub fn edge_f64(bx: f32, by: f32, ax: f32, ay: f32) -> f32 {
    let e = bx as f64 * ay as f64 - by as f64 * ax as f64;
    e as f32
}

/// The sheared vertices of a triangle per lane: `(x, y, z)` of A, B and C in the ray's
/// frame, where the ray is the +z axis (`ShearedRays::transform`, or the single-ray setup
/// in `traverse::single`).
pub type ShearedTri<T> = [(T, T, T); 3];

/// What [`watertight`] finds per lane: the lane mask of hits, their t and barycentrics.
pub struct TriHits<T> {
    pub mask: T,
    pub t: T,
    pub u: T,
    pub v: T,
}

/// The watertight ray–triangle test (Woop, Benthin and Wald, JCGT 2013), the one kernel of
/// the project, over any lane type: lane `i` tests the triangle `tri` (sheared into its
/// ray's frame) against `[tnear, tfar]`. The single-ray walk runs it on `f32x8` (one ray,
/// eight rows of a block), the packets on [`F32s`] (one row, a packet of rays).
///
/// Every vertex is moved into the ray's sheared frame by the same operations whichever
/// triangle it belongs to; the 2D edge functions `U = C×B`, `V = A×C`, `W = B×A` are then
/// exact in sign (rounding is monotonic, and an exactly-zero f32 result is recomputed in
/// f64). The edge tests are thus exact predicates on one fixed planar point set: a ray can
/// slip through no shared edge and no shared vertex. Zero counts as inside.
///
/// Embree's convention: `u = V/(U+V+W)` weighs p1 and `v = W/(U+V+W)` weighs p2;
/// `t = (U·Az + V·Bz + W·Cz)·Sz / (U+V+W)`.
///
/// `active`: the lanes whose result matters (bit i = lane i); only they get the f64
/// recomputation of exactly-zero edge functions (padding rows are all-zero triangles), and
/// when none of them hits, nothing is divided and the mask is all false.
#[inline(always)]
#[must_use]
pub fn watertight<T: Lanes<N>, const N: usize>(
    tri: &ShearedTri<T>,
    sz: T,
    tnear: T,
    tfar: T,
    active: u32,
) -> TriHits<T> {
    let [(ax, ay, az), (bx, by, bz), (cx, cy, cz)] = *tri;
    // Step 1: the edge functions, exact in sign.
    let mut u = cx * by - cy * bx;
    let mut v = ax * cy - ay * cx;
    let mut w = bx * ay - by * ax;
    let zero = T::splat(0.0);
    let zeros = (u.simd_eq(zero) | v.simd_eq(zero) | w.simd_eq(zero)).to_bitmask() & active;
    if zeros != 0 {
        let (mut ua, mut va, mut wa) = (u.to_array(), v.to_array(), w.to_array());
        let a2 = [ax.to_array(), ay.to_array()];
        let b2 = [bx.to_array(), by.to_array()];
        let c2 = [cx.to_array(), cy.to_array()];
        exact_zero_edges(zeros, &a2, &b2, &c2, [&mut ua, &mut va, &mut wa]);
        u = T::from_array(ua);
        v = T::from_array(va);
        w = T::from_array(wa);
    }
    // Step 2: inside when no edge function has a sign opposite to another's.
    let neg = u.simd_lt(zero) | v.simd_lt(zero) | w.simd_lt(zero);
    let pos = u.simd_gt(zero) | v.simd_gt(zero) | w.simd_gt(zero);
    let det = u + v + w;
    let tt = (u * az + v * bz + w * cz) * sz;
    // Step 3: the interval without dividing: sign(det)·T against tnear·|det| and
    // tfar·|det|; the division runs only when some lane hits.
    let sign = det & T::splat(-0.0);
    let (ts, adet) = (tt ^ sign, det.abs());
    let mask =
        !(neg & pos) & det.simd_ne(zero) & ts.simd_ge(tnear * adet) & ts.simd_le(tfar * adet);
    if mask.to_bitmask() & active == 0 {
        return TriHits {
            mask: zero,
            t: zero,
            u: zero,
            v: zero,
        };
    }
    // Step 4: t and barycentrics. tnear·|det| can underflow to 0 (tiny tnear, tiny det),
    // and products of huge coordinates overflow: the divided t decides, and must be finite.
    let inv = T::splat(1.0) / det;
    let t = tt * inv;
    TriHits {
        mask: mask & t.simd_ge(tnear) & t.simd_le(tfar) & t.is_finite(),
        t,
        u: v * inv,
        v: w * inv,
    }
}

/// The packet form of [`watertight`]: one triangle (splatted) against the packet's rays.
#[inline(always)]
pub fn intersect_lanes(
    r: &ShearedRays,
    tri: &[Vec3s; 3],
    tnear: F32s,
    tfar: F32s,
    active: u32,
) -> TriHits<F32s> {
    let sheared = [
        r.transform(&tri[0]),
        r.transform(&tri[1]),
        r.transform(&tri[2]),
    ];
    watertight(&sheared, r.sz, tnear, tfar, active)
}

/// The final hit `(t, u, v)` recomputed in f64 from the ray and the triangle
/// (Möller–Trumbore: t from the plane, the barycentrics moved onto the triangle, t kept in
/// `[tnear, tfar]`). Once per hit ray, after traversal: the f32 values of the sheared test
/// lose digits when the origin is far from a small triangle (their error grows as
/// distance / triangle size × 2⁻²⁴), and its t on slivers (the teapot's lid pole: two
/// vertices 4·10⁻⁷ apart) was up to 958 ulps of the neighbourhood off the triangle's plane
/// (`check`'s exact referee; 6 after this stage). [`refine_bary8`] computes the same, bit
/// for bit, eight hits at a time.
#[inline]
#[must_use]
pub fn refine_hit(
    o: Vec3,
    d: Vec3,
    p: &[Vec3; 3],
    range: (f32, f32),
    fallback: (f32, f32, f32),
) -> (f32, f32, f32) {
    let f = |q: Vec3| [q.x as f64, q.y as f64, q.z as f64];
    let (tn, tf) = (range.0 as f64, range.1 as f64);
    match mt_f64(f(o), f(d), [f(p[0]), f(p[1]), f(p[2])], tn, tf) {
        Some((t, u, v)) => (t as f32, u as f32, v as f32),
        None => fallback,
    }
}

/// The f64 Möller–Trumbore numerators of [`refine_hit`] over any lane type `T` (f64 or
/// f64x8): `(u·det, v·det, t·det, det)`. Written once so that the scalar and the SIMD
/// version perform the same operations in the same order.
#[inline(always)]
fn mt<T>(o: [T; 3], d: [T; 3], p: [[T; 3]; 3]) -> (T, T, T, T)
where
    T: Copy + std::ops::Add<Output = T> + std::ops::Sub<Output = T> + std::ops::Mul<Output = T>,
{
    let sub = |a: [T; 3], b: [T; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let cross = |a: [T; 3], b: [T; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let dot = |a: [T; 3], b: [T; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let (e1, e2) = (sub(p[1], p[0]), sub(p[2], p[0]));
    let pv = cross(d, e2);
    let det = dot(e1, pv);
    let tv = sub(o, p[0]);
    let qv = cross(tv, e1);
    (dot(tv, pv), dot(d, qv), dot(e2, qv), det)
}

/// Scalar [`mt`], divided by det: `(u, v)` moved onto the triangle and `t` clamped to
/// `[tnear, tfar]`, or `None` where det is unusable (zero, or not finite).
#[inline]
fn mt_f64(o: [f64; 3], d: [f64; 3], p: [[f64; 3]; 3], tn: f64, tf: f64) -> Option<(f64, f64, f64)> {
    let (nu, nv, nt, det) = mt(o, d, p);
    let inv = 1.0 / det;
    let t = nt * inv;
    if det == 0.0 || !det.is_finite() || !t.is_finite() {
        return None;
    }
    let (u, v) = onto_triangle(nu * inv, nv * inv);
    Some((t.clamp(tn, tf), u, v))
}

/// [`refine_hit`] for eight hits in f64 lanes: rays `o`, `d`, their intervals `range` and
/// triangles `p` by lane (`p[vertex][axis]`), `fallback` `(t, u, v)` where the determinant
/// is unusable. Lanes past the real hits may hold anything; their results are ignored.
#[inline]
pub fn refine_bary8(
    o: [f64x8; 3],
    d: [f64x8; 3],
    p: [[f64x8; 3]; 3],
    range: ([f32; 8], [f32; 8]),
    fallback: ([f32; 8], [f32; 8], [f32; 8]),
) -> ([f32; 8], [f32; 8], [f32; 8]) {
    let wide = |f: [f32; 8]| f64x8::new(f.map(f64::from));
    let (t, u, v) = refine_bary8_lanes(
        o,
        d,
        p,
        (wide(range.0), wide(range.1)),
        (wide(fallback.0), wide(fallback.1), wide(fallback.2)),
    );
    let narrow = |x: f64x8| x.to_array().map(|x| x as f32);
    (narrow(t), narrow(u), narrow(v))
}

/// [`refine_bary8`] kept in lanes for the packet kernels: the interval and the fallback
/// come as f32 values widened to f64 (exact), and the result is f64 lanes whose rounding to
/// f32 is the refined hit (or the fallback again, exactly), so the caller narrows in
/// registers instead of lane by lane through memory.
#[inline(always)]
pub fn refine_bary8_lanes(
    o: [f64x8; 3],
    d: [f64x8; 3],
    p: [[f64x8; 3]; 3],
    range: (f64x8, f64x8),
    fallback: (f64x8, f64x8, f64x8),
) -> (f64x8, f64x8, f64x8) {
    let (nu, nv, nt, det) = mt(o, d, p);
    let (zero, one) = (f64x8::splat(0.0), f64x8::splat(1.0));
    let inv = one / det;
    let t = nt * inv;
    let ok = det.simd_ne(zero) & det.is_finite() & t.is_finite();
    let t = t.max(range.0).min(range.1);
    // onto_triangle: clamp to [0, 1], then scale onto u + v <= 1.
    let u = (nu * inv).clamp(zero, one);
    let v = (nv * inv).clamp(zero, one);
    let s = u + v;
    let over = s.simd_gt(one);
    // Rarely any lane lies past the far edge: skip the two divisions then (each f64x8
    // division costs as much as the rest of the refinement).
    let (u, v) = if over.any() {
        (over.select(u / s, u), over.select(v / s, v))
    } else {
        (u, v)
    };
    (
        ok.select(t, fallback.0),
        ok.select(u, fallback.1),
        ok.select(v, fallback.2),
    )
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
    let r = ShearedRays::new(Vec3s::splat(o), &Vec3s::splat(d));
    let h = intersect_lanes(
        &r,
        &[Vec3s::splat(p[0]), Vec3s::splat(p[1]), Vec3s::splat(p[2])],
        F32s::splat(tnear),
        F32s::splat(tfar),
        1,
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
    fn eight_lane_refinement_is_bit_identical_to_the_scalar_one() {
        let mut r = crate::math::rng::SplitMix(17);
        let v3 = |r: &mut crate::math::rng::SplitMix, s: f32| {
            Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * s - s / 2.0
        };
        let mut checked = 0;
        for round in 0..400 {
            let scale = [1e-4, 1.0, 1e4][round % 3];
            let mut rays = Vec::new();
            let mut tris = Vec::new();
            for l in 0..8 {
                let p0 = v3(&mut r, scale);
                let mut t = [p0, p0 + v3(&mut r, scale), p0 + v3(&mut r, scale)];
                if l == 3 {
                    t[2] = t[0]; // e2 = 0, so det = 0: the fallback must come back
                }
                let o = v3(&mut r, scale * 4.0);
                // Aim near the triangle, sometimes outside it (clamping, u + v > 1).
                let target =
                    t[0] + (t[1] - t[0]) * r.next_f32() * 1.4 + (t[2] - t[0]) * r.next_f32() * 0.6;
                rays.push((o, target - o));
                tris.push(t);
            }
            let fb = (
                std::array::from_fn(|l| l as f32 * 0.5),
                std::array::from_fn(|l| l as f32 * 0.1),
                std::array::from_fn(|l| l as f32 * 0.01),
            );
            // Lane 5's interval ends before the triangle: its t is clamped to 0.5.
            let range = (
                [0.0; 8],
                std::array::from_fn(|l| if l == 5 { 0.5 } else { f32::INFINITY }),
            );
            let lanes = |f: &dyn Fn(usize) -> f32| f64x8::new(std::array::from_fn(|l| f(l) as f64));
            let o = [0, 1, 2].map(|a| lanes(&|l| rays[l].0[a]));
            let d = [0, 1, 2].map(|a| lanes(&|l| rays[l].1[a]));
            let p = [0, 1, 2].map(|v| [0, 1, 2].map(|a| lanes(&|l| tris[l][v][a])));
            let (t8s, u8s, v8s) = refine_bary8(o, d, p, range, fb);
            for l in 0..8 {
                let (t, u, v) = refine_hit(
                    rays[l].0,
                    rays[l].1,
                    &tris[l],
                    (range.0[l], range.1[l]),
                    (fb.0[l], fb.1[l], fb.2[l]),
                );
                assert_eq!(
                    (t.to_bits(), u.to_bits(), v.to_bits()),
                    (t8s[l].to_bits(), u8s[l].to_bits(), v8s[l].to_bits()),
                    "lane {l} round {round}"
                );
                if l == 5 {
                    assert!(t <= 0.5, "clamped to tfar: {t}");
                }
                assert!(
                    (0.0..=1.0).contains(&u) && (0.0..=1.0).contains(&v) && u + v <= 1.0 + 1e-6
                );
                checked += 1;
            }
            assert_eq!(
                (t8s[3], u8s[3], v8s[3]),
                (fb.0[3], fb.1[3], fb.2[3]),
                "degenerate lane keeps its fallback"
            );
        }
        assert_eq!(checked, 3200);
    }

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
