//! The chunked, threaded driver behind [`crate::Tracer`]: a batch cut into chunks, each
//! chunk traced by one task of the pool with its own coherence hint and path, its hits
//! written into their place in the caller's output.
//!
//! Invariant: the hits of ray `i` land at index `i` whatever the chunking, the order and
//! the thread count, and are the same bits for any of them (each chunk's path and hint
//! are decided from its own rays, not from timings).

use crate::accel::{
    Coherence, HitBatch, HitsMut, Intersector, NativeIntersector, RayBatch, TraceMode,
};
use rayon::prelude::*;

/// Rays per chunk of [`trace_into`] and [`occlude_into`]. Sorted queues are sorted one
/// at a time, as the renderer does (a whole file at once misses the cache: ~100 ns/ray at
/// 2 M rays against ~5 ns/ray in 64 k queues).
fn chunk_size(sorted: bool) -> usize {
    if sorted {
        1 << 16
    } else {
        4096
    }
}

/// One buffer set per worker thread of the current pool, each locked by its owner only:
/// rayon's `map_init` makes a fresh value per split job, and with one task per chunk that
/// is per chunk (a fresh 128 KB ray buffer and hit columns, faulted in, every 4 k rays).
struct Workers<T>(Vec<std::sync::Mutex<T>>);

impl<T: Default> Workers<T> {
    fn new() -> Self {
        Workers(
            (0..rayon::current_num_threads().max(1))
                .map(|_| Default::default())
                .collect(),
        )
    }

    /// The calling worker's buffers.
    fn mine(&self) -> std::sync::MutexGuard<'_, T> {
        let k = rayon::current_thread_index().unwrap_or(0) % self.0.len();
        self.0[k].lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Rays per block of the per-block path choice of [`RayPath::Auto`]: one sorted chunk, or
/// sixteen chunks in the given order.
const BLOCK: usize = 1 << 16;

/// How [`trace_into`] and [`occlude_into`] pick the path of each chunk.
#[derive(Clone, Copy)]
pub enum RayPath<'a> {
    /// The same path for every chunk.
    Fixed(TraceMode),
    /// Per block of `BLOCK` rays, in the order they are traced, the path
    /// [`NativeIntersector::preferred_mode`] finds cheaper on a sample of the block
    /// (the native backend's kernels; deterministic, from counts, not timings).
    Auto(&'a NativeIntersector),
}

impl RayPath<'_> {
    /// The path of the rays `range` of the batch (read in place), traced in the order
    /// `order` of that range if given.
    fn pick(
        &self,
        (rays, range, order): (&RayBatch, std::ops::Range<usize>, Option<&[u32]>),
        coh: Coherence,
        occ: bool,
    ) -> TraceMode {
        match *self {
            RayPath::Fixed(m) => m,
            RayPath::Auto(n) => n.preferred_mode_in(rays, (range, order), coh, occ),
        }
    }

    /// Each block's path up front, for chunks in the given order (several per block); in
    /// sorted order a chunk is a block, and its path is picked once its order is known.
    fn given_blocks(&self, rays: &RayBatch, sorted: bool, occ: bool) -> Vec<TraceMode> {
        if sorted {
            return Vec::new();
        }
        // Read in place: a copy of every block (the whole file, in fresh pages) to sample
        // 16 packets of each cost `trace` more than the samples.
        (0..rays.len().div_ceil(BLOCK))
            .into_par_iter()
            .map(|b| {
                let range = b * BLOCK..((b + 1) * BLOCK).min(rays.len());
                let coh = Coherence::detect_in(rays, range.clone());
                self.pick((rays, range, None), coh, occ)
            })
            .collect()
    }
}

/// Chunk `k` of the batch (rays `k · chunk ..`, `len` of them): its rays, its
/// [`queue_order`](crate::render::sort::queue_order) when `sorted` (the wavefront's:
/// sorted unless coherent already), its coherence hint, decided from its own rays, and its
/// path: its block's in `blocks` (given order), else picked from the chunk as ordered.
fn chunk_of(
    rays: &RayBatch,
    (k, len, sorted): (usize, usize, bool),
    part: &mut RayBatch,
    (path, blocks, occ): (RayPath, &[TraceMode], bool),
) -> (Option<Vec<u32>>, Coherence, TraceMode) {
    let (order, coh) = chunk_rays(rays, (k, len, sorted), part);
    let mode = match blocks.get(k * chunk_size(sorted) / BLOCK) {
        Some(&m) => m,
        None => path.pick((part, 0..part.len(), order.as_deref()), coh, occ),
    };
    (order, coh, mode)
}

/// Chunk `k`'s rays (copied into `part`, a buffer its worker reuses), order and coherence
/// hint, as [`chunk_of`] gives them.
fn chunk_rays(
    rays: &RayBatch,
    (k, len, sorted): (usize, usize, bool),
    part: &mut RayBatch,
) -> (Option<Vec<u32>>, Coherence) {
    let s = k * chunk_size(sorted);
    rays.copy_range_into(s, s + len, part);
    let order = if sorted {
        crate::render::sort::queue_order(part)
    } else {
        None
    };
    (order, Coherence::detect(part))
}

/// Rays traced singly among the chunks whose paths are `modes` (chunk `k` holds rays
/// `k · chunk ..` of `n`).
pub fn single_rays(modes: &[TraceMode], n: usize, sorted: bool) -> usize {
    let chunk = chunk_size(sorted);
    modes
        .iter()
        .enumerate()
        .filter(|(_, &m)| m == TraceMode::Single)
        .map(|(k, _)| chunk.min(n - k * chunk))
        .sum()
}

/// Nearest hits of a batch on `threads` threads (0: the current pool), in chunks of
/// `chunk_size`, into `out`: `out[i]` is ray `i`'s hit. The output is sized once, to the
/// whole batch, and each chunk's hits
/// are copied into their place from a buffer each thread keeps: collecting the chunks' own
/// batches and concatenating them touched twice the output's memory in fresh pages, which
/// the kernel zeroes (10 M camera rays, 1 thread: 9.4-10.2 Mrays/s before, 22.2-23.6 after).
/// Returns each chunk's path.
pub fn trace_into(
    accel: &dyn Intersector,
    rays: &RayBatch,
    (path, threads, sorted): (RayPath, usize, bool),
    out: &mut HitBatch,
) -> Vec<TraceMode> {
    let chunk = chunk_size(sorted);
    // Every chunk writes all of its rays' hits, so a buffer of the right size is used as
    // it is: a caller that traces again into the same columns (or sized them before its
    // timer) pays no page faults and no fill here.
    if out.len() != rays.len() {
        out.reset(rays.len());
    }
    let HitBatch { t, u, v, prim } = out;
    crate::pool::with_threads(threads, || {
        let blocks = path.given_blocks(rays, sorted, false);
        let bufs: Workers<(HitBatch, RayBatch)> = Workers::new();
        t.par_chunks_mut(chunk)
            .zip(u.par_chunks_mut(chunk))
            .zip(v.par_chunks_mut(chunk))
            .zip(prim.par_chunks_mut(chunk))
            .enumerate()
            .with_max_len(1) // one task per chunk (see `bench::jobs::Job::run`)
            .map(|(k, (((t, u), v), prim))| {
                if let (false, Some(native)) = (sorted, accel.as_native()) {
                    // In the given order the native kernels read the chunk's rays in place
                    // and write its hits straight into the output: no copy either way.
                    let range = k * chunk..k * chunk + t.len();
                    let coh = Coherence::detect_in(rays, range.clone());
                    let mode = blocks[range.start / BLOCK];
                    native.intersect_range(rays, range, HitsMut { t, u, v, prim }, mode, coh);
                    return mode;
                }
                let mut w = Workers::mine(&bufs);
                let (h, part) = &mut *w;
                let (order, coh, mode) =
                    chunk_of(rays, (k, t.len(), sorted), part, (path, &blocks, false));
                match order {
                    Some(o) => accel.intersect_ordered(part, &o, h, mode, coh),
                    None => accel.intersect(part, h, mode, coh),
                }
                t.copy_from_slice(&h.t);
                u.copy_from_slice(&h.u);
                v.copy_from_slice(&h.v);
                prim.copy_from_slice(&h.prim);
                mode
            })
            .collect()
    })
}

/// Occlusion of a batch on `threads` threads, in chunks as [`trace_into`] cuts them, into
/// `out`, sized once to the whole batch; returns each chunk's path.
pub fn occlude_into(
    accel: &dyn Intersector,
    rays: &RayBatch,
    (path, threads, sorted): (RayPath, usize, bool),
    out: &mut Vec<bool>,
) -> Vec<TraceMode> {
    if out.len() != rays.len() {
        out.clear();
        out.resize(rays.len(), false);
    }
    crate::pool::with_threads(threads, || {
        let blocks = path.given_blocks(rays, sorted, true);
        let bufs: Workers<(Vec<bool>, RayBatch)> = Workers::new();
        out.par_chunks_mut(chunk_size(sorted))
            .enumerate()
            .with_max_len(1) // one task per chunk (see `bench::jobs::Job::run`)
            .map(|(k, dst)| {
                let mut w = Workers::mine(&bufs);
                let (o, part) = &mut *w;
                let (order, coh, mode) =
                    chunk_of(rays, (k, dst.len(), sorted), part, (path, &blocks, true));
                match order {
                    Some(ord) => accel.occluded_ordered(part, &ord, o, mode, coh),
                    None => accel.occluded(part, o, mode, coh),
                }
                dst.copy_from_slice(o);
                mode
            })
            .collect()
    })
}

/// Per-ray traversal counters of a trace (`--stats`): pbrt's `--stats` for our kernels.
#[derive(Debug, serde::Serialize)]
pub struct TraceStats {
    pub rays: usize,
    /// Node visits per ray (wide nodes for single rays and occlusion packets, BVH2 nodes or
    /// frustum steps for nearest-hit packets).
    pub nodes_per_ray: f64,
    /// Triangle tests per ray (one triangle against one ray or one packet).
    pub tris_per_ray: f64,
    /// Mean active lanes per node visit (packets; 1 for single rays).
    pub mean_active_lanes: f64,
    /// Packets traced (0 with --single).
    pub packets: u64,
    /// Share of those packets that handed a lane over to the single-ray walk.
    pub switched_share: f64,
}

impl TraceStats {
    pub fn of(c: crate::accel::stats::Counters, rays: usize) -> Self {
        TraceStats {
            rays,
            nodes_per_ray: c.nodes_per_ray(rays),
            tris_per_ray: c.tris_per_ray(rays),
            mean_active_lanes: c.mean_active_lanes(),
            packets: c.packets,
            switched_share: c.switched_share(),
        }
    }
    pub fn line(&self) -> String {
        format!(
            "stats: {:.2} nodes/ray, {:.2} triangle tests/ray, {:.1} mean active lanes per node visit, {} packets, {:.1} % of them switched to single rays",
            self.nodes_per_ray,
            self.tris_per_ray,
            self.mean_active_lanes,
            self.packets,
            100.0 * self.switched_share
        )
    }
}

/// The counting pass of `--stats`: the native kernels' counting instantiation over the
/// same rays, in the timed pass's chunks (`chunk_rays`), each with its coherence hint,
/// in its order (`--order sorted`: the chunk's queue order) and on the path the timed pass
/// took there (`modes`).
pub fn trace_counters(
    native: &NativeIntersector,
    rays: &RayBatch,
    (modes, sorted): (&[TraceMode], bool),
    occluded: bool,
) -> crate::accel::stats::Counters {
    let chunk = chunk_size(sorted);
    let mut c = crate::accel::stats::Counters::default();
    let mut part = RayBatch::default();
    for (k, s) in (0..rays.len()).step_by(chunk).enumerate() {
        let len = chunk.min(rays.len() - s);
        let (order, coh) = chunk_rays(rays, (k, len, sorted), &mut part);
        let mode = modes.get(k).copied().unwrap_or_default();
        c.add(&native.count(&part, order.as_deref(), mode, coh, occluded));
    }
    c
}
