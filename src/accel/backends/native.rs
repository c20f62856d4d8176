//! The native backend: our BVH, single-ray and packet kernels behind [`Intersector`].

use crate::accel::build::bvh::{BuildError, BuildQuality, Bvh};
use crate::accel::build::phases::Phase;
use crate::accel::build::source::Triangles;
use crate::accel::build::wide::{collapse_mapped, WideNode};
use crate::accel::stats::{Counters, NoStats, Stats};
use crate::accel::traverse::frustum::{self, Frustum};
use crate::accel::traverse::packet;
use crate::accel::traverse::wide_packet;
use crate::accel::{
    check_order, traverse::single, unpermute, unpermute_hits, Coherence, Hit, HitBatch, HitsMut,
    Intersector, Ray, RayBatch, TraceMode,
};
use crate::math::lanes::{F32s, I32s, Mask, LANES};
use glam::Vec3;

use super::order::{mostly_runs, Order};

/// Native tracer over one BVH.
pub struct NativeIntersector {
    /// The BVH2 (packets) and the triangles.
    pub bvh: Bvh,
    /// The same tree collapsed 8-wide (single rays).
    pub wide: Vec<WideNode>,
    /// For each BVH2 node, the wide node of the same subtree (or `EMPTY`).
    pub wide_of: Vec<u32>,
    count: usize,
    /// The root box's largest extent: the length that [`Frustum::if_tight`] measures a
    /// packet's origins against.
    scale: f32,
}

impl NativeIntersector {
    pub fn new(tris: &[[Vec3; 3]], quality: BuildQuality) -> Result<Self, BuildError> {
        Self::from_triangles(tris, quality)
    }

    /// [`NativeIntersector::new`] over any [`Triangles`] (an indexed mesh read in place).
    pub fn from_triangles<T: Triangles + ?Sized>(
        tris: &T,
        quality: BuildQuality,
    ) -> Result<Self, BuildError> {
        Ok(Self::from_bvh(Bvh::build_from(tris, quality)?, tris.len()))
    }

    /// The intersector over a built BVH of `count` input triangles (with the wide tree
    /// collapsed from it).
    pub fn from_bvh(mut bvh: Bvh, count: usize) -> Self {
        let start = std::time::Instant::now();
        let (wide, wide_of) = collapse_mapped(&bvh);
        bvh.phases.add(Phase::Wide, start.elapsed());
        let r = &bvh.nodes[0];
        let scale = (0..3)
            .map(|a| r.max[a] - r.min[a])
            .fold(0.0f32, f32::max)
            .max(0.0);
        Self {
            bvh,
            wide,
            wide_of,
            count,
            scale,
        }
    }

    /// Bytes of each structure the tracer holds, by name: the BVH2 nodes (packets), the
    /// triangle blocks (one 8-row block per leaf, padded) with their prim ids, the 8-wide
    /// nodes (single rays) and the BVH2-to-wide map (the packets' hand-over).
    pub fn memory(&self) -> [(&'static str, usize); 4] {
        use std::mem::size_of_val;
        let t = &self.bvh.tris;
        [
            ("bvh2_nodes", size_of_val(&self.bvh.nodes[..])),
            (
                "triangle_blocks",
                size_of_val(&t.blocks[..]) + size_of_val(&t.prim[..]),
            ),
            ("wide_nodes", size_of_val(&self.wide[..])),
            ("wide_map", size_of_val(&self.wide_of[..])),
        ]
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
        hits.reset(rays.len());
        let n = rays.len();
        self.intersect_in(
            rays,
            (Order::Given, n),
            &mut hits.as_mut(),
            mode,
            coh,
            stats,
        )
    }

    /// Nearest hits, traced in the order `order` (a permutation of the batch, e.g. from
    /// [`sort_order`](crate::render::sort::sort_order)): packets gather their lanes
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

    /// Nearest hits of rays `range` of the batch, read in place, into `out` (`range.len()`
    /// slots, slot `j` for ray `range.start + j`): how the driver traces a chunk in the
    /// given order, with no copy of its rays in or of its hits out. The same hits, bit
    /// for bit, as [`Intersector::intersect`] of a copy of those rays.
    pub fn intersect_range(
        &self,
        rays: &RayBatch,
        range: std::ops::Range<usize>,
        mut out: HitsMut,
        mode: TraceMode,
        coh: Coherence,
    ) {
        assert!(
            range.end <= rays.len() && out.len() == range.len(),
            "a chunk of the batch"
        );
        out.reset();
        let (order, n) = (Order::From(range.start), range.len());
        self.intersect_in(rays, (order, n), &mut out, mode, coh, &mut NoStats)
    }

    /// Nearest hits of `n` rays traced in the order `order`, into `hits` (reset to misses
    /// by the caller): slot `order.slot(j)` for the `j`-th ray traced.
    fn intersect_in<S: Stats>(
        &self,
        rays: &RayBatch,
        (order, n): (Order, usize),
        hits: &mut HitsMut,
        mode: TraceMode,
        coh: Coherence,
        stats: &mut S,
    ) {
        if self.bvh.tris.is_empty() {
            return; // the empty scene: every ray misses (its BVH2 root has no child pair)
        }
        // Hits whose barycentrics are refined at the end, eight at a time: (slot, SoA row).
        let mut pending: Vec<(u32, u32)> = Vec::new();
        match mode {
            TraceMode::Single if self.tree_bytes() >= single::STREAM_MIN_BYTES => {
                let ray = |j: usize| rays.get(order.ray(j));
                let out = |j: usize, h: Hit, row: i64| {
                    if row >= 0 {
                        let i = order.slot(j);
                        hits.set(i, h);
                        pending.push((i as u32, row as u32));
                    }
                };
                let (bvh, wide) = (&self.bvh, &self.wide);
                single::nearest_stream::<{ single::STREAM }, _>(bvh, wide, n, ray, out, stats);
            }
            TraceMode::Single => {
                for j in 0..n {
                    let ray = rays.get(order.ray(j));
                    let (h, row) = single::nearest(&self.bvh, &self.wide, &ray, stats);
                    if row >= 0 {
                        let i = order.slot(j);
                        hits.set(i, h);
                        pending.push((i as u32, row as u32));
                    }
                }
            }
            TraceMode::Packets => {
                let switch = packet::switch_for(self.tree_bytes());
                let total = n;
                for start in (0..total).step_by(LANES) {
                    let n = (total - start).min(LANES);
                    let p = order.packet(rays, start, n);
                    stats.packet();
                    let h = if let Some(f) =
                        Frustum::for_packet(&p, coh).or_else(|| Frustum::if_tight(&p, self.scale))
                    {
                        frustum::intersect(&self.bvh, &self.wide, &p, &f, stats)
                    } else {
                        let hand = packet::Handover {
                            wide: &self.wide,
                            wide_of: &self.wide_of,
                        };
                        packet::intersect_hybrid(&self.bvh, Some((hand, switch)), &p, stats)
                    };
                    let tuv = self.refine_packet(&p, &h);
                    self.store_packet(order, start, n, &h, tuv, hits);
                }
            }
        }
        self.refine(rays, order, &pending, hits);
    }

    /// Stores a packet's hits (`t`, `u`, `v` refined) into the slots of traced rays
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
        (t, u, v): (F32s, F32s, F32s),
        hits: &mut HitsMut,
    ) {
        let prim = &self.bvh.tris.prim;
        if order.slots_in_order() && n == LANES {
            let hit: Mask = wide::bytemuck::cast(I32s::new(h.row).simd_gt(I32s::splat(-1)));
            let zero = F32s::splat(0.0);
            let s = start..start + LANES;
            hits.t[s.clone()]
                .copy_from_slice(&hit.select(t, F32s::splat(f32::INFINITY)).to_array());
            hits.u[s.clone()].copy_from_slice(&hit.select(u, zero).to_array());
            hits.v[s.clone()].copy_from_slice(&hit.select(v, zero).to_array());
            for (o, &row) in hits.prim[s].iter_mut().zip(&h.row) {
                if row >= 0 {
                    *o = prim[row as usize];
                }
            }
            return;
        }
        let (t, u, v) = (t.to_array(), u.to_array(), v.to_array());
        for l in 0..n {
            let row = h.row[l];
            if row >= 0 {
                let hit = Hit {
                    t: t[l],
                    u: u[l],
                    v: v[l],
                    prim: prim[row as usize],
                };
                hits.set(order.slot(start + l), hit);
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
                    let ray = rays.get(order.ray(j));
                    out[order.slot(j)] = single::occluded(&self.bvh, &self.wide, &ray, stats);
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
        self.preferred_mode_in(rays, (0..rays.len(), order), coh, occlusion)
    }

    /// [`Self::preferred_mode`] of the rays `range` of the batch (in the order `order` of
    /// that range, if given), read in place: the same choice as on a copy of them.
    pub fn preferred_mode_in(
        &self,
        rays: &RayBatch,
        (range, order): (std::ops::Range<usize>, Option<&[u32]>),
        coh: Coherence,
        occlusion: bool,
    ) -> TraceMode {
        let packets = range.len() / LANES;
        if packets == 0 {
            return TraceMode::Packets;
        }
        let step = (packets / Self::MODE_SAMPLES).max(1);
        let mut sample = RayBatch::with_capacity(Self::MODE_SAMPLES * LANES);
        for p in (0..packets).step_by(step).take(Self::MODE_SAMPLES) {
            for j in p * LANES..(p + 1) * LANES {
                sample.push(rays.get(range.start + order.map_or(j, |o| o[j] as usize)));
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
        out.reset(rays.len());
        acc.intersect_in(
            rays,
            (order, rays.len()),
            &mut out.as_mut(),
            mode,
            coh,
            stats,
        )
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

impl Intersector for NativeIntersector {
    fn name(&self) -> &'static str {
        "native"
    }
    fn as_native(&self) -> Option<&NativeIntersector> {
        Some(self)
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

#[cfg(test)]
#[path = "native_tests.rs"]
mod tests;
