//! The exact referee: the exact answer of a ray against a triangle list ([`super::exact`]),
//! found through a bounding-box tree of its own (it shares no code or data with the
//! kernels), and the verdict on a backend's answer against it.
//!
//! A backend is **right** when it names a triangle of the exact nearest set (every
//! triangle the ray meets, closed, at the least exact t in `[tnear, tfar]`), or misses
//! when the exact answer does. The set has more than one triangle only when the ray meets
//! a shared edge or vertex exactly: an exact **tie**, where any of them is right.
//!
//! An f32 kernel computes on rounded values, so near an edge it may answer for a ray a
//! hair away. Its promise is the answer of a ray whose direction is within
//! `δ = K · 2⁻²⁴ · max‖p − o‖∞ / (t · ‖d‖)` of the given one, with `K` = [`KERNEL_K`], over
//! the vertices `p` of the triangles in question (the watertight test's shear and its
//! edge functions round each sheared vertex by a few ulps of `‖p − o‖`), and within 4 ulps
//! at the ends of `[tnear, tfar]`. An answer that is exact for such a nearby ray is
//! **rounding**: the kernel's promise kept, the exact answer not met. Anything else is
//! **wrong**. The nearby rays are tried, not proven: 16 directions on a circle of radius
//! δ and of δ/2, each with the exact interval and with it widened and narrowed by 4 ulps.

use super::boxes::BoxTree;
use super::exact::{self, Inside, Ratio};
use crate::accel::Ray;
use glam::Vec3;
use std::cmp::Ordering;

/// `K` of the kernel's promise (module doc): the bound the native backend is held to.
pub const KERNEL_K: f64 = 16.0;

/// The exact answer to one ray.
#[derive(Clone, Debug, PartialEq)]
pub struct Answer {
    /// The triangles met at the least t, ascending; empty for a miss.
    pub nearest: Vec<usize>,
    /// That least t, exactly.
    pub t: Option<Ratio>,
    /// The meeting point is on an edge or vertex of a triangle of the set.
    pub boundary: bool,
}

impl Answer {
    pub fn is_hit(&self) -> bool {
        !self.nearest.is_empty()
    }
    /// An exact tie: two or more triangles are met at the least t.
    pub fn is_tie(&self) -> bool {
        self.nearest.len() > 1
    }
}

/// How a backend's answer stands against the exact one.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// The exact answer (the only one).
    Right,
    /// One of an exact tie's triangles.
    Tie,
    /// Not the exact answer, but the exact answer of a ray within the kernel's bound.
    Rounding,
    Wrong,
}

/// The referee over one triangle list.
pub struct Referee {
    tris: Vec<[Vec3; 3]>,
    tree: BoxTree,
}

impl Referee {
    /// The referee over `tris` (copied: it owns what it judges), with its tree.
    pub fn new(tris: &[[Vec3; 3]]) -> Referee {
        Referee {
            tris: tris.to_vec(),
            tree: BoxTree::new(tris),
        }
    }

    fn candidates(&self, r: &Ray, out: &mut Vec<usize>) {
        self.tree.candidates(r, out);
    }

    /// The exact answer over `cands` for a ray `(o, d)` on `[tnear, tfar]`.
    fn nearest_among(&self, cands: &[usize], o: Vec3, d: Vec3, tnear: f32, tfar: f32) -> Answer {
        let mut best: Option<Ratio> = None;
        let mut set: Vec<usize> = Vec::new();
        let mut boundary = false;
        for &k in cands {
            let h = exact::test(o, d, &self.tris[k]);
            let Some(t) = h.t else { continue };
            if h.inside == Inside::Outside
                || t.cmp_f32(tnear) == Ordering::Less
                || t.cmp_f32(tfar) == Ordering::Greater
            {
                continue;
            }
            let ord = best.as_ref().map_or(Ordering::Less, |b| t.cmp_exact(b));
            if ord == Ordering::Less {
                best = Some(t);
                set.clear();
                boundary = false;
            }
            if ord != Ordering::Greater {
                set.push(k);
                boundary |= h.inside == Inside::Boundary;
            }
        }
        set.sort_unstable();
        Answer {
            nearest: set,
            t: best,
            boundary,
        }
    }

    /// The exact answer to `r` (invalid rays miss, as every backend treats them).
    pub fn answer(&self, r: &Ray) -> Answer {
        if !r.is_valid() {
            return Answer {
                nearest: Vec::new(),
                t: None,
                boundary: false,
            };
        }
        let mut c = Vec::new();
        self.candidates(r, &mut c);
        self.nearest_among(&c, r.org, r.dir, r.tnear, r.tfar)
    }

    /// Whether any triangle is met on `[tnear, tfar]`, exactly.
    pub fn occluded(&self, r: &Ray) -> bool {
        self.answer(r).is_hit()
    }

    /// The verdict on a backend's nearest hit `prim` (negative: a miss).
    pub fn verdict(&self, r: &Ray, prim: i32, want: &Answer) -> Verdict {
        let ok = |a: &Answer| {
            if prim < 0 {
                !a.is_hit()
            } else {
                a.nearest.contains(&(prim as usize))
            }
        };
        if ok(want) {
            return if want.is_tie() {
                Verdict::Tie
            } else {
                Verdict::Right
            };
        }
        if !r.is_valid() {
            return Verdict::Wrong;
        }
        // A triangle the ray meets within the bound, where the exact ray meets nothing, or
        // at a t in front of the nearest's or within the bound behind it: a ray that near
        // meets it, and the kernel's t may order the two either way.
        if prim >= 0 && self.outside_ulps(r, prim as usize) <= KERNEL_K {
            let Some(tp) = self.exact_t(r, prim as usize) else {
                return Verdict::Wrong;
            };
            let Some(tm) = want.t.as_ref() else {
                return Verdict::Rounding;
            };
            // The gap as a distance from the triangle's plane (a grazing ray's plane t
            // moves by the lateral rounding over the cosine).
            let gap = (tp.to_f64() - tm.to_f64()) * self.cos_len(r, prim as usize);
            let ulp = f64::from(f32::EPSILON) * 0.5 * self.far(r, prim as usize);
            if gap <= KERNEL_K * ulp {
                return Verdict::Rounding;
            }
        }
        let involved: Vec<usize> = want
            .nearest
            .iter()
            .copied()
            .chain((prim >= 0).then_some(prim as usize))
            .collect();
        let mut c = Vec::new();
        self.candidates(r, &mut c);
        if self.nearby(r, &c, &involved, &ok) {
            Verdict::Rounding
        } else {
            Verdict::Wrong
        }
    }

    /// The verdict on a backend's occlusion answer.
    pub fn occlusion_verdict(&self, r: &Ray, occluded: bool, want: &Answer) -> Verdict {
        if occluded == want.is_hit() {
            return Verdict::Right;
        }
        if !r.is_valid() {
            return Verdict::Wrong;
        }
        let ok = |a: &Answer| a.is_hit() == occluded;
        let mut c = Vec::new();
        self.candidates(r, &mut c);
        // Occluded where the exact ray meets nothing: some triangle within the bound, its
        // plane met inside the interval (4 ulps of slack at its ends).
        let within = |k: usize| {
            let Some(t) = self.exact_t(r, k).map(|t| t.to_f64()) else {
                return false;
            };
            let slack = 4.0 * f64::from(f32::EPSILON);
            self.outside_ulps(r, k) <= KERNEL_K
                && t >= r.tnear as f64 * (1.0 - slack)
                && t <= r.tfar as f64 * (1.0 + slack)
        };
        if occluded && c.iter().any(|&k| within(k)) {
            return Verdict::Rounding;
        }
        // The triangles an occluding answer may have met: those the ray passes within
        // 2⁻¹⁰ of their size-and-distance scale (the bound is far smaller).
        let near = c.iter().copied().filter(|&k| {
            exact::test(r.org, r.dir, &self.tris[k]).margin.abs() < self.far(r, k) / 1024.0
        });
        let involved: Vec<usize> = want.nearest.iter().copied().chain(near).collect();
        if self.nearby(r, &c, &involved, &ok) {
            Verdict::Rounding
        } else {
            Verdict::Wrong
        }
    }

    /// Whether some ray within the kernel's bound (module doc) gets an answer `ok` accepts,
    /// over the candidates `c` of `r` (a superset of what any such ray can meet).
    fn nearby(
        &self,
        r: &Ray,
        c: &[usize],
        involved: &[usize],
        ok: &dyn Fn(&Answer) -> bool,
    ) -> bool {
        let dl = r.dir.as_dvec3().length();
        // δ: the largest angle any involved triangle's rounding allows.
        let mut delta: f64 = 0.0;
        for &k in involved {
            let t = self.exact_t(r, k).map_or(0.0, |t| t.to_f64());
            let far = self.far(r, k);
            if t > 0.0 {
                delta = delta.max(KERNEL_K * f64::from(f32::EPSILON) * 0.5 * far / (t * dl));
            }
        }
        let d = r.dir.as_dvec3();
        let e1 = d.any_orthonormal_vector();
        let e2 = d.normalize().cross(e1);
        let step = |x: f32, n: i32| {
            if x.is_finite() && x > 0.0 {
                f32::from_bits((x.to_bits() as i32 + n) as u32)
            } else {
                x
            }
        };
        let intervals = [
            (r.tnear, r.tfar),
            (step(r.tnear, -4), step(r.tfar, 4)),
            (step(r.tnear, 4), step(r.tfar, -4)),
        ];
        for (tn, tf) in intervals {
            if ok(&self.nearest_among(c, r.org, r.dir, tn, tf)) {
                return true;
            }
            if delta == 0.0 {
                continue;
            }
            for radius in [delta, 0.5 * delta] {
                for j in 0..16 {
                    let a = j as f64 * std::f64::consts::TAU / 16.0;
                    let dd = d + (e1 * a.cos() + e2 * a.sin()) * (radius * dl);
                    let dd = dd.as_vec3();
                    if ok(&self.nearest_among(c, r.org, dd, tn, tf)) {
                        return true;
                    }
                }
            }
        }
        false
    }

    /// `max‖p − o‖∞` over `prim`'s vertices: the size the kernel's rounding is relative to.
    fn far(&self, r: &Ray, prim: usize) -> f64 {
        let o = r.org.as_dvec3();
        self.tris[prim]
            .iter()
            .map(|p| (p.as_dvec3() - o).abs().max_element())
            .fold(0.0, f64::max)
    }

    /// `|n · d| / |n|`: how far a unit of t moves the point `o + t·d` off `prim`'s plane.
    fn cos_len(&self, r: &Ray, prim: usize) -> f64 {
        let p = self.tris[prim].map(|v| v.as_dvec3());
        let n = (p[1] - p[0]).cross(p[2] - p[0]);
        n.dot(r.dir.as_dvec3()).abs() / n.length()
    }

    /// The exact plane t of `prim` for `r`.
    fn exact_t(&self, r: &Ray, prim: usize) -> Option<Ratio> {
        exact::plane_t(r.org, r.dir, self.tris.get(prim)?)
    }

    /// The distance from the hit point `o + t·d` to the exact plane of `prim`, in ulps
    /// (`2⁻²⁴`) of `max‖p − o‖∞`: the t error a kernel that rounds each sheared vertex by a
    /// few ulps of the neighbourhood can promise, however grazing the ray (the error along
    /// the ray is this over the cosine of the angle to the normal).
    pub fn plane_ulps(&self, r: &Ray, prim: usize, t: f32) -> Option<f64> {
        let te = self.exact_t(r, prim)?.to_f64();
        let ulp = f64::from(f32::EPSILON) * 0.5 * self.far(r, prim);
        Some((t as f64 - te).abs() * self.cos_len(r, prim) / ulp)
    }

    /// How far `r` passes outside `prim`'s triangle (0 inside), in ulps (`2⁻²⁴`) of the
    /// neighbourhood's size `max‖p − o‖∞`: what a wrong answer would need of rounding.
    pub fn outside_ulps(&self, r: &Ray, prim: usize) -> f64 {
        let Some(tri) = self.tris.get(prim) else {
            return f64::INFINITY;
        };
        let far = self.far(r, prim);
        let h = exact::test(r.org, r.dir, tri);
        let dist = if h.inside == Inside::Outside {
            -h.margin
        } else {
            0.0
        };
        (dist / (far * f64::from(f32::EPSILON) * 0.5)).max(0.0)
    }

    /// The exact t of `prim`'s plane for `r`, correctly rounded to f32.
    pub fn t_of(&self, r: &Ray, prim: usize) -> Option<f32> {
        exact::plane_t(r.org, r.dir, self.tris.get(prim)?).map(|t| t.to_f32())
    }

    /// The exact hit of `r`, as a backend reports one: the lowest prim of the nearest set,
    /// its t correctly rounded, its barycentrics (f64, rounded); `None` for a miss.
    pub fn hit(&self, r: &Ray) -> Option<(f32, f32, f32, i32)> {
        let a = self.answer(r);
        let k = *a.nearest.first()?;
        let (u, v) = exact::barycentrics(r.org, r.dir, &self.tris[k]);
        Some((a.t?.to_f32(), u as f32, v as f32, k as i32))
    }
}

/// The referee as a (slow) reference tracer: `--backend exact`. Its hits are the exact
/// answers ([`Referee::hit`]); it has no packets, so every mode traces single rays.
impl crate::accel::Intersector for Referee {
    fn name(&self) -> &'static str {
        "exact"
    }
    fn triangle_count(&self) -> usize {
        self.tris.len()
    }
    fn intersect1(&self, ray: &Ray) -> crate::accel::Hit {
        self.hit(ray)
            .map_or(crate::accel::Hit::MISS, |(t, u, v, prim)| {
                crate::accel::Hit { t, u, v, prim }
            })
    }
    fn occluded1(&self, ray: &Ray) -> bool {
        self.occluded(ray)
    }
    fn intersect(
        &self,
        rays: &crate::accel::RayBatch,
        hits: &mut crate::accel::HitBatch,
        _: crate::accel::TraceMode,
        _: crate::accel::Coherence,
    ) {
        use rayon::prelude::*;
        let h: Vec<crate::accel::Hit> = (0..rays.len())
            .into_par_iter()
            .map(|i| self.intersect1(&rays.get(i)))
            .collect();
        hits.reset(rays.len());
        for (i, x) in h.into_iter().enumerate() {
            hits.set(i, x);
        }
    }
    fn occluded(
        &self,
        rays: &crate::accel::RayBatch,
        out: &mut Vec<bool>,
        _: crate::accel::TraceMode,
        _: crate::accel::Coherence,
    ) {
        use rayon::prelude::*;
        *out = (0..rays.len())
            .into_par_iter()
            .map(|i| self.occluded1(&rays.get(i)))
            .collect();
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Two triangles sharing the edge x = y of the unit square at z = 2, and a third
    /// behind them at z = 3 (the agreement tests use it too).
    pub(crate) fn square() -> Vec<[Vec3; 3]> {
        let p = |x, y, z| Vec3::new(x, y, z);
        vec![
            [p(0.0, 0.0, 2.0), p(1.0, 0.0, 2.0), p(1.0, 1.0, 2.0)],
            [p(0.0, 0.0, 2.0), p(1.0, 1.0, 2.0), p(0.0, 1.0, 2.0)],
            [p(-5.0, -5.0, 3.0), p(5.0, -5.0, 3.0), p(0.0, 5.0, 3.0)],
        ]
    }

    fn down(x: f32, y: f32) -> Ray {
        Ray::new(Vec3::new(x, y, 0.0), Vec3::Z, 0.0, f32::INFINITY)
    }

    #[test]
    fn the_shared_edge_is_an_exact_tie_and_a_leak_is_wrong() {
        let tris = square();
        let r = Referee::new(&tris);
        let ray = down(0.5, 0.5);
        let a = r.answer(&ray);
        assert_eq!(a.nearest, vec![0, 1]);
        assert!(a.is_tie() && a.boundary);
        assert_eq!(a.t.as_ref().unwrap().to_f32(), 2.0);
        assert_eq!(r.verdict(&ray, 0, &a), Verdict::Tie);
        assert_eq!(r.verdict(&ray, 1, &a), Verdict::Tie);
        // Through the shared edge to the triangle behind: no nearby ray does that.
        assert_eq!(r.verdict(&ray, 2, &a), Verdict::Wrong);
        assert_eq!(r.verdict(&ray, -1, &a), Verdict::Wrong);
    }

    #[test]
    fn one_ulp_off_the_edge_the_neighbour_is_rounding_and_the_far_one_wrong() {
        let tris = square();
        let r = Referee::new(&tris);
        let x = 0.5 + f32::EPSILON * 0.5;
        let ray = down(x, 0.5);
        let a = r.answer(&ray);
        assert_eq!(a.nearest, vec![0], "x > y: the lower triangle");
        assert_eq!(r.verdict(&ray, 0, &a), Verdict::Right);
        assert_eq!(r.verdict(&ray, 1, &a), Verdict::Rounding);
        assert_eq!(r.verdict(&ray, 2, &a), Verdict::Wrong);
        // Far inside: the neighbour is wrong too.
        let ray = down(0.7, 0.2);
        let a = r.answer(&ray);
        assert_eq!(r.verdict(&ray, 1, &a), Verdict::Wrong);
    }

    /// A lone outer edge: a ray exactly on it hits (closed triangles); a miss there is
    /// the answer of a ray a hair outside, so rounding; far outside it is right.
    #[test]
    fn an_outer_edge_grazed_exactly_is_hit_and_a_miss_there_is_rounding() {
        let tris = square()[..2].to_vec();
        let r = Referee::new(&tris);
        let ray = down(1.0, 0.5);
        let a = r.answer(&ray);
        assert_eq!(a.nearest, vec![0]);
        assert!(a.boundary && !a.is_tie());
        assert_eq!(r.verdict(&ray, -1, &a), Verdict::Rounding);
        let ray = down(1.5, 0.5);
        let a = r.answer(&ray);
        assert!(!a.is_hit());
        assert_eq!(r.verdict(&ray, -1, &a), Verdict::Right);
        assert_eq!(r.verdict(&ray, 0, &a), Verdict::Wrong);
    }
}
