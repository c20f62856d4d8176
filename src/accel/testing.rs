//! Test scenes shared by the traversal tests.

use crate::math::rng::SplitMix;
use glam::Vec3;

/// `n` random triangles with corners within `size / 2` of centres uniform in a cube of
/// side `extent`, from `seed`.
pub fn soup(n: usize, seed: u64, extent: f32, size: f32) -> Vec<[Vec3; 3]> {
    let mut r = SplitMix(seed);
    let mut v = |s: f32| Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * s;
    (0..n)
        .map(|_| {
            let c = v(extent);
            [c, c + v(size) - size / 2.0, c + v(size) - size / 2.0]
        })
        .collect()
}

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
/// zero), and `t` comes from the plane, `n·(p0 − o) / (n·d)`. An answer within a relative
/// 2⁻²⁰ of a sign change or of the interval's ends is a [`Reference::Tie`]: f32 inputs
/// rounded either way decide it (the kernels are exact only on the f32 point set).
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
    const EPS: f64 = 1.0 / (1u64 << 20) as f64;
    let mut best: Option<(f64, usize)> = None;
    let mut tie_at: Option<f64> = None;
    for (k, t) in tris.iter().enumerate() {
        let p = [sub(f(t[0]), of), sub(f(t[1]), of), sub(f(t[2]), of)];
        let e: Vec<f64> = (0..3)
            .map(|i| dot(p[i], cross(p[(i + 1) % 3], df)))
            .collect();
        let scale: Vec<f64> = (0..3)
            .map(|i| norm(p[i]) * norm(p[(i + 1) % 3]) * norm(df))
            .collect();
        let n = cross(sub(p[1], p[0]), sub(p[2], p[0]));
        let nd = dot(n, df);
        if nd == 0.0 || norm(n) == 0.0 {
            continue; // parallel to the plane, or no area: never a hit
        }
        let th = dot(n, p[0]) / nd;
        // Clearly inside: every edge function clear of zero with one sign. Borderline:
        // inside once each is allowed its tolerance, but not clearly (the ray passes
        // within rounding of the triangle's boundary, not merely of an edge's line).
        let tol: Vec<f64> = scale.iter().map(|s| EPS * s).collect();
        let inside = (0..3).all(|i| e[i] > tol[i]) || (0..3).all(|i| e[i] < -tol[i]);
        let loose = (0..3).all(|i| e[i] >= -tol[i]) || (0..3).all(|i| e[i] <= tol[i]);
        let near_edge = loose && !inside;
        let (lo, hi) = (tnear as f64, tfar as f64);
        let near_end = (th - lo).abs() <= EPS * th.abs().max(lo.abs())
            || (hi.is_finite() && (th - hi).abs() <= EPS * th.abs().max(hi.abs()));
        let in_interval = th >= lo && th <= hi;
        if near_edge || near_end {
            if th >= lo * (1.0 - EPS) && th <= hi * (1.0 + EPS) {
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
        (Some((bt, _)), Some(tt)) if tt <= bt * (1.0 + EPS) => Reference::Tie,
        (Some((bt, k)), _) => Reference::Hit(bt, k),
        (None, Some(_)) => Reference::Tie,
        (None, None) => Reference::Miss,
    }
}
