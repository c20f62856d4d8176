//! Packet traversal: `LANES` rays walk the BVH2 together. Box tests run across the rays'
//! lanes; a node is entered while any lane hits it, and each stack entry carries the mask
//! of the lanes that hit it, so leaves only test rays that reached them.

use crate::accel::build::bvh::{Bvh, Node, MAX_DEPTH};
use crate::accel::build::wide::{WideNode, EMPTY};
use crate::accel::stats::Stats;
use crate::accel::traverse::prefetch::{prefetch_block, prefetch_lines};
use crate::accel::traverse::sheared::{leaf8, Sheared1, ROBUST_SCALE};
use crate::accel::traverse::single;
use crate::accel::traverse::stack::Stack;
use crate::accel::traverse::triangle::{intersect_lanes, ShearedRays};
use crate::accel::RayBatch;
use crate::math::lanes::{bits, load, mask_from_bits, F32s, Mask, Vec3s, LANES};

/// Up to `LANES` rays loaded as lanes. Lanes past the batch end and invalid rays are not in
/// `valid` and never report a hit.
pub struct Packet {
    pub o: Vec3s,
    pub d: Vec3s,
    /// Reciprocal directions of the slab tests (tiny components replaced, see
    /// [`crate::accel::traverse::sheared::safe_inv`]).
    pub inv: Vec3s,
    pub tnear: F32s,
    pub tfar: F32s,
    /// Bit i set: lane i holds a valid ray.
    pub valid: u32,
    sheared: ShearedRays,
}

impl Packet {
    /// Loads rays `start .. start + n` of the batch (`n <= LANES`), straight from its SoA
    /// columns. Invalid rays (see [`Ray::is_valid`](crate::accel::Ray::is_valid)) become empty lanes.
    #[inline(always)]
    pub fn load(rays: &RayBatch, start: usize, n: usize) -> Packet {
        let col = |c: &[f32], fill: f32| -> F32s {
            if n == LANES {
                load(c, start)
            } else {
                let mut a = [fill; LANES];
                a[..n].copy_from_slice(&c[start..start + n]);
                F32s::new(a)
            }
        };
        Self::from_lanes(rays, n, col)
    }

    /// Loads the rays `idx` of the batch (`idx.len() <= LANES`; lane i holds ray `idx[i]`),
    /// so that a sorted queue is traced through its order without being copied.
    #[inline(always)]
    pub fn gather(rays: &RayBatch, idx: &[u32]) -> Packet {
        let col = |c: &[f32], fill: f32| -> F32s {
            let mut a = [fill; LANES];
            for (x, &i) in a.iter_mut().zip(idx) {
                *x = c[i as usize];
            }
            F32s::new(a)
        };
        Self::from_lanes(rays, idx.len(), col)
    }

    /// The packet of `n` lanes whose columns `col(column, fill)` reads (`fill` in the
    /// lanes past `n`).
    #[inline(always)]
    fn from_lanes(rays: &RayBatch, n: usize, col: impl Fn(&[f32], f32) -> F32s) -> Packet {
        let o = Vec3s::new(col(&rays.ox, 0.0), col(&rays.oy, 0.0), col(&rays.oz, 0.0));
        let d = Vec3s::new(col(&rays.dx, 1.0), col(&rays.dy, 1.0), col(&rays.dz, 1.0));
        let (tnear, tfar) = (col(&rays.tnear, 1.0), col(&rays.tfar, 0.0));
        let zero = F32s::splat(0.0);
        let finite = o.x.is_finite()
            & o.y.is_finite()
            & o.z.is_finite()
            & d.x.is_finite()
            & d.y.is_finite()
            & d.z.is_finite();
        let nonzero = d.x.simd_ne(zero) | d.y.simd_ne(zero) | d.z.simd_ne(zero);
        // NaN in tnear or tfar fails these comparisons.
        let interval = tnear.simd_ge(zero) & tnear.simd_le(tfar);
        let ok = finite & nonzero & interval;
        let valid = bits(ok) & ((1u32 << n) - 1);
        let okm = mask_from_bits(valid);
        let o = Vec3s::new(
            okm.select(o.x, zero),
            okm.select(o.y, zero),
            okm.select(o.z, zero),
        );
        let one = F32s::splat(1.0);
        let d = Vec3s::new(
            okm.select(d.x, one),
            okm.select(d.y, one),
            okm.select(d.z, one),
        );
        let tnear = okm.select(tnear, one);
        let tfar = okm.select(tfar, zero);
        let tiny = F32s::splat(1e-30);
        let inv = |c: F32s| one / c.abs().simd_lt(tiny).select(tiny.copysign(c), c);
        Packet {
            o,
            d,
            sheared: ShearedRays::new(o, &d),
            inv: Vec3s::new(inv(d.x), inv(d.y), inv(d.z)),
            tnear,
            tfar,
            valid,
        }
    }

    /// Lane `l` prepared for the single-ray leaf test (its axes and shear).
    #[inline(always)]
    pub(crate) fn sheared_lane(&self, l: usize) -> Sheared1 {
        Sheared1::from_lane(&self.sheared, l)
    }

    /// Lane `l` as [`single::nearest_from_lane`] takes it: origin, direction, reciprocal
    /// direction and tnear, and its leaf-test set-up.
    #[inline(always)]
    pub(crate) fn lane_setup(
        &self,
        l: usize,
    ) -> ((glam::Vec3, glam::Vec3, glam::Vec3, f32), Sheared1) {
        let ray = (
            self.o.lane(l),
            self.d.lane(l),
            self.inv.lane(l),
            self.tnear.as_array()[l],
        );
        (ray, self.sheared_lane(l))
    }

    /// Lanes that meet the node's box before their current `tfar`, and their entry distance.
    #[inline(always)]
    fn slab(&self, n: &Node, tfar: F32s) -> (Mask, F32s) {
        self.slab_box(n.min, n.max, tfar)
    }

    /// Lanes that meet the box `lo ..= hi` before their current `tfar`, and their entry
    /// distance (robust slab test: far distances scaled by [`ROBUST_SCALE`]).
    #[inline(always)]
    pub(super) fn slab_box(&self, lo: [f32; 3], hi: [f32; 3], tfar: F32s) -> (Mask, F32s) {
        let s = F32s::splat;
        let tx0 = (s(lo[0]) - self.o.x) * self.inv.x;
        let tx1 = (s(hi[0]) - self.o.x) * self.inv.x;
        let ty0 = (s(lo[1]) - self.o.y) * self.inv.y;
        let ty1 = (s(hi[1]) - self.o.y) * self.inv.y;
        let tz0 = (s(lo[2]) - self.o.z) * self.inv.z;
        let tz1 = (s(hi[2]) - self.o.z) * self.inv.z;
        let tmin = tx0
            .fast_min(tx1)
            .fast_max(ty0.fast_min(ty1))
            .fast_max(tz0.fast_min(tz1).fast_max(self.tnear));
        let tmax = tx0
            .fast_max(tx1)
            .fast_min(ty0.fast_max(ty1))
            .fast_min(tz0.fast_max(tz1))
            * s(ROBUST_SCALE);
        let tmax = tmax.fast_min(tfar);
        (tmin.simd_le(tmax), tmin)
    }
}

/// Per-lane nearest hit of a packet: t, barycentrics and SoA row (-1: miss).
pub struct PacketHits {
    pub t: F32s,
    pub u: F32s,
    pub v: F32s,
    pub row: [i32; LANES],
}

impl PacketHits {
    /// No hit yet in any lane: t at the lanes' `tfar`, row −1.
    #[inline(always)]
    pub fn misses(p: &Packet) -> Self {
        PacketHits {
            t: p.tfar,
            u: F32s::splat(0.0),
            v: F32s::splat(0.0),
            row: [-1; LANES],
        }
    }
}

/// Where a packet with few active lanes hands them over to the single-ray walk: the 8-wide
/// tree, and for each BVH2 node the wide node of the same subtree ([`EMPTY`] if none).
#[derive(Clone, Copy)]
pub struct Handover<'a> {
    pub wide: &'a [WideNode],
    pub wide_of: &'a [u32],
}

/// A packet hands its lanes over once at most this many are active: only a lone lane goes,
/// because our single-ray walk costs more per ray than our packets on coherent sets
/// (figures: docs/PERFORMANCE.md, "Packet hand-over").
pub const SWITCH: u32 = 1;

/// On trees of at least this many bytes (wide nodes and triangle blocks: more than this
/// machine's 32 MiB L3) a packet hands over at [`SWITCH_LARGE`] lanes instead.
pub const SWITCH_LARGE_MIN_BYTES: usize = 32 << 20;

/// The hand-over on large trees: two lanes. AVX2, one thread, kernel loops of both at once
/// (cores swapped), teapot at 1 M triangles (58 MB of tree): gens 2-4 wavefront
/// 0.98-1.06× (median 1.04 of six), reflection packets 0.92-1.07× (1.05); refraction
/// level. At 262 k (14.6 MB, in the L3) two lanes cost reflection 0.95-1.00× and gens 2-4
/// 0.93-1.05×, so smaller trees keep [`SWITCH`].
pub const SWITCH_LARGE: u32 = 2;

/// The hand-over threshold for a tree of `tree_bytes` (wide nodes and triangle blocks).
pub fn switch_for(tree_bytes: usize) -> u32 {
    if tree_bytes >= SWITCH_LARGE_MIN_BYTES {
        SWITCH_LARGE
    } else {
        SWITCH
    }
}

/// Nearest hits of the packet.
pub fn intersect<S: Stats>(bvh: &Bvh, p: &Packet, stats: &mut S) -> PacketHits {
    intersect_hybrid(bvh, None, p, stats)
}

/// Nearest hits of the packet; with `hand = Some((tree, switch))`, lanes continue one by one
/// on the wide tree once at most `switch` of them (e.g. [`SWITCH`]) are active at a node
/// that has a wide counterpart.
pub fn intersect_hybrid<S: Stats>(
    bvh: &Bvh,
    hand: Option<(Handover, u32)>,
    p: &Packet,
    stats: &mut S,
) -> PacketHits {
    // The walk owns the lanes' tfar; `h.t` mirrors it around each visit.
    let mut h = PacketHits::misses(p);
    let mut tfar = p.tfar;
    let (wide_of, switch) = hand.map_or((&[][..], 0), |(h, s)| (h.wide_of, s));
    let mut switched = false;
    walk(
        bvh,
        (wide_of, switch),
        p,
        &mut tfar,
        stats,
        |visit, active, tfar, stats| {
            let (first, count) = match visit {
                Visit::Leaf(first, count) => (first, count),
                Visit::Hand(w) => {
                    switched = true;
                    let wide = hand.expect("handover without a wide tree").0.wide;
                    let (mut ta, mut ua, mut va) =
                        (tfar.to_array(), h.u.to_array(), h.v.to_array());
                    let mut b = active;
                    while b != 0 {
                        let l = b.trailing_zeros() as usize;
                        b &= b - 1;
                        let (lane, sr) = p.lane_setup(l);
                        let (hit, r) =
                            single::nearest_from_lane(bvh, wide, w, lane, sr, ta[l], stats);
                        if r >= 0 {
                            (ta[l], ua[l], va[l], h.row[l]) = (hit.t, hit.u, hit.v, r as i32);
                        }
                    }
                    (*tfar, h.u, h.v) = (F32s::new(ta), F32s::new(ua), F32s::new(va));
                    return;
                }
            };
            h.t = *tfar;
            nearest_leaf(bvh, p, (first, (1u32 << count) - 1), active, &mut h);
            *tfar = h.t;
        },
    );
    if switched {
        stats.switched();
    }
    h.t = tfar;
    h
}

/// Whether the `active` lanes meet a leaf of `count` rows lane by lane (each lane against
/// the whole leaf in one 8-wide test) rather than row by row across the lanes: when no more
/// lanes than rows reach it. At one lane more it counts the same; always by lane costs
/// camera packets +30 %, only up to half as many lanes as rows +3-5 % (docs/PERFORMANCE.md).
#[inline(always)]
fn by_lanes(active: u32, count: usize) -> bool {
    active.count_ones() <= count as u32
}

/// Tests the `active` lanes against the leaf's rows `first + k` for the bits `k` of `rows`
/// (all of the leaf's, or those its frustum does not rule out), shortening `h` where they
/// hit nearer: rows across the lanes, or lane by lane ([`by_lanes`]). Of equal distances
/// the later row wins.
#[inline(always)]
pub(super) fn nearest_leaf(
    bvh: &Bvh,
    p: &Packet,
    (first, rows): (usize, u32),
    active: u32,
    h: &mut PacketHits,
) {
    if by_lanes(active, rows.count_ones() as usize) {
        let (mut ta, mut ua, mut va) = (h.t.to_array(), h.u.to_array(), h.v.to_array());
        let mut b = active;
        while b != 0 {
            let l = b.trailing_zeros() as usize;
            b &= b - 1;
            if let Some((r, t, hu, hv)) = nearest_in_leaf(bvh, p, l, (first, rows), ta[l]) {
                (ta[l], ua[l], va[l], h.row[l]) = (t, hu, hv, r as i32);
            }
        }
        (h.t, h.u, h.v) = (F32s::new(ta), F32s::new(ua), F32s::new(va));
        return;
    }
    let am = mask_from_bits(active);
    let mut left = rows;
    while left != 0 {
        let r = first + left.trailing_zeros() as usize;
        left &= left - 1;
        let tri = bvh.tris.splat_row(r);
        let x = intersect_lanes(&p.sheared, &tri, p.tnear, h.t, active);
        let m = x.mask & am;
        let mut b = bits(m);
        if b != 0 {
            h.t = m.select(x.t, h.t);
            h.u = m.select(x.u, h.u);
            h.v = m.select(x.v, h.v);
            while b != 0 {
                let l = b.trailing_zeros() as usize;
                b &= b - 1;
                h.row[l] = r as i32;
            }
        }
    }
}

/// Lane `l`'s nearest hit among the leaf's rows `first + k` for the bits `k` of `rows`
/// within its `tfar`: (row, t, u, v). One 8-wide test of the single-ray kernel; of equal
/// distances the later row wins, as when the rows are tested one after another across the
/// lanes.
#[inline(always)]
fn nearest_in_leaf(
    bvh: &Bvh,
    p: &Packet,
    l: usize,
    (first, rows): (usize, u32),
    tfar: f32,
) -> Option<(usize, f32, f32, f32)> {
    let r = Sheared1::from_lane(&p.sheared, l);
    let (mut m, t, u, v) = leaf8(&bvh.tris, first, &r, p.tnear.as_array()[l], tfar, rows);
    let mut best = None;
    let mut bt = tfar;
    while m != 0 {
        let k = m.trailing_zeros() as usize;
        m &= m - 1;
        let tk = t.as_array()[k];
        if tk <= bt {
            bt = tk;
            best = Some((first + k, tk, u.as_array()[k], v.as_array()[k]));
        }
    }
    best
}

/// The lanes of `am` that a triangle of the leaf blocks, among its rows `first + k` for the
/// bits `k` of `rows` (all of the leaf's, or those a bound does not rule out). Rows are
/// tested one at a time across the lanes, or lane by lane ([`by_lanes`]: the single-ray
/// leaf kernel, same arithmetic, same watertightness).
#[inline(always)]
pub(super) fn occlude_leaf(bvh: &Bvh, p: &Packet, (first, rows): (usize, u32), am: u32) -> u32 {
    if rows == 0 {
        0
    } else if by_lanes(am, rows.count_ones() as usize) {
        occlude_by_lane(bvh, p, (first, rows), am)
    } else {
        occlude_by_row(bvh, p, (first, rows), am)
    }
}

#[inline(always)]
fn occlude_by_lane(bvh: &Bvh, p: &Packet, (first, rows): (usize, u32), am: u32) -> u32 {
    let (tn, tf) = (p.tnear.as_array(), p.tfar.as_array());
    let (mut b, mut hit) = (am, 0u32);
    while b != 0 {
        let l = b.trailing_zeros() as usize;
        b &= b - 1;
        let r = Sheared1::from_lane(&p.sheared, l);
        if leaf8(&bvh.tris, first, &r, tn[l], tf[l], rows).0 != 0 {
            hit |= 1 << l;
        }
    }
    hit
}

#[inline(always)]
fn occlude_by_row(bvh: &Bvh, p: &Packet, (first, rows): (usize, u32), am: u32) -> u32 {
    let (mut am, mut hit, mut left) = (am, 0u32, rows);
    while left != 0 && am != 0 {
        let r = first + left.trailing_zeros() as usize;
        left &= left - 1;
        let tri = bvh.tris.splat_row(r);
        let h = intersect_lanes(&p.sheared, &tri, p.tnear, p.tfar, am);
        let b = bits(h.mask) & am;
        hit |= b;
        am &= !b;
    }
    hit
}

/// What the walk asks its visitor to do with the active lanes.
enum Visit {
    /// Test the leaf's rows `first .. first + count`.
    Leaf(usize, usize),
    /// Finish the lanes' walk one by one in this wide node's subtree.
    Hand(u32),
}

/// Nearest-hit packet walk. `visit(Visit, active_lanes, &mut tfar)` tests a leaf (or
/// finishes lanes on the wide tree, where `hand.0` names a wide node and at most `hand.1`
/// lanes are active). Lanes shorten their `tfar` as they hit, so a popped node goes on
/// with only the lanes whose entry distance (each lane's rides on the stack, as in
/// Embree's packet kernels) is not behind their `tfar`, the single walk's rule lane by
/// lane, and is skipped when none is left.
/// Occlusion packets walk the 8-wide tree instead ([`crate::accel::traverse::wide_packet`]).
#[inline(always)]
fn walk<S: Stats>(
    bvh: &Bvh,
    hand: (&[u32], u32),
    p: &Packet,
    tfar: &mut F32s,
    stats: &mut S,
    mut visit: impl FnMut(Visit, u32, &mut F32s, &mut S),
) {
    let nodes = &bvh.nodes;
    let (m, t) = p.slab(&nodes[0], *tfar);
    let root = bits(m) & p.valid;
    if root == 0 {
        return;
    }
    // (BVH2 node, the lanes that reached it, their entry distances)
    let mut stack = Stack::<(u32, u32, F32s), { MAX_DEPTH + 2 }>::with((0, root, t));
    while let Some((mut node, lanes, entry)) = stack.pop() {
        // Step 1: only the lanes with no hit nearer than their entry go on; none: skip.
        let mut active = lanes & bits(entry.simd_le(*tfar));
        if active == 0 {
            continue;
        }
        // Step 2: descend, following the nearer child and pushing the farther one.
        loop {
            let (wide_of, switch) = hand;
            if !wide_of.is_empty()
                && active.count_ones() <= switch
                && wide_of[node as usize] != EMPTY
            {
                visit(Visit::Hand(wide_of[node as usize]), active, tfar, stats);
                break;
            }
            let n = &nodes[node as usize];
            stats.node(active.count_ones());
            if n.is_leaf() {
                stats.tris(n.count, active.count_ones());
                visit(
                    Visit::Leaf(n.first as usize, n.count as usize),
                    active,
                    tfar,
                    stats,
                );
                break;
            }
            let l = n.first as usize;
            // Both children's next reads (their pairs, or leaf blocks) go out now, before
            // the box tests decide which are visited: the loads overlap the tests, and the
            // pushed child's the near child's subtree.
            prefetch_node(bvh, l);
            prefetch_node(bvh, l + 1);
            let (ml, tl) = p.slab(&nodes[l], *tfar);
            let (mr, tr) = p.slab(&nodes[l + 1], *tfar);
            let bl = bits(ml) & active;
            let br = bits(mr) & active;
            match (bl != 0, br != 0) {
                (true, true) => {
                    // The child nearer for most lanes that meet both goes first.
                    let both = bl & br;
                    let left_nearer = bits(tl.simd_le(tr)) & both;
                    let left = Child {
                        node: l,
                        lanes: bl,
                        t: tl,
                    };
                    let right = Child {
                        node: l + 1,
                        lanes: br,
                        t: tr,
                    };
                    let (near, far) = if left_nearer.count_ones() * 2 >= both.count_ones() {
                        (left, right)
                    } else {
                        (right, left)
                    };
                    stack.push((far.node as u32, far.lanes, far.t));
                    node = near.node as u32;
                    active = near.lanes;
                }
                (true, false) => {
                    node = l as u32;
                    active = bl;
                }
                (false, true) => {
                    node = l as u32 + 1;
                    active = br;
                }
                (false, false) => break,
            }
        }
    }
}

/// Asks for the memory the walk reads next at `node`: its leaf's triangle block, or its
/// children's pair (one cache line).
#[inline(always)]
fn prefetch_node(bvh: &Bvh, node: usize) {
    let n = &bvh.nodes[node];
    if n.is_leaf() {
        prefetch_block(&bvh.tris, n.first as usize);
    } else {
        let pair = bvh.nodes.as_ptr().wrapping_add(n.first as usize) as *const u8;
        prefetch_lines::<1>(pair);
    }
}

/// One child of a BVH2 pair as the packet walk sees it.
#[derive(Clone, Copy)]
struct Child {
    node: usize,
    /// The active lanes that meet its box.
    lanes: u32,
    /// Their entry distances.
    t: F32s,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::accel::build::bvh::BuildQuality;
    use crate::accel::Ray;
    use crate::math::rng::SplitMix;
    use glam::Vec3;

    /// Both leaf strategies (rows across lanes, lanes across rows) block the same lanes, on
    /// every leaf of a soup, for packets aimed into it.
    #[test]
    fn leaf_strategies_agree_on_every_leaf() {
        let tris = crate::accel::testing::soup(4000, 31, 10.0, 1.0);
        let mut r = SplitMix(32);
        let mut v = |s: f32| Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * s;
        let bvh = Bvh::build(&tris, BuildQuality::Medium).unwrap();
        let mut blocked = 0;
        for k in 0..40 {
            let mut b = RayBatch::default();
            for _ in 0..LANES {
                let o = v(12.0) - 1.0;
                b.push(Ray::new(o, v(10.0) - o, 0.0, 1.0 + k as f32 * 0.05));
            }
            let p = Packet::load(&b, 0, LANES);
            for n in bvh.nodes.iter().filter(|n| n.is_leaf()) {
                let leaf = (n.first as usize, (1u32 << n.count) - 1);
                let f = leaf.0;
                let all = (1u32 << LANES) - 1;
                let rows = occlude_by_row(&bvh, &p, leaf, all);
                assert_eq!(occlude_by_lane(&bvh, &p, leaf, all), rows, "leaf {f}");
                assert_eq!(
                    occlude_by_lane(&bvh, &p, leaf, 0b101),
                    rows & 0b101,
                    "leaf {f}"
                );
                blocked += rows.count_ones();
            }
        }
        assert!(blocked > 100, "the packets must meet triangles: {blocked}");
    }
}
