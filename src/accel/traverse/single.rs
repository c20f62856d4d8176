//! Single-ray traversal of the 8-wide BVH ([`crate::accel::build::wide`]): ordered (nearest child first),
//! with each pending child's entry distance kept on the stack to skip it once a nearer hit
//! is known. Leaves are tested eight triangles at a time straight from the SoA columns.
//! On a tree bigger than the caches, batches of single rays go [`STREAM`] walks at a time
//! ([`nearest_stream`]), so that their cache misses overlap.
//!
//! [`intersect_lanes`]: crate::accel::traverse::triangle::intersect_lanes

use glam::Vec3;

use crate::accel::build::blocks::TriangleSoa;
use crate::accel::build::bvh::Bvh;
use crate::accel::build::wide::{Plane, WideNode};
use crate::accel::stats::Stats;
use crate::accel::traverse::prefetch::{prefetch_block, prefetch_children, prefetch_lines};
use crate::accel::traverse::sheared::{leaf8, safe_inv, Sheared1, FAR_SCALE};
use crate::accel::traverse::stack::ChildStack;
use crate::accel::traverse::triangle::refine_hit;
use crate::accel::{Hit, Ray};
use wide::f32x8;

/// Ray prepared for traversal: origin and reciprocal direction splatted over the eight
/// child slots of a wide node, and per axis the box plane ([`WideNode::plane`]) the ray
/// enters by and the one it leaves by, chosen by the direction's sign once per ray.
struct Prepared {
    o: Vec3,
    d: Vec3,
    tnear: f32,
    ox: f32x8,
    oy: f32x8,
    oz: f32x8,
    /// `fl(1/d)` of the near planes.
    ix: f32x8,
    iy: f32x8,
    iz: f32x8,
    /// `fl(fl(1/d) · FAR_SCALE)` of the far planes.
    fx: f32x8,
    fy: f32x8,
    fz: f32x8,
    /// The plane each axis is entered by, and the one it is left by.
    near: [Plane; 3],
    far: [Plane; 3],
}

impl Prepared {
    fn new(r: &Ray) -> Self {
        let inv = Vec3::new(safe_inv(r.dir.x), safe_inv(r.dir.y), safe_inv(r.dir.z));
        Self::with_inv(r.org, r.dir, inv, r.tnear)
    }

    /// The ray of origin `o`, direction `d` and reciprocal direction `inv` (as
    /// [`safe_inv`] computes it: finite, non-zero, with the sign bit of `d`).
    #[inline(always)]
    fn with_inv(o: Vec3, d: Vec3, inv: Vec3, tnear: f32) -> Self {
        let s = f32x8::splat;
        let far_inv = inv * FAR_SCALE;
        // Entering by the min plane when the component is positive, by the max plane
        // when it is negative.
        let neg = [inv.x, inv.y, inv.z].map(f32::is_sign_negative);
        Self {
            o,
            d,
            tnear,
            ox: s(o.x),
            oy: s(o.y),
            oz: s(o.z),
            ix: s(inv.x),
            iy: s(inv.y),
            iz: s(inv.z),
            fx: s(far_inv.x),
            fy: s(far_inv.y),
            fz: s(far_inv.z),
            near: [0, 1, 2].map(|a| Plane::new(a, neg[a])),
            far: [0, 1, 2].map(|a| Plane::new(a, !neg[a])),
        }
    }

    /// Entry distances into the eight child boxes within `[tnear, tfar]`, and the bit set of
    /// children the ray meets. No operand can be NaN (finite origin, finite reciprocal), so
    /// the plain min/max instructions serve. An empty slot's inverted box (min +∞, max −∞)
    /// gives +∞ by its near plane and −∞ by its far plane on every axis: never met.
    ///
    /// Limit: a ray parallel to an axis (a zero component, reciprocal ±1e30) that lies
    /// exactly in a box's far plane of that axis gets the far distance 0 there, and misses
    /// the box unless it starts in it. Embree's robust kernels share it (their reciprocal
    /// is clamped the same way).
    #[inline(always)]
    fn slab8(&self, n: &WideNode, tfar: f32) -> (f32x8, u32) {
        let tx0 = (n.plane(self.near[0]) - self.ox) * self.ix;
        let ty0 = (n.plane(self.near[1]) - self.oy) * self.iy;
        let tz0 = (n.plane(self.near[2]) - self.oz) * self.iz;
        let tx1 = (n.plane(self.far[0]) - self.ox) * self.fx;
        let ty1 = (n.plane(self.far[1]) - self.oy) * self.fy;
        let tz1 = (n.plane(self.far[2]) - self.oz) * self.fz;
        let tmin = tx0
            .fast_max(ty0)
            .fast_max(tz0.fast_max(f32x8::splat(self.tnear)));
        let tmax = tx1.fast_min(ty1).fast_min(tz1.fast_min(f32x8::splat(tfar)));
        (tmin, tmin.simd_le(tmax).to_bitmask())
    }
}

/// Nearest hit of one ray.
pub fn intersect<S: Stats>(bvh: &Bvh, wide: &[WideNode], ray: &Ray, stats: &mut S) -> Hit {
    let (mut h, row) = nearest(bvh, wide, ray, stats);
    if row >= 0 {
        (h.t, h.u, h.v) = refine_hit(
            ray.org,
            ray.dir,
            &bvh.tris.row(row as usize),
            (ray.tnear, ray.tfar),
            (h.t, h.u, h.v),
        );
    }
    h
}

/// Nearest hit of one ray with the f32 barycentrics of the leaf test, and the SoA row hit
/// (-1: miss); the caller refines the barycentrics ([`refine_hit`] or, for many hits,
/// [`crate::accel::traverse::triangle::refine_bary8`]).
#[inline(always)]
pub fn nearest<S: Stats>(bvh: &Bvh, wide: &[WideNode], ray: &Ray, stats: &mut S) -> (Hit, i64) {
    nearest_from(bvh, wide, 0, ray, stats)
}

/// [`nearest`] over the subtree of wide node `root` only (a packet hands a lane over to
/// it there).
#[inline(always)]
pub fn nearest_from<S: Stats>(
    bvh: &Bvh,
    wide: &[WideNode],
    root: u32,
    ray: &Ray,
    stats: &mut S,
) -> (Hit, i64) {
    if !ray.is_valid() {
        return (Hit::MISS, -1);
    }
    let p = Prepared::new(ray);
    let sr = Sheared1::new(p.o, p.d);
    nearest_prepared(bvh, wide, root, &p, sr, ray.tfar, stats)
}

/// [`nearest_from`] for lane `l` of a packet, a valid ray, within `tfar`: the walk a
/// packet hands a lone lane over to. The packet already holds the lane's reciprocal
/// direction and shear, the same values [`Prepared::new`] and [`Sheared1::new`] compute
/// (same formulas, lane for lane), so the walk starts without four divisions on its
/// critical path.
#[inline(always)]
pub(crate) fn nearest_from_lane<S: Stats>(
    bvh: &Bvh,
    wide: &[WideNode],
    root: u32,
    (o, d, inv, tnear): (Vec3, Vec3, Vec3, f32),
    sr: Sheared1,
    tfar: f32,
    stats: &mut S,
) -> (Hit, i64) {
    let prep = Prepared::with_inv(o, d, inv, tnear);
    nearest_prepared(bvh, wide, root, &prep, sr, tfar, stats)
}

/// The nearest-hit walk of both entry points, from the ray's box-test setup `p` and its
/// leaf-test setup `sr`, within `tfar`: the hit and its SoA row (−1: miss).
#[inline(always)]
fn nearest_prepared<S: Stats>(
    bvh: &Bvh,
    wide: &[WideNode],
    root: u32,
    p: &Prepared,
    sr: Sheared1,
    tfar: f32,
    stats: &mut S,
) -> (Hit, i64) {
    let mut tfar = tfar;
    let mut leaf = RowHits::<false>::new(&bvh.tris, sr, p.tnear);
    walk(wide, &bvh.tris, root, p, &mut tfar, stats, &mut leaf);
    leaf.hit(tfar)
}

/// Whether anything lies within `[tnear, tfar]` along the ray.
pub fn occluded<S: Stats>(bvh: &Bvh, wide: &[WideNode], ray: &Ray, stats: &mut S) -> bool {
    if !ray.is_valid() {
        return false;
    }
    let p = Prepared::new(ray);
    let mut tfar = ray.tfar;
    let mut leaf = RowHits::<true>::new(&bvh.tris, Sheared1::new(p.o, p.d), p.tnear);
    walk(wide, &bvh.tris, 0, &p, &mut tfar, stats, &mut leaf);
    leaf.row >= 0
}

/// What the walk does at a leaf: [`LeafVisit::visit`] tests the rows `first .. first +
/// count`, may shorten `tfar`, and returns true to stop the walk. A trait rather than a
/// closure so that the test is inlined into the walk: as a closure it stayed a call, and
/// every call spilled the ray's vector registers (the ABI saves no ymm register).
trait LeafVisit {
    fn visit(&mut self, first: usize, count: usize, tfar: &mut f32) -> bool;
}

/// The leaf test of both queries: the f32 barycentrics and SoA row (−1: none) of the
/// nearest hit so far (of equal distances the later row wins); with `ANY` (occlusion) the
/// first hit found stops the walk.
struct RowHits<'a, const ANY: bool> {
    tris: &'a TriangleSoa,
    sr: Sheared1,
    tnear: f32,
    u: f32,
    v: f32,
    row: i64,
}

impl<'a, const ANY: bool> RowHits<'a, ANY> {
    fn new(tris: &'a TriangleSoa, sr: Sheared1, tnear: f32) -> Self {
        Self {
            tris,
            sr,
            tnear,
            u: 0.0,
            v: 0.0,
            row: -1,
        }
    }

    /// The finished walk's hit (at `tfar`, the walk's last one) and SoA row, or a miss.
    #[inline(always)]
    fn hit(&self, tfar: f32) -> (Hit, i64) {
        if self.row < 0 {
            return (Hit::MISS, -1);
        }
        let hit = Hit {
            t: tfar,
            u: self.u,
            v: self.v,
            prim: self.tris.prim[self.row as usize],
        };
        (hit, self.row)
    }
}

impl<const ANY: bool> LeafVisit for RowHits<'_, ANY> {
    #[inline(always)]
    fn visit(&mut self, first: usize, count: usize, tfar: &mut f32) -> bool {
        let end = first + count;
        let mut start = first;
        while start < end {
            let live = (1u32 << (end - start).min(8)) - 1;
            let (mut m, t, u, v) = leaf8(self.tris, start, &self.sr, self.tnear, *tfar, live);
            if ANY && m != 0 {
                self.row = (start + m.trailing_zeros() as usize) as i64;
                return true;
            }
            while m != 0 {
                let l = m.trailing_zeros() as usize;
                m &= m - 1;
                let tl = t.as_array()[l];
                if tl < *tfar || self.row < 0 {
                    *tfar = tl;
                    self.u = u.as_array()[l];
                    self.v = v.as_array()[l];
                    self.row = (start + l) as i64;
                }
            }
            start += 8;
        }
        false
    }
}

/// Stack entries of the single-ray walk; a wide tree of depth D needs at most 7·D + 1, and
/// depth ≤ [`crate::accel::build::bvh::MAX_DEPTH`] binary levels keeps D ≤ 125 (7·124 + 1
/// entries, and the 8 slots a block push writes above them).
const STACK: usize = 1024;

/// Ordered traversal of the wide BVH: [`step`] until the walk is over.
#[inline(always)]
fn walk<S: Stats>(
    wide: &[WideNode],
    tris: &TriangleSoa,
    root: u32,
    p: &Prepared,
    tfar: &mut f32,
    stats: &mut S,
    leaf: &mut impl LeafVisit,
) {
    let mut stack = ChildStack::<STACK>::new();
    let mut cur = (root, 0u32);
    while step(&mut cur, &mut stack, (wide, tris), p, tfar, stats, leaf) {}
}

/// One step of an ordered walk of the wide BVH. The walk holds one current entry `cur`
/// (a wide node `(node, 0)`, or a leaf's `(first row, row count)`): at an inner node the
/// nearest child the ray meets becomes the current entry and only the others go on the
/// stack, each with its entry distance, to be skipped when popped behind the nearest hit;
/// with no child met the walk pops. Leaves are tested as they become current, by `leaf`
/// ([`LeafVisit`]). Visits the current entry and, where that leads nowhere, pops the next
/// one that does not lie beyond the nearest hit so far; false once the walk is over.
#[inline(always)]
fn step<S: Stats>(
    cur: &mut (u32, u32),
    stack: &mut ChildStack<STACK>,
    (wide, tris): (&[WideNode], &TriangleSoa),
    p: &Prepared,
    tfar: &mut f32,
    stats: &mut S,
    leaf: &mut impl LeafVisit,
) -> bool {
    let (e, count) = *cur;
    if count > 0 {
        // A leaf's rows, one 8-wide test.
        stats.tris(count, 1);
        if leaf.visit(e as usize, count as usize, tfar) {
            return false;
        }
    } else {
        // An inner node's eight boxes in one test (empty slots never pass).
        let n = &wide[e as usize];
        stats.node(1);
        let (tmin, hits) = p.slab8(n, *tfar);
        if hits != 0 {
            let ts = tmin.to_array();
            if hits & (hits - 1) == 0 {
                let s = hits.trailing_zeros() as usize;
                *cur = (n.child[s], n.count[s]);
                return true;
            }
            prefetch_children(wide, tris, n, hits);
            *cur = stack.push_sorted_all_but_nearest(&n.child, &n.count, &ts, hits);
            return true;
        }
    }
    loop {
        match stack.pop() {
            None => return false,
            Some((x, c, t)) if t <= *tfar => {
                *cur = (x, c);
                return true;
            }
            Some(_) => {}
        }
    }
}

/// One ray of [`nearest_stream`]: its setup, its walk and its leaf results.
struct Lane<'a> {
    /// The ray's index; `usize::MAX`: the lane is idle.
    ray: usize,
    p: Prepared,
    leaf: RowHits<'a, false>,
    tfar: f32,
    /// The walk's current entry and stack ([`step`]).
    cur: (u32, u32),
    stack: ChildStack<STACK>,
}

impl<'a> Lane<'a> {
    fn idle(tris: &'a TriangleSoa) -> Self {
        let r = Ray::new(Vec3::ZERO, Vec3::X, 0.0, 0.0);
        let p = Prepared::new(&r);
        Self {
            ray: usize::MAX,
            leaf: RowHits::new(tris, Sheared1::new(p.o, p.d), p.tnear),
            p,
            tfar: 0.0,
            cur: (0, 0),
            stack: ChildStack::new(),
        }
    }

    /// Starts ray `i` (a valid ray) at the root, in place (the stack is not moved).
    #[inline(always)]
    fn start(&mut self, i: usize, r: &Ray) {
        self.ray = i;
        self.p = Prepared::new(r);
        self.leaf.sr = Sheared1::new(self.p.o, self.p.d);
        self.leaf.tnear = self.p.tnear;
        self.leaf.row = -1;
        self.tfar = r.tfar;
        self.cur = (0, 0);
        self.stack.clear();
    }
}

/// Starts the next valid ray of `0 .. n` from `next` in lane `l` (invalid rays are misses
/// at once); false, and the lane idle, when none is left.
#[inline(always)]
fn feed(
    l: &mut Lane,
    (next, n): (&mut usize, usize),
    ray: &impl Fn(usize) -> Ray,
    out: &mut impl FnMut(usize, Hit, i64),
) -> bool {
    while *next < n {
        let (j, r) = (*next, ray(*next));
        *next += 1;
        if r.is_valid() {
            l.start(j, &r);
            return true;
        }
        out(j, Hit::MISS, -1);
    }
    l.ray = usize::MAX;
    false
}

/// Rays in flight at once in [`nearest_stream`] on a tree that does not fit the cache.
/// Random rays that hit, one thread, kernel loops of 3-4 s in turn, against one ray at a
/// time (three rounds): 2 rays 1.08-1.17× at 262 k triangles and 1.05-1.45× at 1 M, 3
/// rays 1.07-1.24× and 1.15-1.40×, 4 rays 1.09-1.22× and 1.16-1.36×; on a 9 k-triangle
/// tree, in the caches, they cost 3-7 %, 5-12 % and 7-16 % (see [`STREAM_MIN_BYTES`]).
pub const STREAM: usize = 3;

/// Trees of at least this many bytes (wide nodes and triangle blocks) are walked
/// [`STREAM`] rays at a time, smaller ones one at a time: twice this machine's 1 MiB L2.
pub const STREAM_MIN_BYTES: usize = 2 << 20;

/// Nearest hits of rays `0 .. n` (ray `j` is `ray(j)`), each as [`nearest`] finds it, bit
/// for bit; `out(j, hit, row)` receives them, in the order the walks finish. `W` walks
/// advance in turn, one step each, and a finished one takes the next ray: on a big tree a
/// single ray's walk is a chain of dependent cache misses (a node's children are known
/// only once it arrives), and the steps of independent rays give the core several such
/// chains to overlap.
pub fn nearest_stream<const W: usize, S: Stats>(
    bvh: &Bvh,
    wide: &[WideNode],
    n: usize,
    ray: impl Fn(usize) -> Ray,
    mut out: impl FnMut(usize, Hit, i64),
    stats: &mut S,
) {
    let tris = &bvh.tris;
    let mut lanes: [Lane; W] = std::array::from_fn(|_| Lane::idle(tris));
    let mut next = 0;
    let mut live = 0;
    for l in lanes.iter_mut() {
        live += feed(l, (&mut next, n), &ray, &mut out) as usize;
    }
    const {
        assert!(
            W >= 1 && W <= 4,
            "nearest_stream unrolls at most four walks"
        )
    };
    // One turn of lane `l`: its next step, or its hit out and the next ray in. A macro, so
    // that each lane gets its own copy of the walk (a closure stayed one out-of-line copy,
    // called three times: +10 % instructions).
    macro_rules! turn {
        ($l:expr) => {{
            let l: &mut Lane = $l;
            if l.ray != usize::MAX {
                let (p, tfar, leaf) = (&l.p, &mut l.tfar, &mut l.leaf);
                if step(&mut l.cur, &mut l.stack, (wide, tris), p, tfar, stats, leaf) {
                    prefetch_entry(wide, tris, l.cur);
                } else {
                    let (h, row) = l.leaf.hit(l.tfar);
                    out(l.ray, h, row);
                    if !feed(l, (&mut next, n), &ray, &mut out) {
                        live -= 1;
                    }
                }
            }
        }};
    }
    // The turns are written out, not looped over: each lane's copy of the walk's branches
    // sees only that lane's walk, and there is no loop-exit branch, which the walks'
    // data-dependent branches in between made unpredictable (callgrind: 2.9 mispredicts a
    // gens 2-4 ray).
    while live > 0 {
        turn!(&mut lanes[0]);
        if W > 1 {
            turn!(&mut lanes[1 % W]);
        }
        if W > 2 {
            turn!(&mut lanes[2 % W]);
        }
        if W > 3 {
            turn!(&mut lanes[3 % W]);
        }
    }
}

/// Prefetches the memory of a walk's entry `(node, 0)` or `(first row, count)`: in
/// [`nearest_stream`] a lane's next step comes after the other lanes' steps, time for the
/// lines to arrive (a lone hit child and a popped entry are not prefetched by [`step`]).
#[inline(always)]
fn prefetch_entry(wide: &[WideNode], tris: &TriangleSoa, (e, count): (u32, u32)) {
    if count > 0 {
        prefetch_block(tris, e as usize);
    } else {
        let w = wide.as_ptr().wrapping_add(e as usize) as *const u8;
        prefetch_lines::<{ std::mem::size_of::<WideNode>().div_ceil(64) }>(w);
    }
}

#[cfg(test)]
#[path = "single_tests.rs"]
mod tests;
