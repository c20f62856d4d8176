//! Packets over the 8-wide tree (Embree's hybrid packet kernels): at each wide node the
//! packet's lanes meet the eight child boxes one child at a time, each test across all
//! lanes, and every pending child carries the mask of the lanes that reached it. One wide
//! node stands for up to seven BVH2 nodes, so a packet makes fewer box tests and stack
//! steps than on the BVH2 ([`crate::accel::traverse::packet`]), where a pair of siblings is one step.
//! A packet with an interval bound ([`crate::accel::traverse::frustum::Frustum`]) first culls
//! the eight children against it in one test.

use crate::accel::build::blocks::TriangleSoa;
use crate::accel::build::bvh::Bvh;
use crate::accel::build::wide::WideNode;
use crate::accel::stats::Stats;
use crate::accel::traverse::frustum::Frustum;
use crate::accel::traverse::packet::{occlude_leaf, Packet};
use crate::accel::traverse::prefetch::prefetch_children;
use crate::accel::traverse::stack::Stack;
use crate::math::lanes::{bits, mask_from_bits, F32s};

/// Stack entries: at most seven pending children per wide level, 1024 as in the
/// single-ray walk.
const STACK: usize = 1024;

/// Occlusion of the packet over the wide tree: bit i set when lane i's segment is blocked.
/// Leaf children are tested as soon as lanes reach them (an early block ends those lanes'
/// walk), inner children are pushed with their lane masks.
///
/// With a `bound` of the packet's rays (a [`Frustum`] that never culls a box a lane's own
/// test accepts), each node first meets the bound in one eight-wide test, and only the
/// children it keeps meet the lanes one by one: the same nodes are visited, with fewer box
/// tests when the bound is tight.
#[inline(always)]
pub fn occluded<S: Stats>(
    bvh: &Bvh,
    wide: &[WideNode],
    p: &Packet,
    bound: Option<&Frustum>,
    stats: &mut S,
) -> u32 {
    match bound {
        Some(f) => walk(bvh, wide, p, &Bounded(f, f.far(p, p.tfar)), stats),
        None => walk(bvh, wide, p, &Filled, stats),
    }
}

/// The children of a wide node that the walk tests lane by lane, and the rows of a leaf
/// it tests.
trait Candidates {
    fn of(&self, n: &WideNode) -> u32;
    fn rows(&self, tris: &TriangleSoa, first: usize, count: usize) -> u32;
}

/// Every filled slot.
struct Filled;

impl Candidates for Filled {
    #[inline(always)]
    fn of(&self, n: &WideNode) -> u32 {
        n.filled()
    }
    #[inline(always)]
    fn rows(&self, _: &TriangleSoa, _: usize, count: usize) -> u32 {
        (1u32 << count) - 1
    }
}

/// The slots a bound meets before its far distance.
struct Bounded<'a>(&'a Frustum, f32);

impl Candidates for Bounded<'_> {
    #[inline(always)]
    fn of(&self, n: &WideNode) -> u32 {
        self.0.slab8(n, self.1).1
    }
    /// The leaf's rows whose boxes the bound meets ([`Frustum::rows8`]).
    #[inline(always)]
    fn rows(&self, tris: &TriangleSoa, first: usize, count: usize) -> u32 {
        self.0.rows8(tris, first, count, self.1)
    }
}

#[inline(always)]
fn walk<S: Stats>(
    bvh: &Bvh,
    wide: &[WideNode],
    p: &Packet,
    cull: &impl Candidates,
    stats: &mut S,
) -> u32 {
    let mut blocked = 0u32;
    let mut tfar = p.tfar;
    // (wide node, the lanes that reached it)
    let mut stack = Stack::<(u32, u32), STACK>::with((0, p.valid));
    while let Some((e, lanes)) = stack.pop() {
        // Step 1: drop the lanes blocked since the node was pushed.
        let active = lanes & !blocked;
        if active == 0 {
            continue;
        }
        let n = &wide[e as usize];
        stats.node(active.count_ones());
        // Step 2: each child's box for the live lanes; leaves are tested at once (an
        // early block ends those lanes' walk), inner children pushed with their lanes.
        // The candidates' memory is asked for first (shadow packets at 1 M 1.10×,
        // unbounded random-hit occlusion 1.07-1.14×).
        let mut filled = cull.of(n);
        prefetch_children(wide, &bvh.tris, n, filled);
        while filled != 0 {
            let s = filled.trailing_zeros() as usize;
            filled &= filled - 1;
            let lo = [n.min[0][s], n.min[1][s], n.min[2][s]];
            let hi = [n.max[0][s], n.max[1][s], n.max[2][s]];
            let m = bits(p.slab_box(lo, hi, tfar).0) & active & !blocked;
            if m == 0 {
                continue;
            }
            if n.count[s] > 0 {
                stats.tris(n.count[s], m.count_ones());
                let first = n.child[s] as usize;
                let rows = cull.rows(&bvh.tris, first, n.count[s] as usize);
                let hit = occlude_leaf(bvh, p, (first, rows), m);
                if hit != 0 {
                    blocked |= hit;
                    if blocked & p.valid == p.valid {
                        return blocked;
                    }
                    // Blocked lanes get an empty interval: they fail every later box test.
                    tfar = mask_from_bits(hit).select(F32s::splat(f32::NEG_INFINITY), tfar);
                }
            } else {
                stack.push((n.child[s], m));
            }
        }
    }
    blocked
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::accel::build::bvh::BuildQuality;
    use crate::accel::build::wide::collapse;
    use crate::accel::stats::NoStats;
    use crate::accel::traverse::frustum::tests::single_occlusion;
    use crate::accel::{Ray, RayBatch};
    use crate::math::lanes::LANES;
    use crate::math::rng::SplitMix;
    use glam::Vec3;

    /// Over a soup, segments of every length (some invalid lanes, some packets coherent,
    /// some not): the wide packet walk blocks exactly the lanes that single rays find blocked.
    #[test]
    fn wide_packets_block_the_lanes_single_rays_block() {
        let tris = crate::accel::testing::soup(5000, 21, 10.0, 0.8);
        let mut r = SplitMix(22);
        let mut v = |s: f32| Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * s;
        let bvh = Bvh::build(&tris, BuildQuality::Medium).unwrap();
        let wide = collapse(&bvh);
        let (mut blocked, mut free) = (0, 0);
        for k in 0..300 {
            let mut b = RayBatch::default();
            let o = v(12.0) - 1.0;
            for l in 0..LANES {
                let org = if k % 2 == 0 { o } else { v(12.0) - 1.0 };
                let tfar = if l == 7 {
                    -1.0
                } else {
                    0.05 + (l as f32) * 0.07
                };
                b.push(Ray::new(org, v(10.0) - org, 0.0, tfar));
            }
            let p = Packet::load(&b, 0, LANES);
            let want = single_occlusion(&bvh, &wide, &b, 0);
            assert_eq!(
                occluded(&bvh, &wide, &p, None, &mut NoStats),
                want,
                "packet {k}"
            );
            blocked += want.count_ones();
            free += (p.valid & !want).count_ones();
        }
        // Both outcomes are well represented whatever the lane count (the test is not
        // vacuous): each is over 1/12 of the valid lanes (16 lanes: 4 500 valid).
        let valid = 300 * (LANES as u32 - 1);
        assert!(
            blocked > valid / 12 && free > valid / 12,
            "{blocked} blocked, {free} free of {valid}"
        );
    }
}
