//! Direct patches against a fine tessellation of the same scene (`check --direct`): where
//! the two disagree, an f64 Newton referee says which is right, as the exact referee
//! judges triangle disagreements ([`super::referee`]); and pairs of rays that graze the
//! exact surface a hair either side of it, the test a tessellation's chords fail.
//!
//! The referee: each tracer's answer is polished by Newton's method in f64 on its patch
//! ([`crate::geometry::refine::refine_to`], to f64's rounding, from the direct hit's patch parameters, or from
//! the patch parameters interpolated at the triangle hit). An answer that converges to a
//! point of the surface inside its patch is a root; the nearest root of the two is the
//! answer, and each tracer is right when it names that root (its point within
//! [`AGREE`] of the scene's size of it) or, when neither converges, when it misses.

use crate::accel::{Hit, HitBatch, Intersector, Ray, RayBatch};
use crate::geometry::refine::refine_to;
use crate::geometry::subpatch::{eval_grid, grid};
use crate::math::rng::SplitMix;
use crate::scene::{DirectPatch, Scene};
use glam::DVec3;

/// Two answers name the same point when their points along the ray lie within this
/// fraction of the scene's size (a 256-step tessellation, refined, is within 10⁻⁶).
pub const AGREE: f64 = 1e-5;

/// The referee's Newton converges to `|G|` at most this fraction of the largest
/// coordinate: f64 rounding, not f32's, so that a grazing ray passing a hair beside the
/// surface is not taken for one that meets it.
pub const REFEREE_TOL: f64 = 1e-13;

/// A silhouette pair's offset from the surface, as a fraction of the scene's size.
pub const PAIR_GAP: f64 = 5e-7;

/// The window about a pair's point, as a fraction of `L`, in which the outer ray must not
/// hit ([`pairs_right`]).
pub const GRAZE: f32 = 0.05;

/// A ray the direct tracer answered wrong: index, direct (t, prim), tessellation
/// (t, prim), the referee's t (`inf`: no root).
pub type WrongDirect = (usize, (f32, i32), (f32, i32), f64);

/// How direct hits stand against the tessellation's, ray by ray.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct DirectCheck {
    pub rays: usize,
    pub both_hit: usize,
    pub both_miss: usize,
    pub direct_only: usize,
    pub tessellation_only: usize,
    /// Both hit, at points farther apart than [`AGREE`].
    pub other_point: usize,
    /// `|t_direct − t_tess| · |d|` over the scene's size, where both hit: p99.9 and max.
    pub t_dist_p999: f64,
    pub t_dist_max: f64,
    /// `|Q(u, v) − (o + t d)|` of the direct hits, over the scene's size: p99.9 and max.
    pub surface_p999: f64,
    pub surface_max: f64,
    /// Rays the referee judged (every disagreement), and each side's wrong answers.
    pub judged: usize,
    pub direct_wrong: usize,
    pub tessellation_wrong: usize,
    /// Up to five rays the direct tracer answered wrong: index, direct (t, prim),
    /// tessellation (t, prim), the referee's t (`inf`: no root).
    pub wrong_rays: Vec<WrongDirect>,
}

impl DirectCheck {
    /// Fraction of rays on which the two agree on hit or miss.
    pub fn hit_miss_fraction(&self) -> f64 {
        (self.both_hit + self.both_miss) as f64 / self.rays.max(1) as f64
    }
}

/// The scene's largest extent, the unit of every distance here.
pub fn scene_size(scene: &Scene) -> f64 {
    let (lo, hi) = scene.bounds();
    ((hi - lo).max_element() as f64).max(f64::MIN_POSITIVE)
}

/// Compares the direct scene's hits `hd` with the (refined) tessellated scene's `ht` on
/// `rays`, judging every disagreement. `tess.patches` must hold the tessellated objects'
/// patches (`refine` on), so that a triangle hit can be polished on its patch.
pub fn compare_direct(
    rays: &RayBatch,
    direct: &Scene,
    hd: &HitBatch,
    tess: &Scene,
    ht: &HitBatch,
) -> DirectCheck {
    let size = scene_size(direct);
    let mut c = DirectCheck {
        rays: rays.len(),
        ..Default::default()
    };
    let (mut dists, mut surf) = (Vec::new(), Vec::new());
    for i in 0..rays.len() {
        let (r, a, b) = (rays.get(i), hd.get(i), ht.get(i));
        if let Some(d) = direct.direct_of(a.prim) {
            surf.push(off_surface(d, &r, &a) / size);
        }
        let disagree = match (a.is_hit(), b.is_hit()) {
            (true, true) => {
                c.both_hit += 1;
                let dist = ((a.t - b.t).abs() as f64) * r.dir.length() as f64 / size;
                dists.push(dist);
                let far = dist > AGREE;
                c.other_point += far as usize;
                far
            }
            (false, false) => {
                c.both_miss += 1;
                false
            }
            (true, false) => {
                c.direct_only += 1;
                true
            }
            (false, true) => {
                c.tessellation_only += 1;
                true
            }
        };
        if !disagree {
            continue;
        }
        c.judged += 1;
        let want = referee(&r, direct, &a, tess, &b, size);
        let right = |h: &Hit| match want {
            None => !h.is_hit(),
            Some(t) => {
                h.is_hit() && ((h.t as f64 - t).abs() * r.dir.length() as f64) <= AGREE * size
            }
        };
        if !right(&a) {
            c.direct_wrong += 1;
            if c.wrong_rays.len() < 5 {
                c.wrong_rays.push((
                    i,
                    (a.t, a.prim),
                    (b.t, b.prim),
                    want.unwrap_or(f64::INFINITY),
                ));
            }
        }
        c.tessellation_wrong += !right(&b) as usize;
    }
    (c.t_dist_p999, c.t_dist_max) = p999_max(&mut dists);
    (c.surface_p999, c.surface_max) = p999_max(&mut surf);
    c
}

/// `|Q(u, v) − (o + t d)|` of a direct hit, in f64.
pub fn off_surface(d: &DirectPatch, r: &Ray, h: &Hit) -> f64 {
    let (q, _, _) = eval_grid(&grid(&d.patch), h.u as f64, h.v as f64);
    (q - (r.org.as_dvec3() + r.dir.as_dvec3() * h.t as f64)).length()
}

fn p999_max(v: &mut [f64]) -> (f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0);
    }
    v.sort_by(f64::total_cmp);
    let k = ((v.len() as f64 * 0.999).ceil() as usize).clamp(1, v.len()) - 1;
    (v[k], v[v.len() - 1])
}

/// The referee's t: the nearest of the two answers that Newton polishes into a root of
/// its patch, or `None` when neither does.
fn referee(r: &Ray, direct: &Scene, a: &Hit, tess: &Scene, b: &Hit, size: f64) -> Option<f64> {
    let span = (r.tnear, r.tfar);
    let reach = (1e-3 * size) as f32;
    let polish = |p: &crate::geometry::Patch, uv: [f32; 2], t: f32| {
        refine_to(p, uv, (r.org, r.dir, t), span, reach, REFEREE_TOL)
    };
    let from_direct = direct
        .direct_of(a.prim)
        .and_then(|d| polish(&d.patch, [a.u, a.v], a.t));
    let from_tess = if b.is_hit() {
        tess.patch_at(b).and_then(|(p, uv)| polish(p, uv, b.t))
    } else {
        None
    };
    // A triangle of another object (not a patch) is its own answer on both sides.
    let tri_a = (a.is_hit() && direct.direct_of(a.prim).is_none()).then_some(a.t);
    let tri_b = (b.is_hit() && tess.patch_at(b).is_none()).then_some(b.t);
    [
        from_direct.map(|s| s.t),
        from_tess.map(|s| s.t),
        tri_a,
        tri_b,
    ]
    .into_iter()
    .flatten()
    .map(|t| t as f64)
    .min_by(f64::total_cmp)
}

/// Pairs of rays grazing the exact surface: at a random point `p` of a random patch
/// where the surface falls away from its tangent in a random tangent direction `e`, two
/// rays along `e` from `p − L e ± g n` (`L` = 1 % of the scene's size, `g` =
/// [`PAIR_GAP`] of it, `n` the outward normal). The inner one passes inside the solid at
/// `p` and must cross the surface before it; the outer one passes outside and must not
/// meet the surface there. Rays `2k` (inner) and `2k + 1` (outer) are pair `k`; the
/// second value is `L` as a ray parameter. Points inside another part of the object (the
/// body's surface within the spout, where patches of one object overlap) bound no solid
/// and are drawn again: those whose outward normal meets the surface, by `tracer`, within
/// a tenth of the scene's size.
pub fn silhouette_pairs(
    patches: &[DirectPatch],
    size: f64,
    n: usize,
    seed: u64,
    tracer: &dyn Intersector,
) -> (RayBatch, f32) {
    let mut rays = RayBatch::with_capacity(2 * n);
    let reach = 0.01 * size;
    let gap = PAIR_GAP * size;
    let mut rng = SplitMix(seed);
    let mut tries = 0usize;
    while rays.len() < 2 * n && !patches.is_empty() && tries < 1000 * n.max(1) {
        tries += 1;
        let k = ((rng.next_f64() * patches.len() as f64) as usize).min(patches.len() - 1);
        let d = &patches[k];
        let g = grid(&d.patch);
        let (u, v) = (0.01 + 0.98 * rng.next_f64(), 0.01 + 0.98 * rng.next_f64());
        let angle = std::f64::consts::TAU * rng.next_f64();
        let (q, qu, qv) = eval_grid(&g, u, v);
        let Some(mut nrm) = qu.cross(qv).try_normalize() else {
            continue;
        };
        if !d.outward {
            nrm = -nrm;
        }
        let e1 = qu.normalize();
        let e = e1 * angle.cos() + nrm.cross(e1) * angle.sin();
        // The parameter direction (a, b) with Qu a + Qv b = e, and the normal curvature
        // along it by central differences of the first derivative.
        let (uu, uv, vv) = (qu.dot(qu), qu.dot(qv), qv.dot(qv));
        let det = uu * vv - uv * uv;
        if det <= 0.0 {
            continue;
        }
        let (eu, ev) = (e.dot(qu), e.dot(qv));
        let (a, b) = ((vv * eu - uv * ev) / det, (uu * ev - uv * eu) / det);
        // The surface along the ray's run, `c(s) = Q((u, v) + s (a, b))` for `|s| ≤ L`: it
        // must stay on the patch and fall below the tangent plane by more than twice the
        // gap at both ends and half-way, so that neither ray meets it but near `p`.
        let falls = [-1.0, -0.5, 0.5, 1.0].iter().all(|&f| {
            let (cu, cv) = (u + f * reach * a, v + f * reach * b);
            (0.0..=1.0).contains(&cu)
                && (0.0..=1.0).contains(&cv)
                && nrm.dot(eval_grid(&g, cu, cv).0 - q) < -2.0 * gap
        });
        if !falls {
            continue;
        }
        let out = Ray::new(
            (q + nrm * (4.0 * gap)).as_vec3(),
            nrm.as_vec3(),
            0.0,
            (0.1 * size) as f32,
        );
        if tracer.occluded1(&out) {
            continue;
        }
        let dir = e.as_vec3();
        for side in [-1.0, 1.0] {
            let o: DVec3 = q - e * reach + nrm * (side * gap);
            rays.push(Ray::new(o.as_vec3(), dir, 0.0, f32::INFINITY));
        }
    }
    // Unit directions: `L` is also the ray parameter of `p`.
    (rays, reach as f32)
}

/// Pairs answered right by `hits` ([`silhouette_pairs`]): the inner ray hits at or before
/// `reach`, and the outer ray does not hit within [`GRAZE`] of `reach` of `p` (where the
/// surface comes within about 10⁻³ of the scene's size of the ray, about 0.05 `L`).
pub fn pairs_right(hits: &HitBatch, reach: f32) -> (usize, usize) {
    let n = hits.len() / 2;
    let right = (0..n)
        .filter(|&k| {
            let (inner, outer) = (hits.get(2 * k), hits.get(2 * k + 1));
            let inner_ok = inner.is_hit() && inner.t <= reach;
            let outer_ok = !(outer.is_hit() && (outer.t - reach).abs() <= GRAZE * reach);
            inner_ok && outer_ok
        })
        .count();
    (right, n)
}
