//! Tests of `accel/traverse/single.rs`.
use super::*;
use crate::accel::build::wide::{EMPTY, WIDTH};
use crate::math::rng::SplitMix;

/// A node whose slot 0 holds the box `lo..hi` and whose other slots are empty, as the
/// collapse leaves them (inverted boxes).
fn one_box(lo: Vec3, hi: Vec3) -> WideNode {
    let mut n = WideNode {
        min: [[f32::INFINITY; WIDTH]; 3],
        max: [[f32::NEG_INFINITY; WIDTH]; 3],
        child: [EMPTY; WIDTH],
        count: [0; WIDTH],
    };
    for a in 0..3 {
        n.min[a][0] = lo[a];
        n.max[a][0] = hi[a];
    }
    n.child[0] = 1;
    n
}

/// The slab interval of the exact ray in f64 (inputs widened exactly, one rounding per
/// operation, about 1e-16 relative), `[tnear, tfar]` included: whether it is non-empty.
fn meets_f64(o: Vec3, d: Vec3, lo: Vec3, hi: Vec3, tnear: f32, tfar: f32) -> bool {
    let (mut t0, mut t1) = (tnear as f64, tfar as f64);
    for a in 0..3 {
        let (o, d, lo, hi) = (o[a] as f64, d[a] as f64, lo[a] as f64, hi[a] as f64);
        if d == 0.0 {
            if o < lo || o > hi {
                return false;
            }
            continue;
        }
        let (u, v) = ((lo - o) / d, (hi - o) / d);
        t0 = t0.max(u.min(v));
        t1 = t1.min(u.max(v));
    }
    t0 <= t1
}

/// A coordinate of a point on the box's surface: often exactly a min or max (corners
/// and edges, where f32 rounding decides), otherwise inside the slab.
fn surface(r: &mut SplitMix, lo: f32, hi: f32) -> f32 {
    match r.next_f32() {
        x if x < 0.35 => lo,
        x if x < 0.7 => hi,
        x => lo + (hi - lo) * x,
    }
}

/// Whenever the exact ray meets a box (by the f64 slab test), the f32 test with the
/// scaled far reciprocal meets it too: rays from outside aimed at corners, edges and
/// faces of boxes of many sizes and places, flat boxes, rays parallel to an axis. The
/// f32 slab errs by about 3 ulps per distance, f64 by 1e-16, so f64 decides every
/// case but those within 1e-16 of grazing, where the f32 test has 9 ulps to spare.
#[test]
fn box_test_never_misses_a_box_the_exact_ray_meets() {
    let mut r = SplitMix(17);
    let (mut met, mut grazing) = (0, 0);
    for round in 0..200_000 {
        let scale = 10f32.powi((r.next_f32() * 8.0) as i32 - 4);
        let centre = (Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5)
            * 10f32.powi((r.next_f32() * 6.0) as i32 - 2);
        let half = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * scale;
        let (lo, mut hi) = (centre - half, centre + half);
        if r.next_f32() < 0.2 {
            let a = (r.next_f32() * 3.0) as usize % 3;
            hi[a] = lo[a]; // a flat box, as an axis-aligned triangle has
        }
        let target = Vec3::new(
            surface(&mut r, lo.x, hi.x),
            surface(&mut r, lo.y, hi.y),
            surface(&mut r, lo.z, hi.z),
        );
        let mut o = centre
            + (Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5)
                * (scale * 10f32.powi((r.next_f32() * 4.0) as i32));
        if r.next_f32() < 0.15 {
            let a = (r.next_f32() * 3.0) as usize % 3;
            o[a] = target[a]; // parallel to that axis
        }
        let d = (target - o) * if r.next_f32() < 0.5 { 1.0 } else { 0.37 };
        let tfar = if r.next_f32() < 0.5 {
            f32::INFINITY
        } else {
            1e6
        };
        let ray = Ray::new(o, d, 0.0, tfar);
        if !ray.is_valid() {
            continue;
        }
        if (0..3).any(|a| d[a] == 0.0 && o[a] == hi[a]) {
            // In a max plane and parallel to it: (max − o)·1e30 = 0 closes the slab at
            // t = 0 (a documented limit of `slab8`, Embree's `rcp_safe` alike).
            continue;
        }
        let exact = meets_f64(o, d, lo, hi, 0.0, tfar);
        let (_, hits) = Prepared::new(&ray).slab8(&one_box(lo, hi), tfar);
        assert_eq!(hits & !1, 0, "round {round}: an empty slot passed");
        if exact {
            met += 1;
            assert_eq!(hits, 1, "round {round}: o {o:?} d {d:?} box {lo:?}..{hi:?}");
        }
        grazing += (exact && target.cmpeq(lo).any() && target.cmpeq(hi).any()) as u32;
    }
    assert!(
        met > 100_000 && grazing > 1000,
        "met {met}, grazing {grazing}"
    );
}

/// Empty slots are never met, whatever the direction's signs: zero, negative zero,
/// tiny and huge components, and a far distance of infinity.
#[test]
fn empty_slots_are_never_met() {
    let n = one_box(Vec3::splat(-1.0), Vec3::splat(1.0));
    let comps = [0.0, -0.0, 1e-38, -1e-38, 1e-45, 1.0, -1.0, 3e38, -3e38];
    for &x in &comps {
        for &y in &comps {
            for &z in &comps {
                let d = Vec3::new(x, y, z);
                for o in [Vec3::ZERO, Vec3::new(5.0, -7.0, 2.0), Vec3::splat(-1.0)] {
                    let ray = Ray::new(o, d, 0.0, f32::INFINITY);
                    if !ray.is_valid() {
                        continue;
                    }
                    let (_, hits) = Prepared::new(&ray).slab8(&n, f32::INFINITY);
                    assert_eq!(hits & !1, 0, "o {o:?} d {d:?}");
                    if o == Vec3::ZERO {
                        assert_eq!(hits, 1, "from inside the box, d {d:?}");
                    }
                }
            }
        }
    }
}
