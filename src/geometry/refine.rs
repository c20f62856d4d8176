//! Hits moved onto the exact bicubic surface (Dolezal's first way to render patches, §5:
//! straight from the parametric description), starting from a hit on the tessellation.
//!
//! Newton's method on the ray–surface equation `G(u, v, t) = Q(u, v) − (o + t d) = 0`, in
//! f64: the Jacobian is `J = [∂Q/∂u | ∂Q/∂v | −d]` and each step solves `J Δ = −G` by
//! Cramer's rule. The start is the triangle hit: its t, and the (u, v) interpolated from the
//! triangle's corner patch parameters. Near a silhouette, or with triangles so coarse that
//! the start lies nearer another sheet of the surface, Newton may wander off the patch or
//! fail to settle; the caller then keeps the triangle hit.

use super::bezier::Patch;
use glam::{DVec3, Vec3};

/// Newton steps at most (from a steps-12 start it settles in 2–3).
const MAX_ITER: usize = 8;
/// How far outside `[0, 1]²` the converged (u, v) may lie (rounding at patch borders).
const DOMAIN_SLACK: f64 = 1e-6;

/// A hit on the bicubic surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceHit {
    /// Ray parameter of the point on `Q`.
    pub t: f32,
    /// Patch parameters of that point.
    pub u: f32,
    pub v: f32,
    /// The point `Q(u, v)`.
    pub p: Vec3,
    /// Unit normal `∂Q/∂u × ∂Q/∂v` (the patch's own orientation; the caller turns it).
    pub n: Vec3,
}

/// `Q(u, v)`, `∂Q/∂u` and `∂Q/∂v` in f64 (difference form of the derivatives, as
/// [`Patch::derivs`]).
fn eval64(p: &[DVec3; 16], u: f64, v: f64) -> (DVec3, DVec3, DVec3) {
    let b3 = |t: f64| {
        let s = 1.0 - t;
        [s * s * s, 3.0 * t * s * s, 3.0 * t * t * s, t * t * t]
    };
    let b2 = |t: f64| {
        let s = 1.0 - t;
        [s * s, 2.0 * t * s, t * t]
    };
    let (bu3, bv3, bu2, bv2) = (b3(u), b3(v), b2(u), b2(v));
    let (mut q, mut du, mut dv) = (DVec3::ZERO, DVec3::ZERO, DVec3::ZERO);
    for i in 0..4 {
        for j in 0..4 {
            let c = p[4 * i + j];
            q += c * (bu3[i] * bv3[j]);
            if i < 3 {
                du += (p[4 * (i + 1) + j] - c) * (bu2[i] * bv3[j]);
            }
            if j < 3 {
                dv += (p[4 * i + j + 1] - c) * (bu3[i] * bv2[j]);
            }
        }
    }
    (q, du * 3.0, dv * 3.0)
}

/// Moves the hit at `t0`, patch parameters `uv0`, of the ray `org + t dir` onto the patch.
/// Returns `None` (keep the triangle hit) unless Newton converges, inside the patch's
/// domain, to a point within `reach` of the start and a `t` inside `[tnear, tfar]`.
pub fn refine(
    patch: &Patch,
    uv0: [f32; 2],
    org: Vec3,
    dir: Vec3,
    t0: f32,
    span: (f32, f32),
    reach: f32,
) -> Option<SurfaceHit> {
    refine_to(patch, uv0, (org, dir, t0), span, reach, 1e-9)
}

/// [`refine`] converged to `|G| ≤ rel` of the largest coordinate involved (`refine`: 10⁻⁹,
/// a few f32 ulps; the direct mode's referee asks 10⁻¹³, where a ray that passes a hair
/// beside a surface it grazes must not count as meeting it).
pub fn refine_to(
    patch: &Patch,
    uv0: [f32; 2],
    (org, dir, t0): (Vec3, Vec3, f32),
    (tnear, tfar): (f32, f32),
    reach: f32,
    rel: f64,
) -> Option<SurfaceHit> {
    let p = patch.p.map(|c| c.as_dvec3());
    let (o, d) = (org.as_dvec3(), dir.as_dvec3());
    let (mut u, mut v, mut t) = (uv0[0] as f64, uv0[1] as f64, t0 as f64);
    let start = o + d * t;
    // |G| below this is rounding: a few ulps of the coordinates involved, in f32 terms.
    let scale = p.iter().fold(start.abs().max_element(), |m, c| {
        m.max(c.abs().max_element())
    });
    let tol = scale * rel;
    for _ in 0..MAX_ITER + (rel < 1e-9) as usize * 8 {
        let (q, qu, qv) = eval64(&p, u, v);
        let g = q - (o + d * t);
        if g.length() <= tol {
            return accept(&p, patch, (u, v, t), start, (tnear, tfar), reach);
        }
        // Solve [qu qv −d] (du dv dt)ᵀ = −g by Cramer's rule.
        let nd = -d;
        let det = qu.dot(qv.cross(nd));
        if det == 0.0 || !det.is_finite() {
            return None;
        }
        let r = -g;
        u += r.dot(qv.cross(nd)) / det;
        v += qu.dot(r.cross(nd)) / det;
        t += qu.dot(qv.cross(r)) / det;
        if !(u.is_finite() && v.is_finite() && t.is_finite()) {
            return None;
        }
        // Far outside the domain the cubic is no longer this patch: give up early.
        if !(-0.5..=1.5).contains(&u) || !(-0.5..=1.5).contains(&v) {
            return None;
        }
    }
    let (q, _, _) = eval64(&p, u, v);
    if (q - (o + d * t)).length() <= tol * 16.0 {
        accept(&p, patch, (u, v, t), start, (tnear, tfar), reach)
    } else {
        None
    }
}

/// The converged point, if it lies in the domain, within reach and inside the ray's span.
fn accept(
    p: &[DVec3; 16],
    patch: &Patch,
    (u, v, t): (f64, f64, f64),
    start: DVec3,
    (tnear, tfar): (f32, f32),
    reach: f32,
) -> Option<SurfaceHit> {
    let inside = |x: f64| (-DOMAIN_SLACK..=1.0 + DOMAIN_SLACK).contains(&x);
    if !(inside(u) && inside(v)) {
        return None;
    }
    let (u, v) = (u.clamp(0.0, 1.0), v.clamp(0.0, 1.0));
    let (q, qu, qv) = eval64(p, u, v);
    let t32 = t as f32;
    if (q - start).length() > reach as f64 || !(t32 >= tnear && t32 <= tfar) {
        return None;
    }
    let n = qu.cross(qv);
    let n = if n.length() > 1e-12 * qu.length().max(qv.length()).powi(2) {
        n.normalize().as_vec3()
    } else {
        // A collapsed edge (the knob's pole): the patch's limit normal.
        patch.normal(u as f32, v as f32)
    };
    Some(SurfaceHit {
        t: t32,
        u: u as f32,
        v: v as f32,
        p: q.as_vec3(),
        n,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A dome: a bicubic patch over `at + [0,3]²` with heights that curve it in both
    /// directions (the root finder's tests take it too).
    pub(crate) fn dome_at(at: Vec3) -> Patch {
        let mut p = [Vec3::ZERO; 16];
        for i in 0..4 {
            for j in 0..4 {
                let h = [0.0, 0.9, 0.9, 0.0][i] + [0.0, 0.6, 0.6, 0.0][j];
                p[4 * i + j] = Vec3::new(i as f32, h, j as f32) + at;
            }
        }
        Patch { p }
    }

    fn dome() -> Patch {
        dome_at(Vec3::new(10.0, -3.0, 7.0))
    }

    #[test]
    fn f64_evaluation_matches_the_patch() {
        let pt = dome();
        let p = pt.p.map(|c| c.as_dvec3());
        for (u, v) in [(0.0, 0.0), (0.3, 0.7), (1.0, 0.5), (0.9, 0.1)] {
            let (q, qu, qv) = eval64(&p, u as f64, v as f64);
            assert!((q.as_vec3() - pt.eval(u, v)).length() < 1e-5);
            let (du, dv) = pt.derivs(u, v);
            assert!((qu.as_vec3() - du).length() < 1e-4);
            assert!((qv.as_vec3() - dv).length() < 1e-4);
        }
    }

    /// From a start a little off (as a triangle hit is), Newton lands on the surface: the
    /// point is on the ray and on Q to f64 rounding, and t is that point's.
    #[test]
    fn newton_lands_on_the_surface() {
        let pt = dome();
        for (u, v) in [(0.4, 0.6), (0.15, 0.8), (0.7, 0.3)] {
            let target = pt.eval(u, v);
            let org = target + Vec3::new(0.3, 5.0, -0.2);
            let dir = (target - org).normalize();
            let t_true = (target - org).length();
            let got = refine(
                &pt,
                [u + 0.03, v - 0.02],
                org,
                dir,
                t_true * 1.01,
                (0.0, f32::INFINITY),
                1.0,
            )
            .expect("converges");
            assert!(
                (got.t - t_true).abs() <= 1e-5 * t_true,
                "{} vs {t_true}",
                got.t
            );
            assert!((got.u - u).abs() < 1e-4 && (got.v - v).abs() < 1e-4);
            assert!((got.p - target).length() < 1e-4);
            let (du, dv) = pt.derivs(u, v);
            assert!(got.n.dot(du.cross(dv).normalize()) > 0.9999);
        }
    }

    /// Rays that pass beside the patch, or whose answer lies outside the ray's span or out
    /// of reach, keep their triangle hit.
    #[test]
    fn newton_gives_up_off_the_patch_and_out_of_span() {
        let pt = dome();
        let corner = pt.eval(1.0, 1.0);
        // Beside the patch: aimed past the far corner.
        let org = corner + Vec3::new(0.5, 5.0, 0.5);
        let dir = Vec3::new(0.0, -1.0, 0.0);
        assert_eq!(
            refine(&pt, [0.99, 0.99], org, dir, 5.0, (0.0, f32::INFINITY), 1.0),
            None
        );
        let target = pt.eval(0.5, 0.5);
        let org = target + Vec3::Y * 4.0;
        let ok = refine(
            &pt,
            [0.5, 0.5],
            org,
            -Vec3::Y,
            4.0,
            (0.0, f32::INFINITY),
            1.0,
        );
        assert!(ok.is_some());
        assert_eq!(
            refine(&pt, [0.5, 0.5], org, -Vec3::Y, 4.0, (0.0, 3.0), 1.0),
            None,
            "the surface lies beyond tfar"
        );
        assert_eq!(
            refine(
                &pt,
                [0.45, 0.5],
                org,
                -Vec3::Y,
                4.2,
                (0.0, f32::INFINITY),
                1e-4
            ),
            None,
            "the surface lies out of reach of the start"
        );
    }
}
