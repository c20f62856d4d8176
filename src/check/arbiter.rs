//! An independent f64 referee for one ray against a triangle list: who is right when two
//! backends disagree. It shares no arithmetic with the kernels (no shear, no f32 edge
//! functions): triple products for the edges, the plane for t.

use crate::accel::Ray;
use glam::Vec3;

/// What the independent f64 reference says of one ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Reference {
    /// Nearest hit: `t`, and the triangle.
    Hit(f64, usize),
    Miss,
    /// The ray passes within the rounding of an edge (or of `tnear`/`tfar`) of some
    /// triangle that decides the answer: either answer is right.
    Tie,
}

/// The ray–triangle reference in f64, written without the kernels' arithmetic: a triangle
/// is hit when the three edge functions `(p_i − o)·((p_j − o) × d)` share a sign (or are
/// zero), and `t` comes from the plane, `n·(p0 − o) / (n·d)`. An answer within one ulp of
/// the neighbourhood of a sign change or of the interval's ends is a [`Reference::Tie`]:
/// f32 inputs rounded either way decide it (the kernels are exact only on the f32 point
/// set). The ulp is `2⁻²³ ×` the largest coordinate of the origin and the triangle; the
/// ray passes within it of an edge when `|e_i| ≤ ulp · |(p_j − p_i) × d|` (the edge
/// function over that norm is the distance between the ray and the edge's line), and of
/// an end of `[tnear, tfar]` when `|t − end| · |d| ≤ ulp`.
#[must_use]
pub fn reference(tris: &[[Vec3; 3]], o: Vec3, d: Vec3, tnear: f32, tfar: f32) -> Reference {
    let f = |v: Vec3| [v.x as f64, v.y as f64, v.z as f64];
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let norm = |a: [f64; 3]| dot(a, a).sqrt();
    let (of, df) = (f(o), f(d));
    let dl = norm(df);
    let mut best: Option<(f64, usize)> = None;
    let mut tie_at: Option<f64> = None;
    for (k, t) in tris.iter().enumerate() {
        let p = [sub(f(t[0]), of), sub(f(t[1]), of), sub(f(t[2]), of)];
        let e: Vec<f64> = (0..3)
            .map(|i| dot(p[i], cross(p[(i + 1) % 3], df)))
            .collect();
        let ulp = t
            .iter()
            .fold(o.abs().max_element(), |m, q| m.max(q.abs().max_element()))
            as f64
            * ULP;
        let n = cross(sub(p[1], p[0]), sub(p[2], p[0]));
        let nd = dot(n, df);
        if nd == 0.0 || norm(n) == 0.0 {
            continue; // parallel to the plane, or no area: never a hit
        }
        let th = dot(n, p[0]) / nd;
        // Clearly inside: every edge function clear of zero with one sign. Borderline:
        // inside once each is allowed its tolerance, but not clearly (the ray passes
        // within rounding of the triangle's boundary, not merely of an edge's line).
        let tol: Vec<f64> = (0..3)
            .map(|i| ulp * norm(cross(sub(p[(i + 1) % 3], p[i]), df)))
            .collect();
        let inside = (0..3).all(|i| e[i] > tol[i]) || (0..3).all(|i| e[i] < -tol[i]);
        let loose = (0..3).all(|i| e[i] >= -tol[i]) || (0..3).all(|i| e[i] <= tol[i]);
        let near_edge = loose && !inside;
        let (lo, hi) = (tnear as f64, tfar as f64);
        let near_end =
            (th - lo).abs() * dl <= ulp || (hi.is_finite() && (th - hi).abs() * dl <= ulp);
        let in_interval = th >= lo && th <= hi;
        if near_edge || near_end {
            if (th - lo) * dl >= -ulp && (hi - th) * dl >= -ulp {
                tie_at = Some(tie_at.map_or(th, |x: f64| x.min(th)));
            }
            continue;
        }
        if inside && in_interval && best.is_none_or(|(bt, _)| th < bt) {
            best = Some((th, k));
        }
    }
    match (best, tie_at) {
        // A borderline triangle in front of the clear hit (or near it) decides: either.
        (Some((bt, _)), Some(tt)) if tt <= bt + bt.abs() * ULP => Reference::Tie,
        (Some((bt, k)), _) => Reference::Hit(bt, k),
        (None, Some(_)) => Reference::Tie,
        (None, None) => Reference::Miss,
    }
}

/// One ulp of a coordinate, relative: `2⁻²³` (f32's machine epsilon).
const ULP: f64 = 1.0 / (1u64 << 23) as f64;

/// How one backend's answer stands against the referee.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    Right,
    Wrong,
    /// The referee finds the ray within rounding of a triangle's boundary or of the
    /// interval's ends: either answer is right.
    Tie,
}

/// The verdict on a hit `(t, prim)` (prim < 0: a miss) of `ray` against the
/// referee's answer: right when it hits what the referee hits (that triangle, or another at
/// the same distance within one ulp, `2⁻²³` of the neighbourhood's size) or misses with it.
#[must_use]
pub fn verdict(tris: &[[Vec3; 3]], ray: &Ray, t: f32, prim: i32, want: Reference) -> Verdict {
    match want {
        Reference::Tie => Verdict::Tie,
        Reference::Miss => {
            if prim < 0 {
                Verdict::Right
            } else {
                Verdict::Wrong
            }
        }
        Reference::Hit(tr, k) => {
            if prim < 0 {
                return Verdict::Wrong;
            }
            let (o, d, tnear, tfar) = (ray.org, ray.dir, ray.tnear, ray.tfar);
            let dl = d.length() as f64;
            let size = [o, tris[k][0], tris[k][1], tris[k][2]]
                .iter()
                .map(|p| p.abs().max_element() as f64)
                .fold(tr * dl, f64::max);
            let close = |a: f64| (a - tr).abs() * dl <= size * ULP;
            let same = prim as usize == k
                || matches!(
                    reference(&tris[prim as usize..=prim as usize], o, d, tnear, tfar),
                    Reference::Hit(t2, _) if close(t2)
                );
            if same && close(t as f64) {
                Verdict::Right
            } else {
                Verdict::Wrong
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tie band is one ulp (2⁻²³ × the largest coordinate) wide about an edge: a ray
    /// half an ulp outside the edge `x = 1` of a triangle with coordinates up to 2 is a tie,
    /// four ulps outside a miss, four ulps inside a hit at the plane's t.
    #[test]
    fn a_ray_within_one_ulp_of_an_edge_is_a_tie() {
        let tri = [
            Vec3::new(0.0, -1.0, 2.0),
            Vec3::new(1.0, -1.0, 2.0),
            Vec3::new(1.0, 1.0, 2.0),
        ];
        let ulp = 2.0 * ULP as f32; // largest coordinate 2
        let at = |dx: f32| reference(&[tri], Vec3::new(1.0 + dx, 0.0, 0.0), Vec3::Z, 0.0, 10.0);
        assert_eq!(at(0.5 * ulp), Reference::Tie);
        assert_eq!(at(4.0 * ulp), Reference::Miss);
        assert_eq!(at(-4.0 * ulp), Reference::Hit(2.0, 0));
        // The verdicts that follow.
        let r = Ray::new(Vec3::new(1.0 - 4.0 * ulp, 0.0, 0.0), Vec3::Z, 0.0, 10.0);
        let want = at(-4.0 * ulp);
        assert_eq!(verdict(&[tri], &r, 2.0, 0, want), Verdict::Right);
        assert_eq!(verdict(&[tri], &r, f32::INFINITY, -1, want), Verdict::Wrong);
        assert_eq!(verdict(&[tri], &r, 2.0, 0, Reference::Tie), Verdict::Tie);
    }
}
