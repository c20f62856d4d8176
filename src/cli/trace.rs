//! `packtrace trace`: a ray file through either backend, nearest hits or occlusion,
//! streamed in blocks ([`crate::stream`]): read, traced on all cores and written side by
//! side, each chunk's coherence hint decided from its own rays.

use super::{check_output_dir, load_scene_for_queries, CliError, LoadArgs, Result};
use crate::driver::TraceStats;
use crate::{Backend, Order, Paths, StreamOptions, TraceOptions};
use clap::Args;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args, Debug)]
pub struct TraceArgs {
    /// Scene file (.toml) or mesh (.obj).
    pub input: PathBuf,
    /// Rays: .npy, float32 (N, 8): ox oy oz dx dy dz tnear tfar; `-` for standard input.
    /// Read in blocks of 256 k rays and traced as they come, so any number of rays runs in
    /// the memory of a few blocks; a file shorter or longer than its header says is refused
    /// (exit 2) before anything is written.
    #[arg(long, value_name = "RAYS.npy")]
    pub rays: PathBuf,
    /// Hits: .npy, structured (t, u, v, prim); a miss is t = inf, prim = -1. `-` for
    /// standard output; a symlink is written through, a device or FIFO straight, a regular
    /// file replaced whole: written beside it and renamed when complete, so a bad ray
    /// stream, a full disk or an interrupt leaves the old file (or none). To standard
    /// output, a device or a FIFO the blocks already written stay written, and the command
    /// ends with a non-zero status.
    #[arg(short, long, value_name = "HITS.npy")]
    pub output: PathBuf,
    /// The tracer: our native BVH and kernels, or Embree 4 (feature `embree`).
    #[arg(long, value_enum, default_value_t = Backend::Native)]
    pub backend: Backend,
    /// Trace with the exact referee (as `--backend exact`): every hit the exact nearest
    /// triangle (the lowest prim of an exact tie at a shared edge or vertex), its t the
    /// exact t correctly rounded to f32, u and v rounded from exact values; occlusion
    /// exact too. Slow: for small meshes and ray sets that are wanted exactly.
    #[arg(long, conflicts_with = "backend")]
    pub exact: bool,
    /// The order rays are traced in (hits always come back in file order).
    #[arg(long, value_enum, default_value_t = Order::Given)]
    pub order: Order,
    /// Worker threads of every phase: load, BVH build and trace (0: all cores). The
    /// stream's reader and writer run on a thread each beside them, mostly waiting on I/O.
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
    /// hit, or occluded), triangles, seconds (the whole command), cpu_seconds (its user +
    /// system CPU time: over seconds, the cores it kept busy), load_seconds, build_seconds,
    /// trace_seconds, read_seconds and write_seconds (each stage's busy time; the three
    /// overlap), mrays_per_s (rays over trace_seconds), single_rays (rays traced singly,
    /// not in packets), blocks, peak_rays_held, peak_resident_mb; with --stats the counters
    /// (stats), the build's phase times (build_phases) and memory (build_memory: peak
    /// resident MB at its start and each phase's rise of it) and the tracer's structures
    /// (tracer_mb); with refinement refined (hits moved) and refine_seconds.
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

/// Reads a RAYS file ([`crate::read_rays`]); errors are bad input naming the file.
pub fn read_rays_file(p: &std::path::Path) -> Result<crate::accel::RayBatch> {
    crate::read_rays(p).map_err(CliError::from)
}

pub fn cmd_trace(mut a: TraceArgs) -> Result<()> {
    if a.exact {
        a.backend = Backend::Exact;
    }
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
    let t0 = Instant::now();
    let cpu0 = crate::pool::cpu_seconds();
    let mut scene = load_scene_for_queries(&a.input, &a.load, a.refine)?;
    let load = t0.elapsed().as_secs_f64();
    // Memory: the peak is the build's. Before it, the scene gives up what tracing does not
    // read but the mesh, which the native build reads in place (no triangle list) and
    // frees before its 8-wide collapse (unless hits are refined, which reads it). The rays
    // then stream through in blocks (docs/PERFORMANCE.md, "Memory").
    let tb = Instant::now();
    scene.keep_only_for_queries_and_mesh();
    let tracer = if scene.refines() || !scene.direct.is_empty() {
        scene.tracer(a.backend)?
    } else {
        crate::Tracer::from_mesh(std::mem::take(&mut scene.mesh), a.backend)?
    };
    scene.keep_only_for_queries();
    let build = tb.elapsed().as_secs_f64();
    let bar = progress_bar(!a.quiet && !a.json && std::io::stderr().is_terminal());
    let show = |done: u64, total: u64| {
        bar.set_length(total);
        bar.set_position(done);
    };
    let opts = StreamOptions {
        trace: TraceOptions {
            threads: 0, // the command's pool (`run` installs `--threads` around it)
            order: a.order,
            paths: match (a.single, a.packets) {
                (true, _) => Paths::Single,
                (_, true) => Paths::Packets,
                _ => Paths::Auto,
            },
        },
        occluded: a.occluded,
        refine: scene.refines().then_some(&scene),
        count: a.stats,
        progress: Some(&show),
    };
    let r = crate::trace_file(&tracer, &a.rays, &a.output, &opts);
    bar.finish_and_clear();
    let r = r?;
    let whole = t0.elapsed().as_secs_f64();
    let cpu = cpu0.zip(crate::pool::cpu_seconds()).map(|(a, b)| b - a);
    // --stats is refused up front for other backends, so the native BVH is at hand.
    let stats = r.counters.map(|c| TraceStats::of(c, r.rays as usize));
    let native = tracer.native().filter(|_| a.stats);
    let phases = native.map(|n| n.bvh.phases);
    let tris = tracer.triangle_count();
    let path_name = match r.single_rays {
        0 => "packets".to_string(),
        n if n == r.rays => "single rays".to_string(),
        n => format!("single rays for {n} of {}", r.rays),
    };
    let query = if a.occluded { "occluded" } else { "nearest" };
    let rate = r.rays as f64 / r.trace_seconds.max(1e-12) / 1e6;
    if a.json {
        let mut j = serde_json::json!({
            "backend": tracer.name(),
            "query": query,
            "rays": r.rays,
            "hits": r.answered,
            "triangles": tris,
            "seconds": whole,
            "cpu_seconds": cpu,
            "load_seconds": load,
            "build_seconds": build,
            "trace_seconds": r.trace_seconds,
            "read_seconds": r.read_seconds,
            "write_seconds": r.write_seconds,
            "mrays_per_s": rate,
            "single_rays": r.single_rays,
            "blocks": r.blocks,
            "peak_rays_held": r.peak_rays_held,
            "peak_resident_mb": crate::pool::peak_resident_bytes() as f64 / 1e6,
        });
        if let Some(s) = &stats {
            j["stats"] = serde_json::to_value(s).expect("plain numbers");
        }
        if let (Some(p), Some(n)) = (&phases, native) {
            j["build_phases"] = serde_json::to_value(p).expect("plain numbers");
            j["build_memory"] = p.memory_json();
            j["tracer_mb"] = n
                .memory()
                .iter()
                .map(|&(k, b)| (k.to_string(), (b as f64 / 1e6).into()))
                .collect::<serde_json::Map<_, _>>()
                .into();
        }
        if scene.refines() {
            j["refined"] = r.refined.into();
            j["refine_seconds"] = r.refine_seconds.into();
        }
        println!("{j}");
    } else if !a.quiet {
        eprintln!(
            "{}: {} rays, {} {}, {} triangles [{}, {path_name}]: build {:.3} s, trace {:.3} s, {rate:.2} Mrays/s",
            a.output.display(),
            r.rays,
            r.answered,
            if a.occluded { "occluded" } else { "hits" },
            tris,
            tracer.name(),
            build,
            r.trace_seconds,
        );
        if scene.refines() {
            eprintln!(
                "refine: {} of {} hits moved onto the bicubic surface in {:.3} s ({:.0} ns per hit)",
                r.refined,
                r.answered,
                r.refine_seconds,
                r.refine_seconds * 1e9 / r.answered.max(1) as f64
            );
        }
        if a.stats {
            eprintln!(
                "stream: {} blocks; read {:.3} s, trace {:.3} s, write {:.3} s (busy time of each stage, overlapped), {whole:.3} s in all; at most {} rays held; peak resident {:.1} MB",
                r.blocks,
                r.read_seconds,
                r.trace_seconds,
                r.write_seconds,
                r.peak_rays_held,
                crate::pool::peak_resident_bytes() as f64 / 1e6
            );
        }
        if let (Some(p), Some(n)) = (&phases, native) {
            eprintln!("{}", p.line());
            eprintln!("{}", p.memory_line());
            let parts: Vec<String> = n
                .memory()
                .iter()
                .map(|(k, b)| format!("{k} {:.1}", *b as f64 / 1e6))
                .collect();
            eprintln!("tracer memory (MB): {}", parts.join(", "));
        }
        if let Some(s) = &stats {
            eprintln!("{}", s.line());
        }
    }
    Ok(())
}

/// The bar of a trace on a terminal: rays answered of the file's.
fn progress_bar(on: bool) -> indicatif::ProgressBar {
    if !on {
        return indicatif::ProgressBar::hidden();
    }
    let b = indicatif::ProgressBar::new(0);
    if let Ok(s) = indicatif::ProgressStyle::with_template(
        "{spinner} tracing [{bar:40}] {pos}/{len} rays, {elapsed} elapsed, ~{eta} left",
    ) {
        b.set_style(s.progress_chars("=> "));
    }
    b
}
