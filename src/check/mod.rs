//! Checking one backend against another: agreement statistics over the same rays
//! ([`agreement`]), as `packtrace check` and the agreement tests report them, and an
//! independent f64 referee that says which side is right where they disagree ([`arbiter`]).

pub mod agreement;
pub mod arbiter;

use crate::accel::{HitBatch, RayBatch};
use glam::Vec3;

/// Hands each of `ag`'s conflicting rays (different prims at different t) to the f64
/// referee and excuses those on which native's hit is right or a tie: a ray that grazes a
/// shared edge within one ulp may hit either triangle, each at its own plane's t. Every
/// conflict is judged (they are rare; the referee tests every triangle per ray). Returns
/// how many were excused.
pub fn excuse_judged_conflicts(
    ag: &mut agreement::Agreement,
    rays: &RayBatch,
    tris: &[[Vec3; 3]],
    native: &HitBatch,
) -> usize {
    ag.excuse_conflicts(|i| {
        let (r, n) = (rays.get(i), native.get(i));
        let want = arbiter::reference(tris, r.org, r.dir, r.tnear, r.tfar);
        arbiter::verdict(tris, &r, n.t, n.prim, want) != arbiter::Verdict::Wrong
    })
}

#[cfg(test)]
mod tests {
    use super::agreement::{compare, Thresholds};
    use super::*;
    use crate::accel::{Hit, Ray};

    /// Two triangles, the near one at z = 1 and the far one at z = 2, both under a ray down
    /// the z axis; `native` and `embree` are the hits each side reports.
    fn conflict(native: Hit, embree: Hit) -> agreement::Agreement {
        let tris = [
            [
                Vec3::new(-1.0, -1.0, 1.0),
                Vec3::new(1.0, -1.0, 1.0),
                Vec3::new(0.0, 1.0, 1.0),
            ],
            [
                Vec3::new(-1.0, -1.0, 2.0),
                Vec3::new(1.0, -1.0, 2.0),
                Vec3::new(0.0, 1.0, 2.0),
            ],
        ];
        let mut rays = RayBatch::default();
        rays.push(Ray::new(Vec3::ZERO, Vec3::Z, 0.0, f32::INFINITY));
        let (mut hn, mut he) = (HitBatch::misses(1), HitBatch::misses(1));
        hn.set(0, native);
        he.set(0, embree);
        let th = Thresholds::default();
        let mut ag = compare(&rays, &tris, &hn, &he, &th, false);
        assert_eq!(ag.prim_conflicts, 1, "the set-up is a conflict");
        excuse_judged_conflicts(&mut ag, &rays, &tris, &hn);
        ag
    }

    fn hit(t: f32, prim: i32) -> Hit {
        Hit {
            t,
            u: 0.25,
            v: 0.25,
            prim,
        }
    }

    /// Native right (the near triangle), Embree wrong: the conflict is excused; native
    /// wrong (the far one), Embree right: it stays and fails. (The one-ray set's same-prim
    /// share, 0 %, fails either way: a statistic, not the conflict rule.)
    #[test]
    fn a_conflict_fails_only_where_the_referee_finds_native_wrong() {
        let conflict_failure = |ag: &agreement::Agreement| {
            ag.failures(&Thresholds::default())
                .iter()
                .any(|m| m.contains("different prims at different t"))
        };
        let ag = conflict(hit(1.0, 0), hit(2.0, 1));
        assert_eq!((ag.prim_conflicts, ag.conflicts_excused), (0, 1));
        assert!(!conflict_failure(&ag));
        let ag = conflict(hit(2.0, 1), hit(1.0, 0));
        assert_eq!((ag.prim_conflicts, ag.conflicts_excused), (1, 0));
        assert!(conflict_failure(&ag));
    }
}
