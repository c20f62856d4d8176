//! Rays against bicubic sub-patches themselves: the root finder of the direct mode.
//!
//! A ray `o + t d` is turned into its own frame, `x = e₁ · (P − o)`, `y = e₂ · (P − o)`,
//! `z = d · (P − o) / |d|²`, with `e₁, e₂` orthonormal and perpendicular to `d`: the ray is
//! the z axis, and a hit is a root of the two bicubics `x(s, t) = y(s, t) = 0` (Kajiya's
//! and Nishita's formulation), at ray parameter `z(s, t)`. In f64 throughout:
//!
//! - a sub-patch whose control-point box (convex hull property) keeps `(0, 0)` out in x or
//!   y, or lies outside `[tnear, best]` in z, has no root that matters;
//! - a sub-patch with no silhouette for this ray (`d · N` of one sign over it, from its
//!   normal cone, [`crate::geometry::subpatch::NormalCone`], or from the 144 products of
//!   its derivative differences) maps one-to-one onto the plane; Newton's method from its
//!   centre (2 × 2, quadratic) finds its root, or leaves its domain where it has none;
//! - otherwise (a silhouette runs through it, or Newton did not settle) it is cut in
//!   halves by de Casteljau and each is tried, nearest box first, until the pieces are
//!   one-sided or smaller than the f64 rounding of the frame, whose centre is then the
//!   root (halved along the direction it spans more of, so that the wedges at a pole do
//!   not multiply). Two roots that straddle a silhouette a hair apart are told apart this way,
//!   where a tessellation answers by its chords.

use crate::geometry::subpatch::{
    differences, eval_grid, hull_box, split_u, split_v, Grid, GridLanes,
};
use glam::{DVec3, Vec3};

/// Newton steps at most on one piece (one-sided pieces settle in 3–5 from the centre).
const NEWTON_STEPS: usize = 12;
/// Halvings at most below a sub-patch: 2⁻⁴⁰ of its size in each direction is below f64's
/// rounding of the frame (the tiny-piece test ends the descent first).
const MAX_DEPTH: u32 = 80;
/// Pieces one ray may try in its search, whatever happens (a bound on the work of a ray
/// that grazes a surface along its length).
const PIECE_BUDGET: u32 = 100_000;
/// How far outside its piece's `[0, 1]²` a converged root may lie and still count
/// (rounding at the seams between pieces and patches: both sides then answer).
const SLACK: f64 = 1e-9;

/// The ray's frame (module docs).
#[derive(Clone, Copy, Debug)]
pub struct RayFrame {
    o: DVec3,
    e1: DVec3,
    e2: DVec3,
    /// `d / |d|²`: the z coordinate is the ray parameter.
    dz: DVec3,
    /// `d / |d|`.
    pub unit: DVec3,
    /// `|d|`, to turn z (a ray parameter) into a distance.
    len: f64,
}

impl RayFrame {
    /// Whether the sub-patch `lanes` may meet the ray: its control points' box, seen along
    /// the ray, holds the ray (to within `1e-13` of `scale`, the frame's rounding).
    #[inline]
    pub fn may_meet(&self, lanes: &GridLanes, scale: f64) -> bool {
        lanes.spans_ray(self.o, self.e1, self.e2, scale * 1e-13)
    }
}

impl RayFrame {
    pub fn new(org: Vec3, dir: Vec3) -> RayFrame {
        let d = dir.as_dvec3();
        let len = d.length();
        let unit = d / len;
        // Duff et al., "Building an Orthonormal Basis, Revisited" (JCGT 2017).
        let sign = 1f64.copysign(unit.z);
        let a = -1.0 / (sign + unit.z);
        let b = unit.x * unit.y * a;
        let e1 = DVec3::new(1.0 + sign * unit.x * unit.x * a, sign * b, -sign * unit.x);
        let e2 = DVec3::new(b, sign + unit.y * unit.y * a, -unit.y);
        RayFrame {
            o: org.as_dvec3(),
            e1,
            e2,
            dz: d / (len * len),
            unit,
            len,
        }
    }

    /// A grid of world points in this frame.
    #[inline]
    pub fn grid(&self, g: &Grid) -> Grid {
        g.map(|p| {
            let q = p - self.o;
            DVec3::new(self.e1.dot(q), self.e2.dot(q), self.dz.dot(q))
        })
    }
}

/// A root: its ray parameter and its parameters `(s, t)` on the sub-patch, in `[0, 1]²`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Root {
    pub z: f64,
    pub s: f64,
    pub t: f64,
}

/// The search over one ray's sub-patches: the span still open, the best root so far.
#[derive(Clone, Copy, Debug)]
pub struct Search {
    pub tnear: f64,
    /// Roots beyond this are not wanted (the ray's tfar, then the nearest root found).
    pub tmax: f64,
    /// Any root will do (occlusion): stop at the first.
    pub any: bool,
    pub found: Option<Root>,
    /// Pieces tried (the counter of a profile: one-sided pieces cost one each).
    pub pieces: u32,
}

impl Search {
    pub fn new(tnear: f32, tfar: f32, any: bool) -> Search {
        Search {
            tnear: tnear as f64,
            tmax: tfar as f64,
            any,
            found: None,
            pieces: 0,
        }
    }
    fn done(&self) -> bool {
        self.any && self.found.is_some()
    }
}

/// The nearest root in `s` of the sub-patch `c` (in the ray's frame, [`RayFrame::grid`]),
/// `one_sided` if its normal cone already says the ray sees no silhouette in it; `len` is
/// the ray's `|d|`.
pub fn nearest_root(c: &Grid, one_sided: bool, frame: &RayFrame, s: &mut Search) {
    // The frame's rounding: a few ulps of the largest coordinate, as a distance.
    let scale = c.iter().fold(0.0f64, |m, p| {
        m.max(p.x.abs()).max(p.y.abs()).max((p.z * frame.len).abs())
    });
    let eps = scale * 1e-13 + f64::MIN_POSITIVE;
    solve(c, [0.0, 1.0, 0.0, 1.0], 0, one_sided, (eps, frame.len), s);
}

/// The root of a one-sided sub-patch by Newton from a hint: the parameters `(s, t)` where
/// the previous ray of a stream met it (camera rays of neighbouring pixels meet the same
/// sub-patch a little apart; Newton settles in two steps from there), inside it and in
/// `s`'s span; `None` says nothing either way.
pub fn hinted_root(
    lanes: &GridLanes,
    o: DVec3,
    d: DVec3,
    (hs, ht): (f64, f64),
    s: &Search,
) -> Option<Root> {
    let (q, _, _) = lanes.eval(hs, ht);
    let z = d.dot(q - o) / d.length_squared();
    let tol = q.abs().max_element().max(o.abs().max_element()) * 1e-12 + f64::MIN_POSITIVE;
    match newton3(lanes, o, d, (hs, ht, z), tol) {
        Some(((u, v), z)) if inside((u, v)) && z >= s.tnear && z <= s.tmax => Some(Root {
            z,
            s: u.clamp(0.0, 1.0),
            t: v.clamp(0.0, 1.0),
        }),
        _ => None,
    }
}

/// The fast path of a sub-patch the ray sees no silhouette in (its normal cone says so):
/// Newton's method on `Q(s, t) = o + z d` in world space (3 × 3, Cramer's rule), from the
/// ray's hit on the plane of the corner triangle it meets (two iterations settle it on most
/// rays), no frame and no hull. One-sided, the sub-patch holds one root at most; settling
/// outside it twice (from the plane's start, then from the sub-patch's point nearest
/// where it settled) says it has none. Returns whether it decided: `false` leaves the
/// sub-patch to [`nearest_root`].
pub fn one_sided_root(g: &Grid, lanes: &GridLanes, o: DVec3, d: DVec3, s: &mut Search) -> bool {
    let scale = [g[0], g[3], g[12], g[15], o]
        .iter()
        .fold(0.0f64, |m, p| m.max(p.abs().max_element()));
    let tol = scale * 1e-12 + f64::MIN_POSITIVE;
    let start = planar_start(g, o, d);
    let whole = [0.0, 1.0, 0.0, 1.0];
    match newton3(lanes, o, d, start, tol) {
        Some((st, z)) if inside(st) => accept(z, st, whole, s),
        Some(((u, v), z)) => {
            match newton3(lanes, o, d, (u.clamp(0.0, 1.0), v.clamp(0.0, 1.0), z), tol) {
                Some((st, z)) if inside(st) => accept(z, st, whole, s),
                Some(_) => {}
                None => return false,
            }
        }
        None => return false,
    }
    true
}

/// `(s, t, z)` where the ray meets the plane of the corner triangle `P00 P30 P33` (s, t as
/// its barycentrics give them) if it meets that triangle, else of `P00 P33 P03`; the
/// centre if neither plane faces the ray.
fn planar_start(g: &Grid, o: DVec3, d: DVec3) -> (f64, f64, f64) {
    let (p00, p30, p33, p03) = (g[0], g[12], g[15], g[3]);
    let first = moller(p00, p30, p33, o, d);
    if let Some((b1, b2, z)) = first {
        if b1 >= 0.0 && b2 >= 0.0 && b1 + b2 <= 1.0 {
            return (b1 + b2, b2, z);
        }
    }
    match (moller(p00, p33, p03, o, d), first) {
        (Some((b1, b2, z)), _) => (b1, b1 + b2, z),
        (None, Some((b1, b2, z))) => (b1 + b2, b2, z),
        (None, None) => (0.5, 0.5, d.dot(g[5] - o) / d.length_squared()),
    }
}

/// The ray's plane barycentrics `(b1, b2)` and parameter against the triangle `a b c`,
/// unclamped (Möller and Trumbore), `None` for a plane parallel to the ray.
fn moller(a: DVec3, b: DVec3, c: DVec3, o: DVec3, d: DVec3) -> Option<(f64, f64, f64)> {
    let (e1, e2) = (b - a, c - a);
    let pv = d.cross(e2);
    let det = e1.dot(pv);
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let tv = o - a;
    let qv = tv.cross(e1);
    Some((tv.dot(pv) / det, d.dot(qv) / det, e2.dot(qv) / det))
}

/// Newton's method on `G = Q(s, t) − (o + z d) = 0` from `(s, t, z)`: the converged
/// `(s, t)` and `z`, or `None` if it did not settle within [`NEWTON_STEPS`] or ran off.
fn newton3(
    g: &GridLanes,
    o: DVec3,
    d: DVec3,
    (mut u, mut v, mut z): (f64, f64, f64),
    tol: f64,
) -> Option<((f64, f64), f64)> {
    let nd = -d;
    for _ in 0..NEWTON_STEPS {
        let (q, qs, qt) = g.eval(u, v);
        let r = o + d * z - q;
        if r.length_squared() <= tol * tol {
            return Some(((u, v), z));
        }
        // [qs qt −d] (Δs Δt Δz)ᵀ = −G by Cramer's rule.
        let c = qt.cross(nd);
        let det = qs.dot(c);
        if det == 0.0 || !det.is_finite() {
            return None;
        }
        let (du, dv) = (r.dot(c) / det, qs.dot(r.cross(nd)) / det);
        let dz = qs.dot(qt.cross(r)) / det;
        u += du;
        v += dv;
        z += dz;
        if !(-2.0..=3.0).contains(&u) || !(-2.0..=3.0).contains(&v) || !z.is_finite() {
            return None;
        }
        // A step this small, in a quadratically converging iteration, leaves an error of
        // its square: below f64's rounding of the point. Settled without one more look.
        if (qs * du).length() + (qt * dv).length() + (d * dz).length() <= tol {
            return Some(((u, v), z));
        }
    }
    None
}

fn solve(
    c: &Grid,
    bx: [f64; 4],
    depth: u32,
    one_sided: bool,
    (eps, len): (f64, f64),
    s: &mut Search,
) {
    s.pieces += 1;
    let (lo, hi) = hull_box(c);
    if lo.x > eps || hi.x < -eps || lo.y > eps || hi.y < -eps || lo.z > s.tmax || hi.z < s.tnear {
        return;
    }
    if beside(c, eps) {
        return;
    }
    let ext = (hi.x - lo.x).max(hi.y - lo.y);
    if ext <= 4.0 * eps || depth >= MAX_DEPTH {
        // Subdivision has converged on the root: the piece's centre (at the depth limit,
        // only if it is within a millionth of the scene of the ray).
        if ext <= 4.0 * eps || ext <= 1e7 * eps {
            let (q, _, _) = eval_grid(c, 0.5, 0.5);
            accept(q.z, (0.5, 0.5), bx, s);
        }
        return;
    }
    // One-sided, the piece holds one root at most. Newton from its centre may still
    // cross a silhouette just outside it and settle on the root beyond; started again from
    // the piece's point nearest that root, it stays on the piece's side. Where the normal
    // cone says so (a margin from grazing), settling outside twice says the piece has none;
    // where only the products of its differences do (a silhouette may run just outside),
    // the piece is halved instead (a shadow ray of `teapot.toml` lost its root 6·10⁻⁷
    // away that way: both starts led to the root beyond).
    if one_sided || no_silhouette(c) {
        match newton(c, (0.5, 0.5), eps) {
            Some((st, z)) if inside(st) => {
                accept(z, st, bx, s);
                return;
            }
            Some(((u, v), _)) => match newton(c, (u.clamp(0.0, 1.0), v.clamp(0.0, 1.0)), eps) {
                Some((st, z)) if inside(st) => {
                    accept(z, st, bx, s);
                    return;
                }
                Some(_) if one_sided => return,
                _ => {}
            },
            None => {}
        }
    }
    // Halve along the direction the piece spans more of, depth along the ray included (a
    // strip along a ridge the ray runs over is cut along it, not only across): a piece at
    // a collapsed edge (a pole) is a wedge, narrow across its angle, and quartering it
    // would double at every level the wedges that hold a ray through the pole.
    let span = |a: usize, b: usize| {
        let d = c[b] - c[a];
        d.x.abs().max(d.y.abs()).max((d.z * len).abs())
    };
    let along_u = (0..4).map(|j| span(j, 12 + j)).fold(0.0, f64::max);
    let along_v = (0..4).map(|i| span(4 * i, 4 * i + 3)).fold(0.0, f64::max);
    let [u0, u1, v0, v1] = bx;
    let (kids, boxes) = if along_u >= along_v {
        let m = (u0 + u1) * 0.5;
        (split_u(c), [[u0, m, v0, v1], [m, u1, v0, v1]])
    } else {
        let m = (v0 + v1) * 0.5;
        (split_v(c), [[u0, u1, v0, m], [u0, u1, m, v1]])
    };
    let kids = [kids.0, kids.1];
    let zmin = kids.map(|k| k.iter().fold(f64::INFINITY, |m, p| m.min(p.z)));
    let order = if zmin[0] <= zmin[1] { [0, 1] } else { [1, 0] };
    for k in order {
        if zmin[k] > s.tmax || s.done() || s.pieces > PIECE_BUDGET {
            break;
        }
        solve(&kids[k], boxes[k], depth + 1, one_sided, (eps, len), s);
    }
}

/// Whether the piece's control points all lie on one side of the ray, across the line
/// through it perpendicular to the piece's normal seen along the ray (the normal of its
/// diagonals, projected on the plane): the box test's axes are the frame's, and a piece
/// the ray grazes along a near-ruling (the teapot's body, nearly a cylinder) keeps the ray
/// inside its box long after this line has it out (Bézier clipping's fat line, one step).
fn beside(c: &Grid, eps: f64) -> bool {
    let n = (c[15] - c[0]).cross(c[12] - c[3]);
    let len = (n.x * n.x + n.y * n.y).sqrt();
    if len.is_nan() || len <= 0.0 {
        return false;
    }
    let (mx, my) = (n.x / len, n.y / len);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for p in c {
        let d = mx * p.x + my * p.y;
        lo = lo.min(d);
        hi = hi.max(d);
    }
    lo > eps || hi < -eps
}

#[inline]
fn inside((u, v): (f64, f64)) -> bool {
    (-SLACK..=1.0 + SLACK).contains(&u) && (-SLACK..=1.0 + SLACK).contains(&v)
}

/// Takes the root at local `(s, t)` of the piece `bx` if it lies in the open span.
fn accept(z: f64, (ls, lt): (f64, f64), bx: [f64; 4], s: &mut Search) {
    if !(z >= s.tnear && z <= s.tmax) {
        return;
    }
    let (ls, lt) = (ls.clamp(0.0, 1.0), lt.clamp(0.0, 1.0));
    s.tmax = z;
    s.found = Some(Root {
        z,
        s: bx[0] + ls * (bx[1] - bx[0]),
        t: bx[2] + lt * (bx[3] - bx[2]),
    });
}

/// Whether `x_s y_t − x_t y_s` (the normal's component along the ray) keeps one sign
/// over the piece: every product of a `u` and a `v` difference, in the plane, has one
/// sign (exact zeros, from a collapsed edge, aside), and one is not zero.
fn no_silhouette(c: &Grid) -> bool {
    let (a, b) = differences(c);
    let (mut pos, mut neg) = (false, false);
    for x in &a {
        for y in &b {
            let z = x.x * y.y - x.y * y.x;
            pos |= z > 0.0;
            neg |= z < 0.0;
        }
        if pos && neg {
            return false;
        }
    }
    pos != neg
}

/// Newton's method on `x(s, t) = y(s, t) = 0` from `start`: the converged `(s, t)` and
/// its `z`, or `None` if it did not settle or ran off.
fn newton(c: &Grid, (mut u, mut v): (f64, f64), eps: f64) -> Option<((f64, f64), f64)> {
    for _ in 0..NEWTON_STEPS {
        let (q, qs, qt) = eval_grid(c, u, v);
        if q.x.abs() <= eps && q.y.abs() <= eps {
            return Some(((u, v), q.z));
        }
        let det = qs.x * qt.y - qs.y * qt.x;
        if det == 0.0 || !det.is_finite() {
            return None;
        }
        u += (qt.x * q.y - qt.y * q.x) / det;
        v += (qs.y * q.x - qs.x * q.y) / det;
        if !(-2.0..=3.0).contains(&u) || !(-2.0..=3.0).contains(&v) {
            return None;
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::subpatch::grid;
    use crate::geometry::Patch;

    /// A dome over `[0, 3]²`, curved both ways.
    fn dome() -> Patch {
        crate::geometry::refine::tests::dome_at(Vec3::ZERO)
    }

    fn root(p: &Patch, o: Vec3, d: Vec3) -> Option<Root> {
        let f = RayFrame::new(o, d);
        let mut s = Search::new(0.0, f32::INFINITY, false);
        nearest_root(&f.grid(&grid(p)), false, &f, &mut s);
        s.found
    }

    #[test]
    fn the_frame_puts_the_ray_on_the_z_axis() {
        for d in [
            Vec3::new(0.3, -2.0, 0.7),
            Vec3::Z * -3.0,
            Vec3::new(1e-3, 0.0, 5.0),
        ] {
            let o = Vec3::new(1.0, 2.0, -3.0);
            let f = RayFrame::new(o, d);
            let p = o.as_dvec3() + d.as_dvec3() * 2.5;
            let g = f.grid(&[p; 16]);
            assert!(g[0].x.abs() < 1e-12 && g[0].y.abs() < 1e-12);
            assert!((g[0].z - 2.5).abs() < 1e-12);
        }
    }

    /// Rays down onto the dome find the point they aim at; rays beside it find nothing.
    #[test]
    fn roots_are_the_points_aimed_at() {
        let p = dome();
        for (u, v) in [
            (0.5, 0.5),
            (0.1, 0.93),
            (0.77, 0.2),
            (0.002, 0.4),
            (0.999, 0.997),
        ] {
            let q = p.eval(u, v);
            let o = q + Vec3::new(0.2, 4.0, -0.1);
            let r = root(&p, o, q - o).expect("a hit");
            assert!((r.z - 1.0).abs() < 1e-6, "{r:?}");
            assert!((r.s - u as f64).abs() < 1e-5 && (r.t - v as f64).abs() < 1e-5);
        }
        assert_eq!(root(&p, Vec3::new(3.2, 5.0, 1.0), -Vec3::Y), None);
        assert_eq!(root(&p, Vec3::new(1.0, 5.0, 1.0), Vec3::Y), None);
    }

    /// A ray along the dome's ridge, a hair above and a hair below its top: the one below
    /// crosses twice, 10⁻³ apart, and gets the nearer crossing; the one above misses.
    #[test]
    fn grazing_rays_are_told_apart() {
        let p = dome();
        let top = p.eval(0.5, 0.5);
        for gap in [1e-6f32, 3e-7] {
            let below = root(&p, top + Vec3::new(-3.0, -gap, 0.0), Vec3::X);
            let r = below.expect("the ray below the top crosses the dome");
            assert!(r.z < 3.0 && r.z > 2.9, "{r:?}");
            let (q, _, _) = eval_grid(&grid(&p), r.s, r.t);
            let want = (top.y - gap) as f64;
            assert!((q.y - want).abs() < 1e-9, "{q} against {want}");
            assert_eq!(root(&p, top + Vec3::new(-3.0, gap, 0.0), Vec3::X), None);
        }
    }
}
