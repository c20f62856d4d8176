//! The native backend: our BVH, single-ray and packet kernels behind [`Intersector`].

use crate::accel::build::blocks::TriangleSoa;
use crate::accel::build::bvh::{BuildError, BuildQuality, Bvh};
use crate::accel::build::wide::{collapse_mapped, WideNode};
use crate::accel::stats::{Counters, NoStats, Stats};
use crate::accel::traverse::frustum::{self, Frustum};
use crate::accel::traverse::packet::{self, Packet};
use crate::accel::traverse::triangle::{refine_bary8, refine_bary8_lanes};
use crate::accel::traverse::wide_packet;
use crate::accel::{
    check_order, traverse::single, unpermute, unpermute_hits, Coherence, Hit, HitBatch,
    Intersector, Ray, RayBatch, TraceMode,
};
use crate::math::lanes::{F32s, I32s, Mask, Vec3s, LANES};
use glam::Vec3;
use wide::f64x8;

// [`NativeIntersector::refine_packet`] refines packets in groups of eight lanes.
const _: () = assert!(LANES.is_multiple_of(8));

/// Hits refined per two-pass block (a multiple of eight; 17 columns of it fit in 4.4 KB).
const REFINE_BLOCK: usize = 64;

/// Native tracer over one BVH.
pub struct NativeIntersector {
    /// The BVH2 (packets) and the triangles.
    pub bvh: Bvh,
    /// The same tree collapsed 8-wide (single rays).
    pub wide: Vec<WideNode>,
    /// For each BVH2 node, the wide node of the same subtree (or `EMPTY`).
    pub wide_of: Vec<u32>,
    count: usize,
}

impl NativeIntersector {
    pub fn new(tris: &[[Vec3; 3]], quality: BuildQuality) -> Result<Self, BuildError> {
        Ok(Self::from_bvh(Bvh::build(tris, quality)?, tris.len()))
    }

    /// The intersector over a built BVH of `count` input triangles (with the wide tree
    /// collapsed from it).
    pub fn from_bvh(mut bvh: Bvh, count: usize) -> Self {
        let start = std::time::Instant::now();
        let (wide, wide_of) = collapse_mapped(&bvh);
        bvh.phases.wide = start.elapsed();
        Self {
            bvh,
            wide,
            wide_of,
            count,
        }
    }

    /// Nearest hits of a batch with any counter sink (see [`Counters`]).
    pub fn intersect_with<S: Stats>(
        &self,
        rays: &RayBatch,
        hits: &mut HitBatch,
        mode: TraceMode,
        coh: Coherence,
        stats: &mut S,
    ) {
        self.intersect_in(rays, Order::Given, hits, mode, coh, stats)
    }

    /// Nearest hits, traced in the order `order` (a permutation of the batch, e.g. from
    /// [`sort_order`](crate::render::wavefront::sort_order)): packets gather their lanes
    /// through it, and `hits[i]` is still ray `i`'s hit.
    pub fn intersect_ordered_with<S: Stats>(
        &self,
        rays: &RayBatch,
        order: &[u32],
        hits: &mut HitBatch,
        mode: TraceMode,
        coh: Coherence,
        stats: &mut S,
    ) {
        self.ordered::<Nearest, S>(rays, order, hits, mode, coh, stats)
    }

    /// The ordered driver of both queries: packets gather their lanes through `order`
    /// when most of its packets are runs of consecutive rays; otherwise the rays are
    /// copied into the order first, traced, and the answers put back.
    fn ordered<Q: Query, S: Stats>(
        &self,
        rays: &RayBatch,
        order: &[u32],
        out: &mut Q::Out,
        mode: TraceMode,
        coh: Coherence,
        stats: &mut S,
    ) {
        if !mostly_runs(order) {
            let mut sorted = Q::Out::default();
            Q::trace(
                self,
                &rays.permuted(order),
                Order::Given,
                &mut sorted,
                mode,
                coh,
                stats,
            );
            Q::unpermute(order, &sorted, out);
            return;
        }
        Q::trace(self, rays, Order::By(order), out, mode, coh, stats)
    }

    fn intersect_in<S: Stats>(
        &self,
        rays: &RayBatch,
        order: Order,
        hits: &mut HitBatch,
        mode: TraceMode,
        coh: Coherence,
        stats: &mut S,
    ) {
        hits.reset(rays.len());
        if self.bvh.tris.is_empty() {
            return; // the empty scene: every ray misses (its BVH2 root has no child pair)
        }
        // Hits whose barycentrics are refined at the end, eight at a time: (ray, SoA row).
        let mut pending: Vec<(u32, u32)> = Vec::new();
        match mode {
            TraceMode::Single if self.tree_bytes() >= single::STREAM_MIN_BYTES => {
                let ray = |j: usize| rays.get(order.ray(j));
                let out = |j: usize, h: Hit, row: i64| {
                    if row >= 0 {
                        let i = order.ray(j);
                        hits.set(i, h);
                        pending.push((i as u32, row as u32));
                    }
                };
                let (bvh, wide) = (&self.bvh, &self.wide);
                single::nearest_stream::<{ single::STREAM }, _>(
                    bvh,
                    wide,
                    rays.len(),
                    ray,
                    out,
                    stats,
                );
            }
            TraceMode::Single => {
                for j in 0..rays.len() {
                    let i = order.ray(j);
                    let (h, row) = single::nearest(&self.bvh, &self.wide, &rays.get(i), stats);
                    if row >= 0 {
                        hits.set(i, h);
                        pending.push((i as u32, row as u32));
                    }
                }
            }
            TraceMode::Packets => {
                let switch = packet::switch_for(self.tree_bytes());
                for start in (0..rays.len()).step_by(LANES) {
                    let n = (rays.len() - start).min(LANES);
                    let p = order.packet(rays, start, n);
                    stats.packet();
                    let h = if let Some(f) = Frustum::for_packet(&p, coh) {
                        frustum::intersect(&self.bvh, &self.wide, &p, &f, stats)
                    } else {
                        let hand = packet::Handover {
                            wide: &self.wide,
                            wide_of: &self.wide_of,
                        };
                        packet::intersect_hybrid(&self.bvh, Some((hand, switch)), &p, stats)
                    };
                    let uv = self.refine_packet(&p, &h);
                    self.store_packet(order, start, n, &h, uv, hits);
                }
            }
        }
        self.refine(rays, &pending, hits);
    }

    /// The f64 barycentrics of a packet's hits, eight lanes per [`refine_bary8_lanes`]
    /// call, straight from the packet's lanes and the hit rows while both are at hand
    /// ([`rows_f64`]: lanes without a hit are computed on some row's triangle and their
    /// result is ignored, as the caller reads only lanes with a hit), narrowed back into
    /// lanes in registers ([`narrow`]).
    #[inline(always)]
    fn refine_packet(&self, p: &Packet, h: &packet::PacketHits) -> (F32s, F32s) {
        let zero = f64x8::splat(0.0);
        let (mut u, mut v) = ([zero; LANES / 8], [zero; LANES / 8]);
        for k in 0..LANES / 8 {
            let g = 8 * k;
            let fallback = (widen(h.u, g), widen(h.v, g));
            let rows: &[i32; 8] = h.row[g..g + 8].try_into().expect("eight lanes");
            (u[k], v[k]) = if rows.iter().all(|&r| r < 0) {
                fallback
            } else {
                let (oo, dd, pp) = (
                    half_f64(&p.o, g),
                    half_f64(&p.d, g),
                    rows_f64(&self.bvh.tris, rows),
                );
                refine_bary8_lanes(oo, dd, pp, fallback)
            };
        }
        (narrow(u), narrow(v))
    }

    /// Stores a packet's hits (`u`, `v` refined) into the slots of traced rays
    /// `start .. start + n`. A full packet in the given order is three vector stores and
    /// its hit rows' prim ids (the batch is reset to misses, which the selects restore);
    /// lane-by-lane stores, each behind a branch, were 10 % of the recursive scene's
    /// camera-packet kernel on AVX-512.
    #[inline(always)]
    fn store_packet(
        &self,
        order: Order,
        start: usize,
        n: usize,
        h: &packet::PacketHits,
        (u, v): (F32s, F32s),
        hits: &mut HitBatch,
    ) {
        let prim = &self.bvh.tris.prim;
        if let (Order::Given, LANES) = (order, n) {
            let hit: Mask = wide::bytemuck::cast(I32s::new(h.row).simd_gt(I32s::splat(-1)));
            let zero = F32s::splat(0.0);
            let s = start..start + LANES;
            hits.t[s.clone()]
                .copy_from_slice(&hit.select(h.t, F32s::splat(f32::INFINITY)).to_array());
            hits.u[s.clone()].copy_from_slice(&hit.select(u, zero).to_array());
            hits.v[s.clone()].copy_from_slice(&hit.select(v, zero).to_array());
            for (o, &row) in hits.prim[s].iter_mut().zip(&h.row) {
                if row >= 0 {
                    *o = prim[row as usize];
                }
            }
            return;
        }
        let (t, u, v) = (h.t.to_array(), u.to_array(), v.to_array());
        for l in 0..n {
            let row = h.row[l];
            if row >= 0 {
                let hit = Hit {
                    t: t[l],
                    u: u[l],
                    v: v[l],
                    prim: prim[row as usize],
                };
                hits.set(order.ray(start + l), hit);
            }
        }
    }

    /// Stage after traversal: the f64 barycentrics of every hit in `pending` (ray, SoA row),
    /// eight hits per [`refine_bary8`] call. Primary single rays: refining one hit at a
    /// time took 22 % of the kernel.
    ///
    /// Blocks of [`REFINE_BLOCK`] hits go in two passes: their rays and triangles are
    /// first copied into f32 columns, then read back eight lanes at a time. Filling the
    /// f64 lanes straight from scalar stores made every vector load wait on a failed
    /// store-to-load forwarding: 12.5 % of the primary packet kernel sat on one such load.
    fn refine(&self, rays: &RayBatch, pending: &[(u32, u32)], hits: &mut HitBatch) {
        if pending.is_empty() {
            return; // packets refine their own hits (`refine_packet`)
        }
        // Columns o.xyz, d.xyz, p0.xyz, p1.xyz, p2.xyz, and the f32 fallback: zeroed once
        // per call, not per block (a 4 KiB memset per 64 hits was a third of the stage's
        // instructions). Lanes past a block's last hit hold an earlier block's values (or
        // zeros); their results are computed and never read.
        let mut col = [[0.0f32; REFINE_BLOCK]; 17];
        for block in pending.chunks(REFINE_BLOCK) {
            // Pass 1: the block's rays, triangles and fallbacks into the columns.
            for (k, &(i, row)) in block.iter().enumerate() {
                let i = i as usize;
                let tri = self.bvh.tris.row(row as usize);
                let ray = [
                    rays.ox[i], rays.oy[i], rays.oz[i], rays.dx[i], rays.dy[i], rays.dz[i],
                ];
                for (c, x) in ray.into_iter().enumerate() {
                    col[c][k] = x;
                }
                for v in 0..3 {
                    for a in 0..3 {
                        col[6 + 3 * v + a][k] = tri[v][a];
                    }
                }
                col[15][k] = hits.u[i];
                col[16][k] = hits.v[i];
            }
            // Pass 2: eight hits at a time.
            for (g, group) in block.chunks(8).enumerate() {
                let f32s = |c: usize| -> [f32; 8] {
                    col[c][8 * g..8 * g + 8].try_into().expect("eight lanes")
                };
                let lane = |c: usize| f64x8::new(f32s(c).map(f64::from));
                let o = [lane(0), lane(1), lane(2)];
                let d = [lane(3), lane(4), lane(5)];
                let p = [0, 1, 2].map(|v| [lane(6 + 3 * v), lane(7 + 3 * v), lane(8 + 3 * v)]);
                let (u, v) = refine_bary8(o, d, p, (f32s(15), f32s(16)));
                for (l, &(i, _)) in group.iter().enumerate() {
                    hits.u[i as usize] = u[l];
                    hits.v[i as usize] = v[l];
                }
            }
        }
    }

    /// Occlusion of a batch with any counter sink.
    pub fn occluded_with<S: Stats>(
        &self,
        rays: &RayBatch,
        out: &mut Vec<bool>,
        mode: TraceMode,
        coh: Coherence,
        stats: &mut S,
    ) {
        self.occluded_in(rays, Order::Given, out, mode, coh, stats)
    }

    /// Occlusion traced in the order `order`; `out[i]` is still ray `i`'s answer.
    pub fn occluded_ordered_with<S: Stats>(
        &self,
        rays: &RayBatch,
        order: &[u32],
        out: &mut Vec<bool>,
        mode: TraceMode,
        coh: Coherence,
        stats: &mut S,
    ) {
        self.ordered::<Occlusion, S>(rays, order, out, mode, coh, stats)
    }

    fn occluded_in<S: Stats>(
        &self,
        rays: &RayBatch,
        order: Order,
        out: &mut Vec<bool>,
        mode: TraceMode,
        coh: Coherence,
        stats: &mut S,
    ) {
        out.clear();
        out.resize(rays.len(), false);
        if self.bvh.tris.is_empty() {
            return; // the empty scene: nothing occludes
        }
        match mode {
            TraceMode::Single => {
                for j in 0..rays.len() {
                    let i = order.ray(j);
                    out[i] = single::occluded(&self.bvh, &self.wide, &rays.get(i), stats);
                }
            }
            TraceMode::Packets => {
                for start in (0..rays.len()).step_by(LANES) {
                    let n = (rays.len() - start).min(LANES);
                    let p = order.packet(rays, start, n);
                    stats.packet();
                    // Camera packets are bounded from their origin, shadow rays to a point
                    // light from their ends; the bound only saves box tests.
                    let bound = Frustum::for_packet(&p, coh).or_else(|| Frustum::converging(&p));
                    let b = wide_packet::occluded(&self.bvh, &self.wide, &p, bound.as_ref(), stats);
                    order.store_bits(out, start, n, b);
                }
            }
        }
    }

    /// Bytes of the single-ray walk's tree: its wide nodes and triangle blocks.
    pub fn tree_bytes(&self) -> usize {
        std::mem::size_of_val(&self.wide[..]) + std::mem::size_of_val(&self.bvh.tris.blocks[..])
    }

    /// Packets sampled by [`NativeIntersector::preferred_mode`].
    pub const MODE_SAMPLES: usize = 64;

    /// Which path traces `rays` (in the order `order`, if given) with less work: packets,
    /// unless single rays visit fewer nodes. Both counts are of 8-wide box tests (a packet
    /// against a BVH2 node pair, one ray against a wide node); they come from the counting
    /// kernels on [`Self::MODE_SAMPLES`] packets of consecutive rays spread over the batch,
    /// so the choice depends on the rays only. On the teapot at 262 k triangles the rule
    /// picks packets for camera, shadow, mirror, refraction, gens 2-4 and uniform random
    /// rays (packets 0.57-4.7 nodes/ray against single 1.2-5.9) and single rays for random
    /// rays that hit (11.5 against 9.2), where single rays ran 1.34× faster.
    pub fn preferred_mode(
        &self,
        rays: &RayBatch,
        order: Option<&[u32]>,
        coh: Coherence,
        occlusion: bool,
    ) -> TraceMode {
        let packets = rays.len() / LANES;
        if packets == 0 {
            return TraceMode::Packets;
        }
        let step = (packets / Self::MODE_SAMPLES).max(1);
        let mut sample = RayBatch::with_capacity(Self::MODE_SAMPLES * LANES);
        for p in (0..packets).step_by(step).take(Self::MODE_SAMPLES) {
            for j in p * LANES..(p + 1) * LANES {
                sample.push(rays.get(order.map_or(j, |o| o[j] as usize)));
            }
        }
        let packet = self.count(&sample, None, TraceMode::Packets, coh, occlusion);
        let single = self.count(&sample, None, TraceMode::Single, coh, occlusion);
        if single.nodes < packet.nodes {
            TraceMode::Single
        } else {
            TraceMode::Packets
        }
    }

    /// Counters of tracing a batch (a separate, counting instantiation of the kernels), in
    /// the order `order` if given (`order[j]`: the `j`-th ray traced, as
    /// [`Intersector::intersect_ordered`] traces it).
    pub fn count(
        &self,
        rays: &RayBatch,
        order: Option<&[u32]>,
        mode: TraceMode,
        coh: Coherence,
        occlusion: bool,
    ) -> Counters {
        let mut c = Counters::default();
        match (order, occlusion) {
            (None, true) => self.occluded_with(rays, &mut Vec::new(), mode, coh, &mut c),
            (None, false) => self.intersect_with(rays, &mut HitBatch::default(), mode, coh, &mut c),
            (Some(o), true) => {
                self.ordered::<Occlusion, _>(rays, o, &mut Vec::new(), mode, coh, &mut c)
            }
            (Some(o), false) => {
                self.ordered::<Nearest, _>(rays, o, &mut HitBatch::default(), mode, coh, &mut c)
            }
        }
        c
    }
}

/// The two queries of a batch, so that one driver ([`NativeIntersector::ordered`]) serves
/// both: nearest hits into a [`HitBatch`], occlusion into a `Vec<bool>`.
trait Query {
    type Out: Default;
    fn trace<S: Stats>(
        acc: &NativeIntersector,
        rays: &RayBatch,
        order: Order,
        out: &mut Self::Out,
        mode: TraceMode,
        coh: Coherence,
        stats: &mut S,
    );
    /// `out[order[j]] = sorted[j]`.
    fn unpermute(order: &[u32], sorted: &Self::Out, out: &mut Self::Out);
}

struct Nearest;
impl Query for Nearest {
    type Out = HitBatch;
    #[inline(always)]
    fn trace<S: Stats>(
        acc: &NativeIntersector,
        rays: &RayBatch,
        order: Order,
        out: &mut HitBatch,
        mode: TraceMode,
        coh: Coherence,
        stats: &mut S,
    ) {
        acc.intersect_in(rays, order, out, mode, coh, stats)
    }
    fn unpermute(order: &[u32], sorted: &HitBatch, out: &mut HitBatch) {
        unpermute_hits(order, sorted, out)
    }
}

struct Occlusion;
impl Query for Occlusion {
    type Out = Vec<bool>;
    #[inline(always)]
    fn trace<S: Stats>(
        acc: &NativeIntersector,
        rays: &RayBatch,
        order: Order,
        out: &mut Vec<bool>,
        mode: TraceMode,
        coh: Coherence,
        stats: &mut S,
    ) {
        acc.occluded_in(rays, order, out, mode, coh, stats)
    }
    fn unpermute(order: &[u32], sorted: &Vec<bool>, out: &mut Vec<bool>) {
        unpermute(order, sorted, out)
    }
}

/// The order in which a batch is traced: as given, or through a permutation.
#[derive(Clone, Copy)]
enum Order<'a> {
    Given,
    By(&'a [u32]),
}

impl Order<'_> {
    /// The batch index of the `j`-th ray traced.
    #[inline(always)]
    fn ray(self, j: usize) -> usize {
        match self {
            Order::Given => j,
            Order::By(o) => o[j] as usize,
        }
    }
    /// Bit `l` of `bits` into the slot of traced ray `start + l`, for `l < n`. In the given
    /// order the packet's slots are one slice: one bounds check, not one a lane.
    #[inline(always)]
    fn store_bits(self, out: &mut [bool], start: usize, n: usize, bits: u32) {
        match self {
            Order::Given => {
                for (l, o) in out[start..start + n].iter_mut().enumerate() {
                    *o = bits >> l & 1 == 1;
                }
            }
            Order::By(o) => {
                for (l, &i) in o[start..start + n].iter().enumerate() {
                    out[i as usize] = bits >> l & 1 == 1;
                }
            }
        }
    }
    /// The packet of the traced rays `start .. start + n`.
    #[inline(always)]
    fn packet(self, rays: &RayBatch, start: usize, n: usize) -> Packet {
        match self {
            Order::Given => Packet::load(rays, start, n),
            Order::By(o) => {
                let idx = &o[start..start + n];
                // A sorted coherent queue keeps long runs of consecutive rays (the sort is
                // stable): those load as contiguous columns instead of lane by lane.
                if n == LANES && is_run(idx) {
                    Packet::load(rays, idx[0] as usize, n)
                } else {
                    Packet::gather(rays, idx)
                }
            }
        }
    }
}

/// Whether at least half the packets of `order` are runs of consecutive rays. If not, the
/// rays are copied into the order first: gathering sixteen scattered lanes per packet from a
/// queue that does not fit in L2 waits on memory far longer than one streaming copy.
fn mostly_runs(order: &[u32]) -> bool {
    let packets = order.chunks_exact(LANES);
    let total = packets.len();
    2 * packets.filter(|p| is_run(p)).count() >= total
}

/// Whether `idx` (LANES entries) is `first, first + 1, ...`.
#[inline(always)]
fn is_run(idx: &[u32]) -> bool {
    let first = idx[0];
    idx.iter()
        .enumerate()
        .all(|(l, &i)| i == first.wrapping_add(l as u32))
}

impl Intersector for NativeIntersector {
    fn name(&self) -> &'static str {
        "native"
    }
    fn triangle_count(&self) -> usize {
        self.count
    }
    fn intersect1(&self, ray: &Ray) -> Hit {
        if self.bvh.tris.is_empty() {
            return Hit::MISS;
        }
        single::intersect(&self.bvh, &self.wide, ray, &mut NoStats)
    }
    fn occluded1(&self, ray: &Ray) -> bool {
        if self.bvh.tris.is_empty() {
            return false;
        }
        single::occluded(&self.bvh, &self.wide, ray, &mut NoStats)
    }
    fn intersect(&self, rays: &RayBatch, hits: &mut HitBatch, mode: TraceMode, coh: Coherence) {
        self.intersect_with(rays, hits, mode, coh, &mut NoStats)
    }
    fn occluded(&self, rays: &RayBatch, out: &mut Vec<bool>, mode: TraceMode, coh: Coherence) {
        self.occluded_with(rays, out, mode, coh, &mut NoStats)
    }
    fn intersect_ordered(
        &self,
        rays: &RayBatch,
        order: &[u32],
        hits: &mut HitBatch,
        mode: TraceMode,
        coh: Coherence,
    ) {
        check_order(rays, order);
        self.intersect_ordered_with(rays, order, hits, mode, coh, &mut NoStats)
    }
    fn occluded_ordered(
        &self,
        rays: &RayBatch,
        order: &[u32],
        out: &mut Vec<bool>,
        mode: TraceMode,
        coh: Coherence,
    ) {
        check_order(rays, order);
        self.occluded_ordered_with(rays, order, out, mode, coh, &mut NoStats)
    }
}

/// The native backend with its counting instantiation: every batch traced through it adds
/// its traversal counters (nodes, triangle tests, active lanes) to a shared total, one lock
/// per batch. For `render --stats`, which renders a second, counted time: the timed path
/// pays nothing.
pub struct Counting<'a> {
    pub native: &'a NativeIntersector,
    pub counters: std::sync::Mutex<Counters>,
    /// Rays traced through the batch calls.
    pub rays: std::sync::atomic::AtomicU64,
}

impl<'a> Counting<'a> {
    pub fn new(native: &'a NativeIntersector) -> Self {
        Self {
            native,
            counters: std::sync::Mutex::new(Counters::default()),
            rays: std::sync::atomic::AtomicU64::new(0),
        }
    }
    fn add(&self, c: &Counters, rays: usize) {
        if let Ok(mut t) = self.counters.lock() {
            t.add(c);
        }
        self.rays
            .fetch_add(rays as u64, std::sync::atomic::Ordering::Relaxed);
    }
}

impl Intersector for Counting<'_> {
    fn name(&self) -> &'static str {
        "native"
    }
    fn triangle_count(&self) -> usize {
        self.native.count
    }
    fn intersect1(&self, ray: &Ray) -> Hit {
        self.native.intersect1(ray)
    }
    fn occluded1(&self, ray: &Ray) -> bool {
        self.native.occluded1(ray)
    }
    fn intersect(&self, rays: &RayBatch, hits: &mut HitBatch, mode: TraceMode, coh: Coherence) {
        let mut c = Counters::default();
        self.native.intersect_with(rays, hits, mode, coh, &mut c);
        self.add(&c, rays.len());
    }
    fn occluded(&self, rays: &RayBatch, out: &mut Vec<bool>, mode: TraceMode, coh: Coherence) {
        let mut c = Counters::default();
        self.native.occluded_with(rays, out, mode, coh, &mut c);
        self.add(&c, rays.len());
    }
    fn intersect_ordered(
        &self,
        rays: &RayBatch,
        order: &[u32],
        hits: &mut HitBatch,
        mode: TraceMode,
        coh: Coherence,
    ) {
        check_order(rays, order);
        let mut c = Counters::default();
        self.native
            .intersect_ordered_with(rays, order, hits, mode, coh, &mut c);
        self.add(&c, rays.len());
    }
    fn occluded_ordered(
        &self,
        rays: &RayBatch,
        order: &[u32],
        out: &mut Vec<bool>,
        mode: TraceMode,
        coh: Coherence,
    ) {
        check_order(rays, order);
        let mut c = Counters::default();
        self.native
            .occluded_ordered_with(rays, order, out, mode, coh, &mut c);
        self.add(&c, rays.len());
    }
}

/// Lanes `g .. g + 8` of a packet's 3-vector, widened to f64.
#[inline(always)]
fn half_f64(x: &Vec3s, g: usize) -> [f64x8; 3] {
    [x.x, x.y, x.z].map(|c| widen(c, g))
}

/// Lanes `g .. g + 8` of `c` as f64: one conversion instruction with AVX-512.
#[cfg(target_feature = "avx512f")]
#[inline(always)]
fn widen(c: F32s, g: usize) -> f64x8 {
    use std::arch::x86_64::{__m256, _mm512_cvtps_pd};
    // SAFETY: F32s (wide's f32x16) is 64 bytes of sixteen f32 lanes, [__m256; 2] the same
    // lanes as two halves; both are plain vector data, valid for any bits.
    let halves: [__m256; 2] = unsafe { std::mem::transmute::<F32s, [__m256; 2]>(c) };
    // SAFETY: the conversion needs AVX-512F, which this build enables (the cfg above).
    m512d_lanes(unsafe { _mm512_cvtps_pd(halves[g / 8]) })
}

/// An `__m512d` as wide's `f64x8` (the same eight f64 lanes).
#[cfg(target_feature = "avx512f")]
#[inline(always)]
fn m512d_lanes(x: std::arch::x86_64::__m512d) -> f64x8 {
    // SAFETY: both are 64 bytes of eight f64 lanes in lane order, plain vector data
    // valid for any bits.
    unsafe { std::mem::transmute::<std::arch::x86_64::__m512d, f64x8>(x) }
}

/// Lanes `g .. g + 8` of `c` as f64 (`g` is 0: eight lanes): two conversion instructions.
#[cfg(all(target_feature = "avx2", not(target_feature = "avx512f")))]
#[inline(always)]
fn widen(c: F32s, g: usize) -> f64x8 {
    use std::arch::x86_64::{__m128, _mm256_cvtps_pd};
    debug_assert_eq!(g, 0);
    // SAFETY: F32s (wide's f32x8) is 32 bytes of eight f32 lanes, [__m128; 2] the same
    // lanes as two halves; both are plain vector data, valid for any bits.
    let halves: [__m128; 2] = unsafe { std::mem::transmute::<F32s, [__m128; 2]>(c) };
    // SAFETY: the conversion needs AVX, which this build enables (AVX2, the cfg above).
    m256d_lanes(halves.map(|h| unsafe { _mm256_cvtps_pd(h) }))
}

/// Two `__m256d` as wide's `f64x8` (its halves, lanes in order).
#[cfg(all(target_feature = "avx2", not(target_feature = "avx512f")))]
#[inline(always)]
fn m256d_lanes(x: [std::arch::x86_64::__m256d; 2]) -> f64x8 {
    // SAFETY: without AVX-512, f64x8 is repr(C) { a: f64x4, b: f64x4 }, each f64x4 one
    // __m256d: 64 bytes of eight f64 lanes in lane order, plain data valid for any bits.
    unsafe { std::mem::transmute::<[std::arch::x86_64::__m256d; 2], f64x8>(x) }
}

#[cfg(not(target_feature = "avx2"))]
#[inline(always)]
fn widen(c: F32s, g: usize) -> f64x8 {
    let a = c.to_array();
    f64x8::new(std::array::from_fn(|l| a[g + l] as f64))
}

/// F32 lanes from the f64 halves of a packet's lanes (half `k` holds lanes `8k .. 8k + 8`),
/// each rounded to nearest as `as f32` rounds: with AVX-512 two conversions and one insert.
#[cfg(target_feature = "avx512f")]
#[inline(always)]
fn narrow(x: [f64x8; LANES / 8]) -> F32s {
    use std::arch::x86_64::{
        __m512d, _mm256_castps_pd, _mm512_castpd_ps, _mm512_castps256_ps512, _mm512_castps_pd,
        _mm512_cvtpd_ps, _mm512_insertf64x4,
    };
    // SAFETY: wide's f64x8 is one __m512d with AVX-512 (eight f64 lanes in order), and
    // F32s (f32x16) one __m512: plain vector data, valid for any bits. The conversions and
    // the insert need AVX-512F, which this build enables (the cfg above).
    unsafe {
        let [lo, hi] = x.map(|h| _mm512_cvtpd_ps(std::mem::transmute::<f64x8, __m512d>(h)));
        let lo = _mm512_castps_pd(_mm512_castps256_ps512(lo));
        let both = _mm512_insertf64x4::<1>(lo, _mm256_castps_pd(hi));
        std::mem::transmute::<std::arch::x86_64::__m512, F32s>(_mm512_castpd_ps(both))
    }
}

/// [`narrow`] with AVX2: two conversions of four lanes and one join.
#[cfg(all(target_feature = "avx2", not(target_feature = "avx512f")))]
#[inline(always)]
fn narrow(x: [f64x8; LANES / 8]) -> F32s {
    use std::arch::x86_64::{__m256d, _mm256_cvtpd_ps, _mm256_set_m128};
    // SAFETY: without AVX-512, f64x8 is two f64x4, each one __m256d (lanes in order), and
    // F32s (f32x8) one __m256: plain vector data, valid for any bits. The conversions and
    // the join need AVX, which this build enables (AVX2, the cfg above).
    unsafe {
        let [lo, hi] = std::mem::transmute::<f64x8, [__m256d; 2]>(x[0]).map(|q| _mm256_cvtpd_ps(q));
        std::mem::transmute::<std::arch::x86_64::__m256, F32s>(_mm256_set_m128(hi, lo))
    }
}

#[cfg(not(target_feature = "avx2"))]
#[inline(always)]
fn narrow(x: [f64x8; LANES / 8]) -> F32s {
    let mut a = [0.0f32; LANES];
    for (k, h) in x.iter().enumerate() {
        for (l, &y) in h.to_array().iter().enumerate() {
            a[8 * k + l] = y as f32;
        }
    }
    F32s::new(a)
}

/// The f32 offset of column 0 of each row in the blocks, for the gathers of [`rows_f64`]:
/// row r's column c lies at 72·(r / 8) + 8·c + r % 8; row −1 (no hit) reads row 0.
#[cfg(target_feature = "avx2")]
#[inline(always)]
fn gather_index(rows: &[i32; 8]) -> [i64; 8] {
    use crate::accel::build::blocks::{Block, BLOCK};
    let per_block = (std::mem::size_of::<Block>() / 4) as i64;
    std::array::from_fn(|l| {
        let r = rows[l].max(0) as i64;
        (r / BLOCK as i64) * per_block + r % BLOCK as i64
    })
}

/// The blocks `(b0, b1)` that hold every hit row of the eight lanes (`b0 == b1` when one
/// does), or `None` when the rows lie in three blocks or more (or no lane has a hit). A
/// coherent packet's hits come from a few leaves, and a leaf is one block.
#[cfg(all(target_feature = "avx512f", target_feature = "avx512vl"))]
#[inline(always)]
fn two_blocks(rows: &[i32; 8]) -> Option<(usize, usize)> {
    use wide::i32x8;
    let r = i32x8::new(*rows);
    let hit = r.simd_gt(i32x8::splat(-1)).to_bitmask();
    if hit == 0 {
        return None;
    }
    let block: i32x8 = r >> 3_u32; // BLOCK rows a block: the row's block, −1 without a hit
    let b0 = rows[hit.trailing_zeros() as usize] >> 3;
    let rest = hit & !block.simd_eq(i32x8::splat(b0)).to_bitmask();
    if rest == 0 {
        return Some((b0 as usize, b0 as usize));
    }
    let b1 = rows[rest.trailing_zeros() as usize] >> 3;
    (rest & !block.simd_eq(i32x8::splat(b1)).to_bitmask() == 0)
        .then_some((b0 as usize, b1 as usize))
}

/// The triangles of eight hit rows as f64 lanes (`[vertex][axis]`); a lane without a hit
/// (row −1) gets another row's, and its result is ignored. With AVX-512, when the rows lie
/// in at most two blocks ([`two_blocks`]: almost always on camera rays), each coordinate is
/// one two-source permute of the two blocks' columns; otherwise nine gathers straight from
/// the blocks (on this Zen 4 the gathers were 11 % of the recursive scene's camera-packet
/// kernel). Filling f64 lanes by scalar stores made the vector loads that read them wait on
/// failed store-to-load forwarding.
#[cfg(target_feature = "avx512f")]
#[inline(always)]
fn rows_f64(tris: &TriangleSoa, rows: &[i32; 8]) -> [[f64x8; 3]; 3] {
    use crate::accel::build::blocks::BLOCK;
    use std::arch::x86_64::{__m512i, _mm512_cvtps_pd, _mm512_i64gather_ps};
    #[cfg(target_feature = "avx512vl")]
    if let Some((b0, b1)) = two_blocks(rows) {
        use std::arch::x86_64::{__m256i, _mm256_loadu_ps, _mm256_permutex2var_ps};
        // Lane l takes slot r % 8 of block b0's column, or of b1's (index bit 3) when its
        // row lies there.
        let sel = rows.map(|r| (r & 7) | if r >> 3 == b1 as i32 { 8 } else { 0 });
        // SAFETY: [i32; 8] and __m256i are both 32 bytes of plain integer data.
        let sel = unsafe { std::mem::transmute::<[i32; 8], __m256i>(sel) };
        let (x, y) = (&tris.blocks[b0].0, &tris.blocks[b1].0);
        return std::array::from_fn(|v| {
            std::array::from_fn(|a| {
                let c = 3 * v + a;
                // SAFETY: x[c] and y[c] are eight f32 each, the 32 bytes the loads read;
                // AVX-512F and VL, which the permute and the conversion need, are on (cfg).
                m512d_lanes(unsafe {
                    _mm512_cvtps_pd(_mm256_permutex2var_ps(
                        _mm256_loadu_ps(x[c].as_ptr()),
                        sel,
                        _mm256_loadu_ps(y[c].as_ptr()),
                    ))
                })
            })
        });
    }
    // SAFETY: [i64; 8] and __m512i are both 64 bytes of plain integer data.
    let idx = unsafe { std::mem::transmute::<[i64; 8], __m512i>(gather_index(rows)) };
    let base = tris.blocks.as_ptr() as *const f32;
    std::array::from_fn(|v| {
        std::array::from_fn(|a| {
            let col = (3 * v + a) * BLOCK;
            // SAFETY: a hit row r is a row of the blocks (r < 8·blocks.len(), the
            // TriangleSoa invariant), as is row 0 (a hit exists, so blocks is not empty):
            // index 72·(r / 8) + col + r % 8 with col + r % 8 < 72 is inside block r / 8.
            // AVX-512F, which the gather and the conversion need, is on (the cfg above).
            m512d_lanes(unsafe { _mm512_cvtps_pd(_mm512_i64gather_ps::<4>(idx, base.add(col))) })
        })
    })
}

/// [`rows_f64`] with AVX2: eighteen four-lane gathers straight from the blocks (the
/// scalar fill below stalls on failed store-to-load forwarding, as it did with AVX-512).
#[cfg(all(target_feature = "avx2", not(target_feature = "avx512f")))]
#[inline(always)]
fn rows_f64(tris: &TriangleSoa, rows: &[i32; 8]) -> [[f64x8; 3]; 3] {
    use crate::accel::build::blocks::BLOCK;
    use std::arch::x86_64::{__m256i, _mm256_cvtps_pd, _mm256_i64gather_ps};
    // SAFETY: [i64; 8] and [__m256i; 2] are both 64 bytes of plain integer data.
    let idx = unsafe { std::mem::transmute::<[i64; 8], [__m256i; 2]>(gather_index(rows)) };
    let base = tris.blocks.as_ptr() as *const f32;
    std::array::from_fn(|v| {
        std::array::from_fn(|a| {
            let col = (3 * v + a) * BLOCK;
            // SAFETY: a hit row r is a row of the blocks (r < 8·blocks.len(), the
            // TriangleSoa invariant), as is row 0 (a hit exists, so blocks is not empty):
            // index 72·(r / 8) + col + r % 8 with col + r % 8 < 72 is inside block r / 8.
            // AVX2, which the gather and the conversion need, is on (the cfg above).
            m256d_lanes(
                idx.map(|h| unsafe { _mm256_cvtps_pd(_mm256_i64gather_ps::<4>(base.add(col), h)) }),
            )
        })
    })
}

#[cfg(not(target_feature = "avx2"))]
#[inline(always)]
fn rows_f64(tris: &TriangleSoa, rows: &[i32; 8]) -> [[f64x8; 3]; 3] {
    let mut tri = [[[0.0f64; 8]; 3]; 3];
    for l in 0..8 {
        let t = tris.row(rows[l].max(0) as usize);
        for (vx, pv) in tri.iter_mut().zip(t) {
            for a in 0..3 {
                vx[a][l] = pv[a] as f64;
            }
        }
    }
    tri.map(|vx| vx.map(f64x8::new))
}

#[cfg(test)]
#[path = "native_tests.rs"]
mod tests;
