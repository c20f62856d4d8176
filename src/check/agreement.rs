//! Agreement of two hit sets for the same rays (native against Embree), each backend
//! judged against the exact answer ([`super::referee`]): the figures `packtrace check`
//! prints and the agreement tests assert.
//!
//! The rule: a backend fails only for its own errors. Its answer on a ray is wrong when it
//! is neither the exact answer, nor one of an exact tie's triangles, nor the exact answer of
//! a ray within its kernel's rounding bound ([`super::referee::KERNEL_K`]); its t error is
//! counted in ulps of the exact t of the triangle it names, correctly rounded. Where the
//! two backends give the same triangle they are taken at their word on which (both
//! judged exactly only with `exact_all`), and only their t is held to the exact one.
//! Differences between the backends are reported as information and fail nothing.

use super::exact::ulps;
use super::referee::{Referee, Verdict};
use crate::accel::{Hit, HitBatch, Ray, RayBatch};
use rayon::prelude::*;

/// The native kernel's bound on t, in ulps of the exact t of the triangle it names,
/// correctly rounded: at p99.9 of a set's hits and at the most. The last stage of the
/// native kernels recomputes each hit's t from the triangle's plane in f64 and rounds it
/// once (`accel::traverse::triangle::refine_hit`), so it is the correctly rounded t but
/// where f64's own rounding, 2⁻²⁹ of an f32 ulp per operation, tips a value that lies
/// almost exactly halfway between two floats. The hit point's distance from the exact
/// plane, in ulps of the neighbourhood's size, is reported beside it (information).
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Bounds {
    pub t_ulps_p999: u64,
    pub t_ulps_max: u64,
}

impl Default for Bounds {
    fn default() -> Self {
        Self {
            t_ulps_p999: 1,
            t_ulps_max: 2,
        }
    }
}

/// A ray a backend answered wrong: its index, the answer `(t, prim)`, the exact nearest
/// set, and how far the ray passes outside the answer's triangle, in ulps of the
/// neighbourhood ([`Referee::outside_ulps`]).
pub type WrongRay = (usize, (f32, i32), Vec<usize>, f64);

/// How one backend's answers stand against the exact ones.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Judged {
    /// Rays whose answer was judged exactly (the disagreeing ones, or all).
    pub judged: usize,
    pub right: usize,
    pub tie: usize,
    pub rounding: usize,
    pub wrong: usize,
    /// Hits whose t was held to the exact t of their triangle.
    pub t_hits: usize,
    /// t against the exact t correctly rounded, in ulps of t (held to [`Bounds`]), and
    /// relative.
    pub t_ulps_p999: u64,
    pub t_ulps_max: u64,
    pub t_rel_p999: f64,
    pub t_rel_max: f64,
    /// Distance of the hit point from the exact plane, in ulps of the neighbourhood's size
    /// `max‖p − o‖∞` (information: what an f32 kernel without the f64 stage can promise).
    pub plane_ulps_p999: f64,
    pub plane_ulps_max: f64,
    /// Up to five wrong rays.
    pub wrong_rays: Vec<WrongRay>,
}

impl Judged {
    fn add(&mut self, v: Verdict) {
        self.judged += 1;
        match v {
            Verdict::Right => self.right += 1,
            Verdict::Tie => self.tie += 1,
            Verdict::Rounding => self.rounding += 1,
            Verdict::Wrong => self.wrong += 1,
        }
    }

    /// One line: the verdicts, then the hit points and t against the exact ones.
    pub fn line(&self) -> String {
        format!(
            "judged {}: right {}, tie {}, rounding {}, wrong {}; t of {} hits against the exact t: p99.9 {} ulps (rel {:.1e}), max {} ulps (rel {:.1e}); off the exact plane p99.9 {:.2} max {:.2} ulps of the neighbourhood",
            self.judged,
            self.right,
            self.tie,
            self.rounding,
            self.wrong,
            self.t_hits,
            self.t_ulps_p999,
            self.t_rel_p999,
            self.t_ulps_max,
            self.t_rel_max,
            self.plane_ulps_p999,
            self.plane_ulps_max
        )
    }

    /// This backend's failures against `b`.
    fn failures(&self, who: &str, b: &Bounds) -> Vec<String> {
        let mut f = Vec::new();
        if self.wrong > 0 {
            f.push(format!(
                "{who} wrong on {} rays against the exact answer (first: {:?})",
                self.wrong, self.wrong_rays
            ));
        }
        if self.t_ulps_p999 > b.t_ulps_p999 {
            f.push(format!(
                "{who} t error p99.9 {} ulps of the exact t > {}",
                self.t_ulps_p999, b.t_ulps_p999
            ));
        }
        if self.t_ulps_max > b.t_ulps_max {
            f.push(format!(
                "{who} t error max {} ulps of the exact t > {}",
                self.t_ulps_max, b.t_ulps_max
            ));
        }
        f
    }
}

/// One disagreement, with both records.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Disagreement {
    pub index: usize,
    pub ray: [f32; 8],
    pub native: (f32, f32, f32, i32),
    pub embree: (f32, f32, f32, i32),
    pub native_verdict: Verdict,
    pub embree_verdict: Verdict,
    /// The exact answer: the triangles met at the least t (more than one: an exact tie at
    /// a shared edge or vertex; none: a miss), and that t correctly rounded.
    pub exact_prims: Vec<usize>,
    pub exact_t: Option<f32>,
}

/// Counts, the two backends' differences (information) and each one's exact verdicts.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Agreement {
    pub rays: usize,
    pub both_hit: usize,
    pub both_miss: usize,
    pub native_only: usize,
    pub embree_only: usize,
    pub same_prim: usize,
    /// Both hit, different prims.
    pub other_prim: usize,
    /// Of those, exact ties (a shared edge or vertex met exactly).
    pub exact_ties: usize,
    /// Relative t difference between the backends where they name the same prim.
    pub diff_t_rel_p999: f64,
    pub diff_t_rel_max: f64,
    /// Largest barycentric difference there, p99.9.
    pub diff_bary_p999: f64,
    pub native: Judged,
    pub embree: Judged,
    pub first: Vec<Disagreement>,
}

impl Agreement {
    /// Share of rays on which both say hit or both say miss; 1 for no rays.
    pub fn hit_miss_fraction(&self) -> f64 {
        if self.rays == 0 {
            return 1.0;
        }
        (self.both_hit + self.both_miss) as f64 / self.rays as f64
    }

    /// Fraction of both-hit rays on the same prim (information).
    pub fn same_prim_fraction(&self) -> f64 {
        if self.both_hit == 0 {
            return 1.0;
        }
        self.same_prim as f64 / self.both_hit as f64
    }

    /// The failed conditions: native's own errors, and Embree's with `strict_embree`.
    #[must_use]
    pub fn failures(&self, b: &Bounds, strict_embree: bool) -> Vec<String> {
        let mut f = self.native.failures("native", b);
        if strict_embree {
            f.extend(self.embree.failures("embree", b));
        }
        f
    }
}

fn rec(h: &Hit) -> (f32, f32, f32, i32) {
    (h.t, h.u, h.v, h.prim)
}

fn ray8(r: &Ray) -> [f32; 8] {
    [
        r.org.x, r.org.y, r.org.z, r.dir.x, r.dir.y, r.dir.z, r.tnear, r.tfar,
    ]
}

/// The p99.9 of `v` (sorted in place; NaN above everything), 0 for none.
fn p999<T: Copy + Default + Key>(v: &mut [T]) -> T {
    if v.is_empty() {
        return T::default();
    }
    v.sort_by(|a, b| a.key_cmp(b));
    v[((v.len() as f64 * 0.999).ceil() as usize).clamp(1, v.len()) - 1]
}

/// A total order for [`p999`].
trait Key {
    fn key_cmp(&self, o: &Self) -> std::cmp::Ordering;
}

impl Key for u64 {
    fn key_cmp(&self, o: &Self) -> std::cmp::Ordering {
        self.cmp(o)
    }
}

impl Key for f64 {
    fn key_cmp(&self, o: &Self) -> std::cmp::Ordering {
        self.total_cmp(o)
    }
}

/// One hit's errors against the exact t of its triangle: t ulps, relative, plane ulps.
type TErr = (u64, f64, f64);

/// The referee's word on one judged ray: each backend's verdict, the exact nearest set and
/// its t correctly rounded.
type Judgement = (Verdict, Verdict, Vec<usize>, Option<f32>);

/// What the referee says of one ray: its [`Judgement`] (None: not judged, the two agree)
/// and each backend's t errors against its own prim's exact t.
type RayJudgement = (Option<Judgement>, [Option<TErr>; 2]);

fn judge_ray(referee: &Referee, r: &Ray, n: &Hit, e: &Hit, exact_all: bool) -> RayJudgement {
    let agree = n.is_hit() == e.is_hit() && (!n.is_hit() || n.prim == e.prim);
    let verdicts = (exact_all || !agree).then(|| {
        let want = referee.answer(r);
        (
            referee.verdict(r, n.prim, &want),
            referee.verdict(r, e.prim, &want),
            want.nearest,
            want.t.map(|t| t.to_f32()),
        )
    });
    let t_err = |h: &Hit| -> Option<TErr> {
        if !h.is_hit() {
            return None;
        }
        let x = referee.t_of(r, h.prim as usize)?;
        let plane = referee.plane_ulps(r, h.prim as usize, h.t)?;
        Some((
            ulps(h.t, x),
            ((h.t as f64 - x as f64) / x as f64).abs(),
            plane,
        ))
    };
    let tn = t_err(n);
    // Same prim and the same t bits: the same error, no second exact t.
    let te = if agree && n.is_hit() && n.t == e.t {
        tn
    } else {
        t_err(e)
    };
    (verdicts, [tn, te])
}

/// Compares `native` and `embree` hits of `rays`, judging each backend against the exact
/// answer on every ray where they disagree (on every ray with `exact_all`), and every hit's
/// t against the exact t of its triangle.
#[must_use]
pub fn compare(
    rays: &RayBatch,
    referee: &Referee,
    native: &HitBatch,
    embree: &HitBatch,
    exact_all: bool,
) -> Agreement {
    let mut a = Agreement {
        rays: rays.len(),
        ..Default::default()
    };
    let judged: Vec<RayJudgement> = (0..rays.len())
        .into_par_iter()
        .map(|i| {
            judge_ray(
                referee,
                &rays.get(i),
                &native.get(i),
                &embree.get(i),
                exact_all,
            )
        })
        .collect();
    let (mut diff_t, mut diff_b) = (Vec::new(), Vec::new());
    let mut t: [(Vec<u64>, Vec<f64>, Vec<f64>); 2] = Default::default();
    for (i, (verdicts, terr)) in judged.into_iter().enumerate() {
        let (n, e) = (native.get(i), embree.get(i));
        match (n.is_hit(), e.is_hit()) {
            (false, false) => a.both_miss += 1,
            (true, false) => a.native_only += 1,
            (false, true) => a.embree_only += 1,
            (true, true) => {
                a.both_hit += 1;
                if n.prim == e.prim {
                    a.same_prim += 1;
                    diff_t.push(((n.t - e.t).abs() / e.t.abs().max(f32::MIN_POSITIVE)) as f64);
                    diff_b.push((n.u - e.u).abs().max((n.v - e.v).abs()) as f64);
                } else {
                    a.other_prim += 1;
                }
            }
        }
        for (k, x) in terr.iter().enumerate() {
            if let Some((u, rel, plane)) = x {
                t[k].0.push(*u);
                t[k].1.push(*rel);
                t[k].2.push(*plane);
            }
        }
        if let Some((vn, ve, nearest, exact_t)) = verdicts {
            if n.is_hit() && e.is_hit() && n.prim != e.prim && nearest.len() > 1 {
                a.exact_ties += 1;
            }
            a.native.add(vn);
            a.embree.add(ve);
            for (j, v, h) in [(&mut a.native, vn, &n), (&mut a.embree, ve, &e)] {
                if v == Verdict::Wrong && j.wrong_rays.len() < 5 {
                    let off = if h.is_hit() {
                        referee.outside_ulps(&rays.get(i), h.prim as usize)
                    } else {
                        0.0
                    };
                    j.wrong_rays.push((i, (h.t, h.prim), nearest.clone(), off));
                }
            }
            let differ = n.is_hit() != e.is_hit() || n.prim != e.prim;
            if differ && a.first.len() < 5 {
                a.first.push(Disagreement {
                    index: i,
                    ray: ray8(&rays.get(i)),
                    native: rec(&n),
                    embree: rec(&e),
                    native_verdict: vn,
                    embree_verdict: ve,
                    exact_prims: nearest.clone(),
                    exact_t,
                });
            }
        }
    }
    a.diff_t_rel_max = diff_t.iter().copied().fold(0.0, f64::max);
    a.diff_t_rel_p999 = p999(&mut diff_t);
    a.diff_bary_p999 = p999(&mut diff_b);
    for (j, (u, rel, plane)) in [&mut a.native, &mut a.embree].into_iter().zip(t.iter_mut()) {
        j.t_hits = u.len();
        j.t_ulps_max = u.iter().copied().max().unwrap_or(0);
        j.t_rel_max = rel.iter().copied().fold(0.0, f64::max);
        j.plane_ulps_max = plane.iter().copied().fold(0.0, f64::max);
        j.t_ulps_p999 = p999(u);
        j.t_rel_p999 = p999(rel);
        j.plane_ulps_p999 = p999(plane);
    }
    a
}

/// Occlusion answers of both backends against the exact answer.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Occlusion {
    pub rays: usize,
    pub native_only: usize,
    pub embree_only: usize,
    pub native: Judged,
    pub embree: Judged,
}

impl Occlusion {
    pub fn agree_fraction(&self) -> f64 {
        if self.rays == 0 {
            return 1.0;
        }
        1.0 - (self.native_only + self.embree_only) as f64 / self.rays as f64
    }

    #[must_use]
    pub fn failures(&self, strict_embree: bool) -> Vec<String> {
        let mut f = Vec::new();
        for (who, j) in [("native", &self.native), ("embree", &self.embree)] {
            if j.wrong > 0 && (who == "native" || strict_embree) {
                f.push(format!(
                    "{who} occlusion wrong on {} rays against the exact answer (first: {:?})",
                    j.wrong,
                    j.wrong_rays.first()
                ));
            }
        }
        f
    }
}

/// Compares occlusion answers, judging each disagreement (every ray with `exact_all`).
#[must_use]
pub fn compare_occlusion(
    rays: &RayBatch,
    referee: &Referee,
    native: &[bool],
    embree: &[bool],
    exact_all: bool,
) -> Occlusion {
    let mut o = Occlusion {
        rays: rays.len(),
        ..Default::default()
    };
    let verdicts: Vec<Option<(Verdict, Verdict, bool)>> = (0..rays.len())
        .into_par_iter()
        .map(|i| {
            (exact_all || native[i] != embree[i]).then(|| {
                let r = rays.get(i);
                let want = referee.answer(&r);
                (
                    referee.occlusion_verdict(&r, native[i], &want),
                    referee.occlusion_verdict(&r, embree[i], &want),
                    want.is_hit(),
                )
            })
        })
        .collect();
    for (i, v) in verdicts.into_iter().enumerate() {
        o.native_only += (native[i] && !embree[i]) as usize;
        o.embree_only += (!native[i] && embree[i]) as usize;
        if let Some((vn, ve, hit)) = v {
            for (j, v, b) in [
                (&mut o.native, vn, native[i]),
                (&mut o.embree, ve, embree[i]),
            ] {
                j.add(v);
                if v == Verdict::Wrong && j.wrong_rays.len() < 5 {
                    let exact = if hit { vec![0] } else { Vec::new() };
                    j.wrong_rays.push((i, (0.0, b as i32 - 1), exact, 0.0));
                }
            }
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    use crate::check::referee::tests::square as tris;

    fn hit(t: f32, prim: i32) -> Hit {
        Hit {
            t,
            u: 0.25,
            v: 0.25,
            prim,
        }
    }

    /// One ray down through the lower triangle (inside, t = 2), a second exactly on the
    /// shared edge: native right on both, Embree wrong on the first (the far triangle) and
    /// in a tie on the second. Native passes; Embree fails only when asked.
    #[test]
    fn each_backend_is_charged_only_its_own_error() {
        let tris = tris();
        let referee = Referee::new(&tris);
        let rays = RayBatch::from_rays(&[
            Ray::new(Vec3::new(0.7, 0.2, 0.0), Vec3::Z, 0.0, 10.0),
            Ray::new(Vec3::new(0.5, 0.5, 0.0), Vec3::Z, 0.0, 10.0),
        ]);
        let (mut n, mut e) = (HitBatch::misses(2), HitBatch::misses(2));
        n.set(0, hit(2.0, 0));
        e.set(0, hit(3.0, 2));
        n.set(1, hit(2.0, 0));
        e.set(1, hit(2.0, 1));
        let a = compare(&rays, &referee, &n, &e, false);
        assert_eq!((a.native.right, a.native.tie, a.native.wrong), (1, 1, 0));
        assert_eq!((a.embree.wrong, a.embree.tie), (1, 1));
        assert_eq!(a.exact_ties, 1);
        let b = Bounds::default();
        assert!(
            a.failures(&b, false).is_empty(),
            "{:?}",
            a.failures(&b, false)
        );
        assert_eq!(a.failures(&b, true).len(), 1);
        // Swapped: native is the one that is wrong.
        let a = compare(&rays, &referee, &e, &n, false);
        assert_eq!(a.failures(&b, false).len(), 1);
    }

    /// t is counted in ulps of the exact t (2.0 exactly, then 3 and 40 floats above it) and
    /// as the hit point's distance from the exact plane in ulps of the neighbourhood.
    #[test]
    fn t_errors_are_counted_in_ulps_of_the_exact_t() {
        let tris = tris();
        let referee = Referee::new(&tris);
        let rays =
            RayBatch::from_rays(&[Ray::new(Vec3::new(0.7, 0.2, 0.0), Vec3::Z, 0.0, 10.0); 3]);
        let up = |k: u32| f32::from_bits(2.0f32.to_bits() + k);
        let (mut n, mut e) = (HitBatch::misses(3), HitBatch::misses(3));
        for (i, k) in [0, 3, 40].into_iter().enumerate() {
            n.set(i, hit(up(k), 0));
            e.set(i, hit(2.0, 0));
        }
        let a = compare(&rays, &referee, &n, &e, false);
        assert_eq!((a.native.t_ulps_max, a.embree.t_ulps_max), (40, 0));
        // Straight down onto z = 2 from z = 0: 40 ulps of t (2⁻²² each) off the plane, and
        // the neighbourhood's size is 2 (2⁻²⁴ of it is 2⁻²³): 80 of its ulps.
        assert_eq!(a.native.plane_ulps_max, 80.0);
        let f = a.failures(&Bounds::default(), false);
        assert!(f.iter().any(|m| m.contains("p99.9 40 ulps")), "{f:?}");
        assert!(f.iter().any(|m| m.contains("max 40 ulps")), "{f:?}");
        // Judged on every ray: all right.
        let a = compare(&rays, &referee, &n, &e, true);
        assert_eq!((a.native.judged, a.native.right), (3, 3));
    }

    #[test]
    fn occlusion_is_judged_exactly() {
        let tris = tris();
        let referee = Referee::new(&tris);
        let rays = RayBatch::from_rays(&[
            Ray::new(Vec3::new(0.7, 0.2, 0.0), Vec3::Z, 0.0, 1.5),
            Ray::new(Vec3::new(0.7, 0.2, 0.0), Vec3::Z, 0.0, 2.5),
        ]);
        let o = compare_occlusion(&rays, &referee, &[false, true], &[true, true], false);
        assert_eq!((o.embree_only, o.native.right, o.embree.wrong), (1, 1, 1));
        assert!(o.failures(false).is_empty());
        assert_eq!(o.failures(true).len(), 1);
    }
}
