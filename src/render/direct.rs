//! The frames of hits on direct patches ([`crate::scene::Scene::direct`]): the point
//! `Q(u, v)` at the hit's patch parameters, evaluated in f64 and rounded once, its rounding
//! bound, and the analytic normal `∂Q/∂u × ∂Q/∂v` (Dolezal §5), turned outward by the
//! patch's vote, as both the geometric and the shading normal.

use super::shade::{Frame, GAMMA7};
use crate::accel::{Hit, Ray};
use crate::geometry::subpatch::{eval_grid, grid};
use crate::scene::DirectPatch;

/// The frame of `hit` on the direct patch `d` (its prim).
pub fn direct_frame(d: &DirectPatch, ray: &Ray, hit: &Hit) -> Frame {
    let (q, qu, qv) = eval_grid(&grid(&d.patch), hit.u as f64, hit.v as f64);
    let p = q.as_vec3();
    // One rounding of an f64 point on the surface: γ7·max|p| covers it with room, and is
    // the floor the triangle frames use.
    let p_err = glam::Vec3::splat(GAMMA7 * p.abs().max_element());
    let n = qu.cross(qv);
    let n = if n.length() > 1e-12 * qu.length().max(qv.length()).powi(2) {
        n.normalize().as_vec3()
    } else {
        // A collapsed edge (the lid knob's pole, the bottom's centre): the limit normal.
        d.patch.normal(hit.u, hit.v)
    };
    let raw_ng = if d.outward { n } else { -n };
    let entering = raw_ng.dot(ray.dir) < 0.0;
    Frame {
        p,
        p_err,
        raw_ng,
        ng: if entering { raw_ng } else { -raw_ng },
        entering,
        n_smooth: raw_ng,
    }
}
