//! `packtrace trace`: a ray file through either backend, nearest hits or occlusion, in
//! chunks on all cores, each chunk's coherence hint decided from its own rays.

use super::{
    check_output_dir, load_scene_refined, write_output, Backend, CliError, LoadArgs, Result,
};
use crate::accel::{Coherence, HitBatch, Intersector, NativeIntersector, RayBatch, TraceMode};
use crate::io::npy;
use clap::{Args, ValueEnum};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Order {
    /// Trace in file order.
    Given,
    /// The wavefront's order, in queues of 64 k rays: sorted by its key unless a queue's rays
    /// already come in runs of one key (then as given); hits come back in file order.
    Sorted,
}

#[derive(Args, Debug)]
pub struct TraceArgs {
    /// Scene file (.toml) or mesh (.obj).
    pub input: PathBuf,
    /// Rays: .npy, float32 (N, 8): ox oy oz dx dy dz tnear tfar; `-` for standard input.
    #[arg(long, value_name = "RAYS.npy")]
    pub rays: PathBuf,
    /// Hits: .npy, structured (t, u, v, prim); a miss is t = inf, prim = -1. `-` for
    /// standard output; a symlink is written through, a device or FIFO straight, a regular
    /// file replaced whole.
    #[arg(short, long, value_name = "HITS.npy")]
    pub output: PathBuf,
    /// The tracer: our native BVH and kernels, or Embree 4 (feature `embree`).
    #[arg(long, value_enum, default_value_t = Backend::Native)]
    pub backend: Backend,
    /// The order rays are traced in (hits always come back in file order).
    #[arg(long, value_enum, default_value_t = Order::Given)]
    pub order: Order,
    /// Worker threads (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Trace every ray singly (the default picks, per 64 k-ray block of the native
    /// backend, single rays or packets: whichever visits fewer nodes on a sample of 64
    /// packets of the block; the Embree backend traces packets).
    #[arg(long)]
    pub single: bool,
    /// Trace every ray in packets (see --single for the default).
    #[arg(long, conflicts_with = "single")]
    pub packets: bool,
    /// Any-hit instead of the nearest hit: write OCC.npy, dtype |u1, shape (N,), 1 where
    /// something lies in [tnear, tfar] (Embree: rtcOccluded1/16).
    #[arg(long)]
    pub occluded: bool,
    /// Move every hit on a Bézier object onto its bicubic surface by Newton steps and write
    /// that t (as `refine = true` on each Bézier object); u, v and prim stay the triangle's,
    /// so `check` still compares like with like. Not with --occluded.
    #[arg(long)]
    pub refine: bool,
    /// Print one JSON object: backend, query (nearest/occluded), rays, hits (rays with a
    /// hit, or occluded), triangles, build_seconds, trace_seconds, mrays_per_s,
    /// single_rays (rays traced singly, not in packets), with --stats the counters (stats)
    /// and the build's phase times (build_phases), and with refinement refined (hits moved)
    /// and refine_seconds.
    #[arg(long)]
    pub json: bool,
    /// Also count, per ray, wide/BVH2 nodes visited, triangles tested and mean active
    /// lanes per node visit (native backend; a separate counting pass over the same rays
    /// after the timed one, so the timing pays nothing), and print the build's time per
    /// phase: filter, ploc, reinsertion, leaf_collapse, layout, blocks, wide (seconds).
    #[arg(long)]
    pub stats: bool,
    /// No summary line.
    #[arg(short, long)]
    pub quiet: bool,
    #[command(flatten)]
    pub load: LoadArgs,
}

/// Reads a RAYS file (`-`: standard input) block by block into the ray columns; errors are
/// bad input naming the file.
pub fn read_rays_file(p: &Path) -> Result<RayBatch> {
    if p.as_os_str() == "-" {
        return npy::read_rays_from(std::io::stdin().lock())
            .map_err(|e| CliError::input(format!("standard input: {e}")));
    }
    // Refuse an oversized file before reading any of it.
    let max = npy::MAX_RAYS as u64 * 32 + 65536;
    let len = std::fs::metadata(p)
        .map_err(|e| CliError::input(format!("{}: cannot read: {e}", p.display())))?
        .len();
    if len > max {
        return Err(CliError::input(format!(
            "{}: {len} bytes is more than {} rays can take ({max} bytes)",
            p.display(),
            npy::MAX_RAYS
        )));
    }
    let f = std::fs::File::open(p)
        .map_err(|e| CliError::input(format!("{}: cannot read: {e}", p.display())))?;
    npy::read_rays_from(std::io::BufReader::new(f))
        .map_err(|e| CliError::input(format!("{}: {e}", p.display())))
}

/// Rays per chunk of [`trace_parallel`] and [`occlude_parallel`]. Sorted queues are sorted one
/// at a time, as the renderer does (a whole file at once misses the cache: ~100 ns/ray at
/// 2 M rays against ~5 ns/ray in 64 k queues).
fn chunk_size(sorted: bool) -> usize {
    if sorted {
        1 << 16
    } else {
        4096
    }
}

/// Runs `f` on a pool of `threads` threads (0: all cores), or here if none can start.
fn on_threads<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    match rayon::ThreadPoolBuilder::new().num_threads(threads).build() {
        Ok(p) => p.install(f),
        Err(_) => f(),
    }
}

/// Rays per block of the per-block path choice of [`RayPath::Auto`]: one sorted chunk, or
/// sixteen chunks in the given order.
const BLOCK: usize = 1 << 16;

/// How [`trace_parallel`] and [`occlude_parallel`] pick the path of each chunk.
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
    /// The path of `rays` traced in the order `order`.
    fn pick(&self, rays: &RayBatch, order: Option<&[u32]>, coh: Coherence, occ: bool) -> TraceMode {
        match *self {
            RayPath::Fixed(m) => m,
            RayPath::Auto(n) => n.preferred_mode(rays, order, coh, occ),
        }
    }

    /// Each block's path up front, for chunks in the given order (several per block); in
    /// sorted order a chunk is a block, and its path is picked once its order is known.
    fn given_blocks(&self, rays: &RayBatch, sorted: bool, occ: bool) -> Vec<TraceMode> {
        if sorted {
            return Vec::new();
        }
        (0..rays.len().div_ceil(BLOCK))
            .into_par_iter()
            .map(|b| {
                let part = rays.range(b * BLOCK, ((b + 1) * BLOCK).min(rays.len()));
                self.pick(&part, None, Coherence::detect(&part), occ)
            })
            .collect()
    }
}

/// Chunk `k` of the batch (rays `k · chunk ..`, `len` of them): its rays, its
/// [`queue_order`](crate::render::wavefront::queue_order) when `sorted` (the wavefront's:
/// sorted unless coherent already), its coherence hint, decided from its own rays, and its
/// path: its block's in `blocks` (given order), else picked from the chunk as ordered.
fn chunk_of(
    rays: &RayBatch,
    k: usize,
    len: usize,
    sorted: bool,
    (path, blocks, occ): (RayPath, &[TraceMode], bool),
) -> (RayBatch, Option<Vec<u32>>, Coherence, TraceMode) {
    let (part, order, coh) = chunk_rays(rays, k, len, sorted);
    let mode = match blocks.get(k * chunk_size(sorted) / BLOCK) {
        Some(&m) => m,
        None => path.pick(&part, order.as_deref(), coh, occ),
    };
    (part, order, coh, mode)
}

/// Chunk `k`'s rays, order and coherence hint, as [`chunk_of`] gives them.
fn chunk_rays(
    rays: &RayBatch,
    k: usize,
    len: usize,
    sorted: bool,
) -> (RayBatch, Option<Vec<u32>>, Coherence) {
    let s = k * chunk_size(sorted);
    let part = rays.range(s, s + len);
    let order = if sorted {
        crate::render::wavefront::queue_order(&part)
    } else {
        None
    };
    let coh = Coherence::detect(&part);
    (part, order, coh)
}

/// Rays traced singly among the chunks whose paths are `modes` (chunk `k` holds rays
/// `k · chunk ..` of `n`).
fn single_rays(modes: &[TraceMode], n: usize, sorted: bool) -> usize {
    let chunk = chunk_size(sorted);
    modes
        .iter()
        .enumerate()
        .filter(|(_, &m)| m == TraceMode::Single)
        .map(|(k, _)| chunk.min(n - k * chunk))
        .sum()
}

/// Nearest hits of a batch on `threads` threads, in chunks of `chunk_size`; `hits[i]` is
/// ray `i`'s hit. The output is allocated once, at its full size, and each chunk's hits
/// are copied into their place from a buffer each thread keeps: collecting the chunks' own
/// batches and concatenating them touched twice the output's memory in fresh pages, which
/// the kernel zeroes (10 M camera rays, 1 thread: 9.4-10.2 Mrays/s before, 22.2-23.6 after).
/// Also returns each chunk's path.
pub fn trace_parallel(
    accel: &dyn Intersector,
    rays: &RayBatch,
    path: RayPath,
    threads: usize,
    sorted: bool,
) -> (HitBatch, Vec<TraceMode>) {
    let chunk = chunk_size(sorted);
    let mut out = HitBatch::default();
    out.reset(rays.len());
    let HitBatch { t, u, v, prim } = &mut out;
    let modes = on_threads(threads, || {
        let blocks = path.given_blocks(rays, sorted, false);
        t.par_chunks_mut(chunk)
            .zip(u.par_chunks_mut(chunk))
            .zip(v.par_chunks_mut(chunk))
            .zip(prim.par_chunks_mut(chunk))
            .enumerate()
            .with_max_len(1) // one task per chunk (see `jobs::Job::run`)
            .map_init(HitBatch::default, |h, (k, (((t, u), v), prim))| {
                let (part, order, coh, mode) =
                    chunk_of(rays, k, t.len(), sorted, (path, &blocks, false));
                match order {
                    Some(o) => accel.intersect_ordered(&part, &o, h, mode, coh),
                    None => accel.intersect(&part, h, mode, coh),
                }
                t.copy_from_slice(&h.t);
                u.copy_from_slice(&h.u);
                v.copy_from_slice(&h.v);
                prim.copy_from_slice(&h.prim);
                mode
            })
            .collect()
    });
    (out, modes)
}

/// Occlusion of a batch on `threads` threads, in chunks as [`trace_parallel`] cuts them,
/// into one output allocated at its full size; also returns each chunk's path.
pub fn occlude_parallel(
    accel: &dyn Intersector,
    rays: &RayBatch,
    path: RayPath,
    threads: usize,
    sorted: bool,
) -> (Vec<bool>, Vec<TraceMode>) {
    let mut out = vec![false; rays.len()];
    let modes = on_threads(threads, || {
        let blocks = path.given_blocks(rays, sorted, true);
        out.par_chunks_mut(chunk_size(sorted))
            .enumerate()
            .with_max_len(1) // one task per chunk (see `jobs::Job::run`)
            .map_init(Vec::new, |o, (k, dst)| {
                let (part, order, coh, mode) =
                    chunk_of(rays, k, dst.len(), sorted, (path, &blocks, true));
                match order {
                    Some(ord) => accel.occluded_ordered(&part, &ord, o, mode, coh),
                    None => accel.occluded(&part, o, mode, coh),
                }
                dst.copy_from_slice(o);
                mode
            })
            .collect()
    });
    (out, modes)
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
/// same rays, in the timed pass's chunks ([`chunk_rays`]), each with its coherence hint,
/// in its order (`--order sorted`: the chunk's queue order) and on the path the timed pass
/// took there (`modes`).
fn trace_stats(
    native: &NativeIntersector,
    rays: &RayBatch,
    (modes, sorted): (&[TraceMode], bool),
    occluded: bool,
) -> TraceStats {
    let chunk = chunk_size(sorted);
    let mut c = crate::accel::stats::Counters::default();
    for (k, s) in (0..rays.len()).step_by(chunk).enumerate() {
        let (part, order, coh) = chunk_rays(rays, k, chunk.min(rays.len() - s), sorted);
        let mode = modes.get(k).copied().unwrap_or_default();
        c.add(&native.count(&part, order.as_deref(), mode, coh, occluded));
    }
    TraceStats::of(c, rays.len())
}

pub fn cmd_trace(a: TraceArgs) -> Result<()> {
    if a.json && crate::io::output::target(&a.output) == crate::io::output::Target::Stdout {
        return Err(CliError::input(
            "--json prints its summary on standard output, which `-o -` already takes: write the hits to a file, or drop --json",
        ));
    }
    if a.stats && a.backend != Backend::Native {
        return Err(CliError::input(
            "--stats counts the native kernels' steps: use it with --backend native",
        ));
    }
    if a.refine && a.occluded {
        return Err(CliError::input(
            "--refine moves nearest hits onto the surface, and --occluded reports no hit to move: drop one",
        ));
    }
    check_output_dir(&a.output)?;
    let scene = load_scene_refined(&a.input, &a.load, a.refine)?;
    let rays = read_rays_file(&a.rays)?;
    let tris = scene.triangles();
    let tb = Instant::now();
    let built = super::build(a.backend, &tris)?;
    let accel = built.get();
    let build = tb.elapsed().as_secs_f64();
    let path = match (a.single, a.packets, built.native()) {
        (true, _, _) => RayPath::Fixed(TraceMode::Single),
        (false, false, Some(n)) => RayPath::Auto(n),
        _ => RayPath::Fixed(TraceMode::Packets),
    };
    let tt = Instant::now();
    let sorted = matches!(a.order, Order::Sorted);
    let (mut refined, mut refine_seconds) = (0usize, 0.0f64);
    let (hit_count, modes) = if a.occluded {
        let (occ, modes) = occlude_parallel(accel, &rays, path, a.threads, sorted);
        let trace = tt.elapsed();
        write_output(&a.output, |w| npy::write_occ_to(w, &occ))?;
        ((occ.iter().filter(|&&o| o).count(), trace), modes)
    } else {
        let (mut hits, modes) = trace_parallel(accel, &rays, path, a.threads, sorted);
        let trace = tt.elapsed();
        let tr = Instant::now();
        refined = scene.refine_hits(&rays, &mut hits);
        refine_seconds = tr.elapsed().as_secs_f64();
        write_output(&a.output, |w| npy::write_hits_to(w, &hits))?;
        (
            (hits.prim.iter().filter(|&&p| p >= 0).count(), trace),
            modes,
        )
    };
    let (hit_count, trace) = (hit_count.0, hit_count.1.as_secs_f64());
    // --stats is refused up front for other backends, so the native BVH is at hand.
    let stats = built
        .native()
        .filter(|_| a.stats)
        .map(|n| trace_stats(n, &rays, (&modes, sorted), a.occluded));
    let phases = built.native().filter(|_| a.stats).map(|n| n.bvh.phases);
    let single = single_rays(&modes, rays.len(), sorted);
    let path_name = match single {
        0 => "packets".to_string(),
        n if n == rays.len() => "single rays".to_string(),
        n => format!("single rays for {n} of {}", rays.len()),
    };
    let query = if a.occluded { "occluded" } else { "nearest" };
    if a.json {
        let mut j = serde_json::json!({
            "backend": accel.name(),
            "query": query,
            "rays": rays.len(),
            "hits": hit_count,
            "triangles": tris.len(),
            "build_seconds": build,
            "trace_seconds": trace,
            "mrays_per_s": rays.len() as f64 / trace.max(1e-12) / 1e6,
            "single_rays": single,
        });
        if let Some(s) = &stats {
            j["stats"] = serde_json::to_value(s).expect("plain numbers");
        }
        if let Some(p) = &phases {
            j["build_phases"] = serde_json::to_value(p).expect("plain numbers");
        }
        if scene.refines() {
            j["refined"] = refined.into();
            j["refine_seconds"] = refine_seconds.into();
        }
        println!("{j}");
    } else if !a.quiet {
        eprintln!(
            "{}: {} rays, {} {}, {} triangles [{}, {path_name}]: build {:.3} s, trace {:.3} s, {:.2} Mrays/s",
            a.output.display(),
            rays.len(),
            hit_count,
            if a.occluded { "occluded" } else { "hits" },
            tris.len(),
            accel.name(),
            build,
            trace,
            rays.len() as f64 / trace.max(1e-12) / 1e6
        );
        if scene.refines() {
            eprintln!(
                "refine: {refined} of {hit_count} hits moved onto the bicubic surface in {refine_seconds:.3} s ({:.0} ns per hit)",
                refine_seconds * 1e9 / hit_count.max(1) as f64
            );
        }
        if let Some(p) = &phases {
            eprintln!("{}", p.line());
        }
        if let Some(s) = &stats {
            eprintln!("{}", s.line());
        }
    }
    Ok(())
}
