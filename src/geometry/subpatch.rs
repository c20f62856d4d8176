//! Sub-patches of a bicubic patch (de Casteljau subdivision, in f64) and the bounds that
//! make rays meet them directly: the control-point box, which contains the sub-patch by the
//! convex-hull property of the Bernstein basis, and the cone of its normals.
//!
//! The normal cone rests on the difference form of the derivatives (Dolezal §5's patch,
//! differentiated): `∂Q/∂u = Σ a_ij B²ᵢ(u) B³ⱼ(v)` with `a_ij = 3 (P_{i+1,j} − P_ij)` and
//! `∂Q/∂v = Σ b_kl B³ₖ(u) B²ₗ(v)` with `b_kl = 3 (P_{k,l+1} − P_kl)`. The basis weights are
//! non-negative on the domain, so `∂Q/∂u × ∂Q/∂v = Σ w (a_ij × b_kl)` with every `w ≥ 0`:
//! every normal of the sub-patch lies in the convex cone of the 144 products `a × b`. A
//! cone that is narrow says the sub-patch turns little; a ray direction `d` with
//! `|d̂ · axis| > sin(half-angle)` sees no silhouette in it (`d · N` keeps one sign).

use super::bezier::{bernstein, bernstein_deriv, Patch};
use glam::DVec3;
use wide::f64x4;

/// Control points `c[4 i + j]`, `i` along `u`, `j` along `v`, in f64.
pub type Grid = [DVec3; 16];

/// The patch's control points in f64.
pub fn grid(p: &Patch) -> Grid {
    p.p.map(|c| c.as_dvec3())
}

/// One de Casteljau step at `1/2` of the cubic `a, b, c, d`: its two halves, the second
/// starting where the first ends. Halving is exact in binary floating point, so a split
/// point is the same value in both halves.
#[inline]
fn halve(a: DVec3, b: DVec3, c: DVec3, d: DVec3) -> ([DVec3; 4], [DVec3; 4]) {
    let ab = (a + b) * 0.5;
    let bc = (b + c) * 0.5;
    let cd = (c + d) * 0.5;
    let abc = (ab + bc) * 0.5;
    let bcd = (bc + cd) * 0.5;
    let m = (abc + bcd) * 0.5;
    ([a, ab, abc, m], [m, bcd, cd, d])
}

/// The halves `u ∈ [0, ½]` and `u ∈ [½, 1]` of a grid, each reparameterised to `[0, 1]`.
pub fn split_u(c: &Grid) -> (Grid, Grid) {
    let (mut lo, mut hi) = ([DVec3::ZERO; 16], [DVec3::ZERO; 16]);
    for j in 0..4 {
        let (l, h) = halve(c[j], c[4 + j], c[8 + j], c[12 + j]);
        for i in 0..4 {
            lo[4 * i + j] = l[i];
            hi[4 * i + j] = h[i];
        }
    }
    (lo, hi)
}

/// The halves along `v`.
pub fn split_v(c: &Grid) -> (Grid, Grid) {
    let (mut lo, mut hi) = ([DVec3::ZERO; 16], [DVec3::ZERO; 16]);
    for i in 0..4 {
        let r = 4 * i;
        let (l, h) = halve(c[r], c[r + 1], c[r + 2], c[r + 3]);
        lo[r..r + 4].copy_from_slice(&l);
        hi[r..r + 4].copy_from_slice(&h);
    }
    (lo, hi)
}

/// The four quarters of a grid: `[u lo v lo, u lo v hi, u hi v lo, u hi v hi]`.
pub fn quarters(c: &Grid) -> [Grid; 4] {
    let (a, b) = split_u(c);
    let ((a0, a1), (b0, b1)) = (split_v(&a), split_v(&b));
    [a0, a1, b0, b1]
}

/// The control-point box `(min, max)`.
pub fn hull_box(c: &Grid) -> (DVec3, DVec3) {
    c.iter()
        .fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(*p), hi.max(*p))
        })
}

/// The derivative differences `a_ij = P_{i+1,j} − P_ij` (along `u`, 12) and
/// `b_kl = P_{k,l+1} − P_kl` (along `v`, 12), without the factor 3.
pub fn differences(c: &Grid) -> ([DVec3; 12], [DVec3; 12]) {
    let (mut a, mut b) = ([DVec3::ZERO; 12], [DVec3::ZERO; 12]);
    for i in 0..3 {
        for j in 0..4 {
            a[4 * i + j] = c[4 * (i + 1) + j] - c[4 * i + j];
        }
    }
    for k in 0..4 {
        for l in 0..3 {
            b[3 * k + l] = c[4 * k + l + 1] - c[4 * k + l];
        }
    }
    (a, b)
}

/// A cone that holds every normal `∂Q/∂u × ∂Q/∂v` of a grid (module docs): a unit axis
/// and the sine of its half-angle; `sin_half = 1` when the cone is a half-space or wider
/// (or the grid has no normal at all). Products that are exactly zero (a collapsed edge)
/// add nothing to the sum and are left out.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NormalCone {
    pub axis: DVec3,
    pub sin_half: f64,
}

impl NormalCone {
    pub fn of(c: &Grid) -> NormalCone {
        let (a, b) = differences(c);
        let mut units = [DVec3::ZERO; 144];
        let mut n = 0;
        let mut sum = DVec3::ZERO;
        for x in &a {
            for y in &b {
                let p = x.cross(*y);
                let l = p.length();
                if l > 0.0 {
                    units[n] = p / l;
                    sum += units[n];
                    n += 1;
                }
            }
        }
        let wide = NormalCone {
            axis: DVec3::Z,
            sin_half: 1.0,
        };
        let Some(axis) = sum.try_normalize().filter(|_| n > 0) else {
            return wide;
        };
        let cos_min = units[..n].iter().fold(1.0f64, |m, u| m.min(u.dot(axis)));
        if cos_min <= 0.0 {
            return wide;
        }
        // sin of the widest angle, rounded up a little so the test stays conservative.
        let sin_half = ((1.0 - cos_min * cos_min).max(0.0).sqrt() * (1.0 + 1e-9) + 1e-12).min(1.0);
        NormalCone { axis, sin_half }
    }

    /// Whether `d · N` keeps one sign over the cone: no silhouette for rays along `d`.
    #[inline]
    pub fn one_sided(&self, d_unit: DVec3) -> bool {
        d_unit.dot(self.axis).abs() > self.sin_half
    }
}

/// A sub-patch of patch `patch` over the parameter box `u0..u1 × v0..v1`.
#[derive(Clone, Debug)]
pub struct SubPatch {
    pub patch: u32,
    pub uv: [f64; 4],
    pub grid: Grid,
    /// The same points in lanes, for Newton's evaluations.
    pub lanes: GridLanes,
    pub cone: NormalCone,
    /// The range of `cone.axis · P` over the control points, widened by 10⁻¹² of its
    /// magnitude: the sub-patch lies in this slab (convex hull), thin where it is flat.
    pub slab: [f64; 2],
}

impl SubPatch {
    /// The span of ray parameters in which `o + t d` lies inside [`SubPatch::slab`], or
    /// `None` if it lies outside everywhere.
    #[inline]
    pub fn slab_span(&self, o: DVec3, d: DVec3) -> Option<(f64, f64)> {
        let (ao, ad) = (self.cone.axis.dot(o), self.cone.axis.dot(d));
        let [lo, hi] = self.slab;
        if ad == 0.0 {
            return (lo..=hi)
                .contains(&ao)
                .then_some((f64::NEG_INFINITY, f64::INFINITY));
        }
        let (a, b) = ((lo - ao) / ad, (hi - ao) / ad);
        Some((a.min(b), a.max(b)))
    }
}

/// How finely [`subdivide`] cuts: until each sub-patch's normal cone is at most
/// `max_cone_sin` wide (sine of the half-angle) and its box's longest side at most
/// `max_extent`, or `max_depth` halvings per direction have been made.
#[derive(Clone, Copy, Debug)]
pub struct Subdivision {
    pub max_cone_sin: f64,
    pub max_extent: f64,
    pub max_depth: u32,
}

/// Cuts each patch into quarters, recursively, until [`Subdivision`] holds; sub-patches in
/// patch order, each patch's in depth-first order.
pub fn subdivide(patches: &[Patch], s: &Subdivision) -> Vec<SubPatch> {
    let mut out = Vec::new();
    for (k, p) in patches.iter().enumerate() {
        cut(k as u32, grid(p), [0.0, 1.0, 0.0, 1.0], 0, s, &mut out);
    }
    out
}

fn cut(patch: u32, g: Grid, uv: [f64; 4], depth: u32, s: &Subdivision, out: &mut Vec<SubPatch>) {
    let cone = NormalCone::of(&g);
    let (lo, hi) = hull_box(&g);
    let fine = cone.sin_half <= s.max_cone_sin && (hi - lo).max_element() <= s.max_extent;
    if fine || depth >= s.max_depth {
        let (lo, hi) = g
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                let x = cone.axis.dot(*p);
                (a.min(x), b.max(x))
            });
        let pad = 1e-12 * lo.abs().max(hi.abs()).max(f64::MIN_POSITIVE);
        out.push(SubPatch {
            patch,
            uv,
            grid: g,
            lanes: GridLanes::of(&g),
            cone,
            slab: [lo - pad, hi + pad],
        });
        return;
    }
    let [u0, u1, v0, v1] = uv;
    let (um, vm) = ((u0 + u1) * 0.5, (v0 + v1) * 0.5);
    let q = quarters(&g);
    let boxes = [
        [u0, um, v0, vm],
        [u0, um, vm, v1],
        [um, u1, v0, vm],
        [um, u1, vm, v1],
    ];
    for (g, b) in q.into_iter().zip(boxes) {
        cut(patch, g, b, depth + 1, s, out);
    }
}

/// A grid's coordinates in f64 lanes, `rows[c][i]` = coordinate `c` of `P_i0 .. P_i3`:
/// [`GridLanes::eval`] sums a row of the basis in one vector operation per term.
#[derive(Clone, Copy, Debug)]
pub struct GridLanes {
    rows: [[f64x4; 4]; 3],
}

impl GridLanes {
    pub fn of(g: &Grid) -> GridLanes {
        let row = |c: usize, i: usize| {
            f64x4::from([
                g[4 * i][c],
                g[4 * i + 1][c],
                g[4 * i + 2][c],
                g[4 * i + 3][c],
            ])
        };
        GridLanes {
            rows: [0, 1, 2].map(|c| [0, 1, 2, 3].map(|i| row(c, i))),
        }
    }

    /// Whether the ray `o + t d` passes through the box of the control points seen along
    /// it: the points projected on `e1` and `e2` (unit, perpendicular to `d`) span 0 on
    /// both, to within `eps`. Where they do not, the convex hull, and so the grid's
    /// surface, lies beside the ray.
    #[inline]
    pub fn spans_ray(&self, o: DVec3, e1: DVec3, e2: DVec3, eps: f64) -> bool {
        let proj = |e: DVec3| {
            let k = f64x4::splat(e.dot(o));
            let (ex, ey, ez) = (f64x4::splat(e.x), f64x4::splat(e.y), f64x4::splat(e.z));
            let r =
                |i: usize| self.rows[0][i] * ex + self.rows[1][i] * ey + self.rows[2][i] * ez - k;
            let (a, b, c, d) = (r(0), r(1), r(2), r(3));
            let lo = a.min(b).min(c.min(d)).to_array();
            let hi = a.max(b).max(c.max(d)).to_array();
            let lo = lo[0].min(lo[1]).min(lo[2].min(lo[3]));
            let hi = hi[0].max(hi[1]).max(hi[2].max(hi[3]));
            lo <= eps && hi >= -eps
        };
        proj(e1) && proj(e2)
    }

    /// [`eval_grid`], the sums along `v` in lanes (its rounding differs in the last bits).
    #[inline]
    pub fn eval(&self, s: f64, t: f64) -> (DVec3, DVec3, DVec3) {
        let (bs, dbs) = (bernstein(s), bernstein_deriv(s));
        let (bt, dbt) = (f64x4::from(bernstein(t)), f64x4::from(bernstein_deriv(t)));
        let (mut q, mut qs, mut qt) = ([0.0; 3], [0.0; 3], [0.0; 3]);
        for c in 0..3 {
            let r = &self.rows[c];
            let sum = |w: [f64; 4]| {
                r[0] * f64x4::splat(w[0])
                    + r[1] * f64x4::splat(w[1])
                    + r[2] * f64x4::splat(w[2])
                    + r[3] * f64x4::splat(w[3])
            };
            let (row, drow) = (sum(bs), sum(dbs));
            q[c] = (row * bt).reduce_add();
            qs[c] = (drow * bt).reduce_add();
            qt[c] = (row * dbt).reduce_add();
        }
        (DVec3::from(q), DVec3::from(qs), DVec3::from(qt))
    }
}

/// `Q(s, t)`, `∂Q/∂s` and `∂Q/∂t` of a grid, in f64 (basis-derivative form).
#[inline]
pub fn eval_grid(c: &Grid, s: f64, t: f64) -> (DVec3, DVec3, DVec3) {
    let (bs, dbs) = (bernstein(s), bernstein_deriv(s));
    let (bt, dbt) = (bernstein(t), bernstein_deriv(t));
    let (mut q, mut qs, mut qt) = (DVec3::ZERO, DVec3::ZERO, DVec3::ZERO);
    for i in 0..4 {
        let r = 4 * i;
        let row = c[r] * bt[0] + c[r + 1] * bt[1] + c[r + 2] * bt[2] + c[r + 3] * bt[3];
        let drow = c[r] * dbt[0] + c[r + 1] * dbt[1] + c[r + 2] * dbt[2] + c[r + 3] * dbt[3];
        q += row * bs[i];
        qs += row * dbs[i];
        qt += drow * bs[i];
    }
    (q, qs, qt)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::bezier::tests::wavy;

    /// A quarter evaluated at `(s, t)` is the patch at the mapped parameters.
    #[test]
    fn quarters_are_the_patch_reparameterised() {
        let p = wavy();
        let g = grid(&p);
        let q = quarters(&g);
        let offs = [(0.0, 0.0), (0.0, 0.5), (0.5, 0.0), (0.5, 0.5)];
        for (k, (du, dv)) in offs.iter().enumerate() {
            for (s, t) in [(0.0, 0.0), (0.3, 0.8), (1.0, 0.25), (0.6, 1.0)] {
                let (a, _, _) = eval_grid(&q[k], s, t);
                let (b, _, _) = eval_grid(&g, du + s * 0.5, dv + t * 0.5);
                assert!((a - b).length() < 1e-12, "quarter {k} at {s},{t}");
            }
        }
        // The lanes evaluate the same polynomial.
        let l = GridLanes::of(&g);
        for (s, t) in [(0.0, 0.0), (0.3, 0.8), (1.0, 0.25)] {
            let (a, b) = (eval_grid(&g, s, t), l.eval(s, t));
            assert!((a.0 - b.0).length() + (a.1 - b.1).length() + (a.2 - b.2).length() < 1e-12);
        }
        // The f64 evaluation is the patch's.
        let (a, _, _) = eval_grid(&g, 0.3, 0.7);
        assert!((a.as_vec3() - p.eval(0.3, 0.7)).length() < 1e-5);
    }

    /// Every normal sampled over a grid lies inside its cone, and subdivision narrows the
    /// cone until the bound holds.
    #[test]
    fn the_cone_holds_every_normal_and_narrows() {
        let g = grid(&wavy());
        let mut subs = Vec::new();
        let s = Subdivision {
            max_cone_sin: 0.3,
            max_extent: 10.0,
            max_depth: 8,
        };
        cut(0, g, [0.0, 1.0, 0.0, 1.0], 0, &s, &mut subs);
        assert!(subs.len() > 4);
        for sp in &subs {
            assert!(sp.cone.sin_half <= 0.3);
            let cos_half = (1.0 - sp.cone.sin_half.powi(2)).sqrt();
            for a in 0..=8 {
                for b in 0..=8 {
                    let (_, qs, qt) = eval_grid(&sp.grid, a as f64 / 8.0, b as f64 / 8.0);
                    let n = qs.cross(qt).normalize();
                    assert!(n.dot(sp.cone.axis) >= cos_half - 1e-9);
                }
            }
        }
    }
}
