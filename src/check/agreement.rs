//! Agreement of two hit sets for the same rays (native against Embree): the figures that
//! `packtrace check` prints and the agreement tests assert.

use crate::accel::traverse::triangle::onto_triangle;
use crate::accel::{Hit, HitBatch, Ray, RayBatch};
use glam::Vec3;

/// Thresholds of the agreement contract.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Thresholds {
    /// Least fraction of rays on which both hit or both miss.
    pub hit_miss: f64,
    /// Least fraction of both-hit rays with the same prim.
    pub same_prim: f64,
    /// Largest p99.9 t error over rays hitting the same prim, relative to the hit's distance
    /// or coordinate magnitude, whichever is larger: `|Δt|·|d| / max(t·|d|, |o + t d|)`.
    /// (Pure `|Δt|/t` is reported too; it is meaningless for hits within a few ulps of the
    /// origin, where both backends are at the limit of f32.)
    pub t_err_p999: f64,
    /// Largest p99.9 barycentric difference where the prims agree.
    pub bary_p999: f64,
    /// Relative t difference under which differing prims count as a tie.
    pub tie: f64,
}

impl Default for Thresholds {
    fn default() -> Self {
        Self {
            hit_miss: 0.9999,
            same_prim: 0.999,
            t_err_p999: 1e-5,
            bary_p999: 1e-4,
            tie: 1e-5,
        }
    }
}

/// One disagreement, with both records.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Disagreement {
    pub index: usize,
    pub ray: [f32; 8],
    pub native: (f32, f32, f32, i32),
    pub embree: (f32, f32, f32, i32),
    pub why: &'static str,
}

/// Counts and error figures.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Agreement {
    pub rays: usize,
    pub both_hit: usize,
    pub both_miss: usize,
    /// Native hits where Embree misses (Embree's robust mode is not fully watertight).
    pub native_only: usize,
    /// Embree hits where native misses: never acceptable on edge/vertex rays.
    pub embree_only: usize,
    pub same_prim: usize,
    /// Differing prims at the same t (within the tie tolerance): shared edges and vertices.
    pub prim_ties: usize,
    /// Differing prims at different t, not excused by the f64 referee.
    pub prim_conflicts: usize,
    /// Differing prims at different t where the f64 referee judges native's answer right
    /// or a tie (a grazing ray within one ulp of a shared edge): excused, see
    /// [`Agreement::excuse_conflicts`].
    pub conflicts_excused: usize,
    /// The rays counted in `prim_conflicts`, for the referee.
    #[serde(skip)]
    pub conflict_rays: Vec<usize>,
    /// Edge/vertex rays (target at t = 1) where native hits at the target and Embree passes
    /// it to hit something behind: Embree slipping through, excused.
    pub embree_leaks: usize,
    /// Whether the set was edge/vertex rays.
    pub edge_rays: bool,
    pub t_rel_max: f64,
    pub t_rel_p999: f64,
    pub t_err_max: f64,
    pub t_err_p999: f64,
    pub bary_max: f64,
    pub bary_p999: f64,
    /// p99.9 distance of each backend's barycentrics from an f64 solution of the same
    /// ray and triangle (same-prim hits): which backend the difference comes from.
    pub native_bary_ref_p999: f64,
    pub embree_bary_ref_p999: f64,
    /// p99.9 error of each backend's t against the f64 plane t of the same ray and
    /// triangle (same-prim hits), in the units of `t_err_p999`.
    pub native_t_ref_p999: f64,
    pub embree_t_ref_p999: f64,
    pub first: Vec<Disagreement>,
}

impl Agreement {
    /// Share of rays on which both say hit or both say miss; 1 for no rays (nothing
    /// disagrees).
    pub fn hit_miss_fraction(&self) -> f64 {
        if self.rays == 0 {
            return 1.0;
        }
        (self.both_hit + self.both_miss) as f64 / self.rays as f64
    }
    /// Hit/miss agreement not counting native-only hits (for edge/vertex rays).
    pub fn hit_miss_fraction_excusing_embree_misses(&self) -> f64 {
        if self.rays == 0 {
            return 1.0;
        }
        (self.both_hit + self.both_miss + self.native_only) as f64 / self.rays as f64
    }
    /// Fraction of both-hit rays on the same prim; on edge/vertex rays ties and Embree
    /// leaks count as agreement (many triangles meet at a vertex).
    pub fn same_prim_fraction(&self) -> f64 {
        if self.both_hit == 0 {
            return 1.0;
        }
        let ok = if self.edge_rays {
            self.same_prim + self.prim_ties + self.embree_leaks
        } else {
            self.same_prim
        };
        ok as f64 / self.both_hit as f64
    }

    /// Excuses the conflicts (different prims at different t) on which `native_ok` says
    /// native's answer is right or a tie by an independent judge (the f64 referee of
    /// [`crate::check::arbiter`]): a conflict is a failure of native only when native is
    /// wrong. Returns how many were excused.
    pub fn excuse_conflicts(&mut self, mut native_ok: impl FnMut(usize) -> bool) -> usize {
        let before = self.conflict_rays.len();
        self.conflict_rays.retain(|&i| !native_ok(i));
        let excused = before - self.conflict_rays.len();
        self.prim_conflicts -= excused;
        self.conflicts_excused += excused;
        excused
    }

    /// The failed conditions (empty: agreement holds). On edge/vertex rays native-only hits
    /// and Embree leaks are excused, native misses where Embree hits are not.
    #[must_use]
    pub fn failures(&self, th: &Thresholds) -> Vec<String> {
        let edge_rays = self.edge_rays;
        let mut f = Vec::new();
        let hm = if edge_rays {
            self.hit_miss_fraction_excusing_embree_misses()
        } else {
            self.hit_miss_fraction()
        };
        if hm < th.hit_miss {
            f.push(format!(
                "hit/miss agreement{} {:.4} % < {:.4} %",
                if edge_rays {
                    " (native-only hits excused)"
                } else {
                    ""
                },
                hm * 100.0,
                th.hit_miss * 100.0
            ));
        }
        if edge_rays && self.embree_only > 0 {
            f.push(format!(
                "{} edge/vertex rays missed natively where Embree hits",
                self.embree_only
            ));
        }
        if self.same_prim_fraction() < th.same_prim {
            f.push(format!(
                "same prim on {:.4} % of both-hit rays < {:.4} %",
                self.same_prim_fraction() * 100.0,
                th.same_prim * 100.0
            ));
        }
        if self.prim_conflicts > 0 {
            f.push(format!(
                "{} rays hit different prims at different t",
                self.prim_conflicts
            ));
        }
        // The t difference is held to the threshold unless it comes from Embree: Embree's
        // own t at least twice as far off the f64 plane t as native's (grazing shadow rays
        // of the teapot: Embree 8.3e-6, native 2.8e-6, difference 1.1e-5), or Embree's own
        // t off f64 by more than the threshold while native's is closer (the glass teapot
        // alone, shadow rays leaving its surface and meeting it again a hair away: Embree
        // 1.05e-5, native 7.7e-6, difference 1.57e-5), as for barycentrics below. Native
        // is held to the f64 t always.
        let embree_t_off = self.embree_t_ref_p999 > 0.0
            && (self.embree_t_ref_p999 >= 2.0 * self.native_t_ref_p999
                || (self.embree_t_ref_p999 > th.t_err_p999
                    && self.embree_t_ref_p999 > self.native_t_ref_p999));
        if !embree_t_off && self.t_err_p999 > th.t_err_p999 {
            f.push(format!(
                "p99.9 t error {:.3e} > {:.1e}",
                self.t_err_p999, th.t_err_p999
            ));
        }
        if self.native_t_ref_p999 > th.t_err_p999 {
            f.push(format!(
                "p99.9 native t error against f64 {:.3e} > {:.1e}",
                self.native_t_ref_p999, th.t_err_p999
            ));
        }
        // Rays aimed at edges and vertices meet triangles at their corners, where Embree's
        // Plücker barycentrics lose digits; there native is held to the f64 solution. So it
        // is wherever Embree's own barycentrics are off against f64 (rays from far away:
        // random-hit origins, teapot 262 k, Embree 1.3e-4 from f64, native 3e-8).
        let embree_off = self.embree_bary_ref_p999 > th.bary_p999;
        if !edge_rays && !embree_off && self.bary_p999 > th.bary_p999 {
            f.push(format!(
                "p99.9 barycentric difference {:.3e} > {:.1e}",
                self.bary_p999, th.bary_p999
            ));
        }
        if self.native_bary_ref_p999 > th.bary_p999 {
            f.push(format!(
                "p99.9 native barycentric error against f64 {:.3e} > {:.1e}",
                self.native_bary_ref_p999, th.bary_p999
            ));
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

/// Barycentrics `(u, v)` of the ray's crossing of the triangle's plane, in f64.
fn bary_f64(r: &Ray, t: &[Vec3; 3]) -> Option<(f64, f64)> {
    let v = |p: Vec3| glam::DVec3::new(p.x as f64, p.y as f64, p.z as f64);
    let (p0, p1, p2, o, d) = (v(t[0]), v(t[1]), v(t[2]), v(r.org), v(r.dir));
    let (e1, e2) = (p1 - p0, p2 - p0);
    let pv = d.cross(e2);
    let det = e1.dot(pv);
    if det == 0.0 {
        return None;
    }
    let tv = o - p0;
    Some(onto_triangle(tv.dot(pv) / det, d.dot(tv.cross(e1)) / det))
}

/// The ray's t at the triangle's plane, in f64.
fn t_f64(r: &Ray, t: &[Vec3; 3]) -> Option<f64> {
    let (p0, p1, p2) = (t[0].as_dvec3(), t[1].as_dvec3(), t[2].as_dvec3());
    let n = (p1 - p0).cross(p2 - p0);
    let dn = r.dir.as_dvec3().dot(n);
    (dn != 0.0).then(|| (p0 - r.org.as_dvec3()).dot(n) / dn)
}

fn p999(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() as f64 * 0.999).ceil() as usize).clamp(1, v.len()) - 1]
}

/// Compares `native` and `embree` hits of `rays`; `edge_rays`: the set aims at t = 1 targets
/// on the surface (see `packtrace rays edges`).
#[must_use]
pub fn compare(
    rays: &RayBatch,
    tris: &[[Vec3; 3]],
    native: &HitBatch,
    embree: &HitBatch,
    th: &Thresholds,
    edge_rays: bool,
) -> Agreement {
    let mut a = Agreement {
        rays: rays.len(),
        edge_rays,
        ..Default::default()
    };
    let mut nref = Vec::new();
    let mut eref = Vec::new();
    let mut trel = Vec::new();
    let mut terr = Vec::new();
    let mut bary = Vec::new();
    let (mut nt, mut et) = (Vec::new(), Vec::new());
    for i in 0..rays.len() {
        let (n, e) = (native.get(i), embree.get(i));
        let mut why = None;
        match (n.is_hit(), e.is_hit()) {
            (false, false) => a.both_miss += 1,
            (true, false) => {
                a.native_only += 1;
                why = Some("native hit, embree miss");
            }
            (false, true) => {
                a.embree_only += 1;
                why = Some("native miss, embree hit");
            }
            (true, true) => {
                a.both_hit += 1;
                let rel = ((n.t - e.t).abs() / e.t.abs().max(f32::MIN_POSITIVE)) as f64;
                if n.prim == e.prim {
                    a.same_prim += 1;
                    trel.push(rel);
                    a.t_rel_max = a.t_rel_max.max(rel);
                    let r = rays.get(i);
                    let len = r.dir.length() as f64;
                    let mag = ((e.t as f64) * len)
                        .max((r.org + r.dir * e.t).length() as f64)
                        .max(f64::MIN_POSITIVE);
                    let err = (n.t - e.t).abs() as f64 * len / mag;
                    terr.push(err);
                    if let Some(t) = tris.get(n.prim as usize).and_then(|t| t_f64(&r, t)) {
                        nt.push((n.t as f64 - t).abs() * len / mag);
                        et.push((e.t as f64 - t).abs() * len / mag);
                    }
                    a.t_err_max = a.t_err_max.max(err);
                    let b = (n.u - e.u).abs().max((n.v - e.v).abs()) as f64;
                    bary.push(b);
                    a.bary_max = a.bary_max.max(b);
                    if let Some((ru, rv)) = tris.get(n.prim as usize).and_then(|t| bary_f64(&r, t))
                    {
                        nref.push((n.u as f64 - ru).abs().max((n.v as f64 - rv).abs()));
                        eref.push((e.u as f64 - ru).abs().max((e.v as f64 - rv).abs()));
                    }
                } else if rel <= th.tie {
                    a.prim_ties += 1;
                } else if edge_rays && (n.t - 1.0).abs() <= 1e-4 && (e.t - 1.0).abs() <= 1e-4 {
                    // Both at the target (t = 1): neighbours of a vertex hit at a grazing angle.
                    a.prim_ties += 1;
                } else if edge_rays && (n.t - 1.0).abs() <= 1e-5 && e.t > 1.0 + 1e-5 {
                    a.embree_leaks += 1;
                } else {
                    a.prim_conflicts += 1;
                    a.conflict_rays.push(i);
                    why = Some("different prims at different t");
                }
            }
        }
        if let Some(w) = why {
            if a.first.len() < 5 {
                a.first.push(Disagreement {
                    index: i,
                    ray: ray8(&rays.get(i)),
                    native: rec(&n),
                    embree: rec(&e),
                    why: w,
                });
            }
        }
    }
    a.t_rel_p999 = p999(&mut trel);
    a.t_err_p999 = p999(&mut terr);
    a.native_bary_ref_p999 = p999(&mut nref);
    a.embree_bary_ref_p999 = p999(&mut eref);
    a.bary_p999 = p999(&mut bary);
    a.native_t_ref_p999 = p999(&mut nt);
    a.embree_t_ref_p999 = p999(&mut et);
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A t difference that is Embree's own error (against the f64 plane t) is excused;
    /// the same difference from native fails twice (difference and native against f64).
    #[test]
    fn a_t_difference_is_charged_to_the_backend_it_comes_from() {
        let tri = [
            Vec3::new(-1.0, -1.0, 2.0),
            Vec3::new(1.0, -1.0, 2.0),
            Vec3::new(0.0, 1.0, 2.0),
        ];
        let rays = RayBatch::from_rays(&[Ray::new(Vec3::ZERO, Vec3::Z, 0.0, 10.0); 4]);
        let hit = |t| Hit {
            t,
            u: 0.25,
            v: 0.5,
            prim: 0,
        };
        let (mut exact, mut off) = (HitBatch::misses(4), HitBatch::misses(4));
        for i in 0..4 {
            exact.set(i, hit(2.0));
            off.set(i, hit(2.0 * (1.0 + 1e-4)));
        }
        let th = Thresholds::default();
        let a = compare(&rays, &[tri], &exact, &off, &th, false);
        assert!(a.t_err_p999 > th.t_err_p999 && a.embree_t_ref_p999 > th.t_err_p999);
        assert_eq!(a.failures(&th), Vec::<String>::new(), "Embree's own error");
        let b = compare(&rays, &[tri], &off, &exact, &th, false);
        assert_eq!(b.failures(&th).len(), 2, "{:?}", b.failures(&th));
    }

    /// Both off the f64 t, on opposite sides: native within the threshold and the closer,
    /// Embree past it. The difference (past the threshold) is Embree's; swapped, native is
    /// past the threshold against f64 and fails.
    #[test]
    fn a_t_difference_beside_embree_past_the_threshold_is_embrees() {
        let tri = [
            Vec3::new(-1.0, -1.0, 2.0),
            Vec3::new(1.0, -1.0, 2.0),
            Vec3::new(0.0, 1.0, 2.0),
        ];
        let rays = RayBatch::from_rays(&[Ray::new(Vec3::ZERO, Vec3::Z, 0.0, 10.0); 4]);
        let at = |t| Hit {
            t,
            u: 0.25,
            v: 0.5,
            prim: 0,
        };
        let (mut native, mut embree) = (HitBatch::misses(4), HitBatch::misses(4));
        for i in 0..4 {
            native.set(i, at(2.0 * (1.0 - 8e-6)));
            embree.set(i, at(2.0 * (1.0 + 1.2e-5)));
        }
        let th = Thresholds::default();
        let a = compare(&rays, &[tri], &native, &embree, &th, false);
        assert!(a.t_err_p999 > th.t_err_p999, "{a:?}");
        assert!(a.native_t_ref_p999 < th.t_err_p999 && a.embree_t_ref_p999 > th.t_err_p999);
        assert!(
            a.embree_t_ref_p999 < 2.0 * a.native_t_ref_p999,
            "not the 2x case"
        );
        assert_eq!(a.failures(&th), Vec::<String>::new());
        let b = compare(&rays, &[tri], &embree, &native, &th, false);
        assert!(
            !b.failures(&th).is_empty(),
            "native past the threshold fails"
        );
    }

    #[test]
    fn counts_each_case() {
        let rays = RayBatch::from_rays(&[Ray::new(Vec3::ZERO, Vec3::X, 0.0, 1.0); 5]);
        let mut n = HitBatch::misses(5);
        let mut e = HitBatch::misses(5);
        let h = |t, p| Hit {
            t,
            u: 0.1,
            v: 0.2,
            prim: p,
        };
        n.set(0, h(1.0, 3));
        e.set(0, h(1.0, 3));
        n.set(1, h(1.0, 3));
        e.set(2, h(2.0, 1));
        n.set(3, h(2.0, 4));
        e.set(3, h(2.0, 5));
        let a = compare(&rays, &[], &n, &e, &Thresholds::default(), true);
        assert_eq!(
            (
                a.both_hit,
                a.both_miss,
                a.native_only,
                a.embree_only,
                a.same_prim,
                a.prim_ties
            ),
            (2, 1, 1, 1, 1, 1)
        );
        assert_eq!(a.first.len(), 2);
        let f = a.failures(&Thresholds::default());
        assert!(f.iter().any(|s| s.contains("missed natively")));
    }
}
