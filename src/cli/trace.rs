//! `packtrace trace`: a ray file through either backend, nearest hits or occlusion, in
//! chunks on all cores, each chunk's coherence hint decided from its own rays.

use super::{check_output_dir, load_scene_for_queries, write_output, CliError, LoadArgs, Result};
use crate::io::npy;
use crate::{Backend, Order, Paths, TraceOptions};
use clap::Args;
use std::path::PathBuf;
use std::time::Instant;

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
    /// Trace with the exact referee (as `--backend exact`): every hit the exact nearest
    /// triangle (the lowest prim of an exact tie at a shared edge or vertex), its t the
    /// exact t correctly rounded to f32, u and v rounded from exact values; occlusion
    /// exact too. Slow: for small meshes and ray sets that are wanted exactly.
    #[arg(long, conflicts_with = "backend")]
    pub exact: bool,
    /// The order rays are traced in (hits always come back in file order).
    #[arg(long, value_enum, default_value_t = Order::Given)]
    pub order: Order,
    /// Worker threads of every phase: load, BVH build and trace (0: all cores).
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
    /// system CPU time: over seconds, the cores it kept busy), build_seconds, trace_seconds, mrays_per_s,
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
    // Memory: the peak is the build's. Before it, the scene gives up what tracing does not
    // read but the mesh, which the native build reads in place (no triangle list) and
    // frees before its 8-wide collapse (unless hits are refined, which reads it); the rays are read after it, into memory the build has freed. (4.2 M-triangle OBJ, 2 M rays: peak resident
    // 828 MB -> see docs/PERFORMANCE.md, "Memory".)
    let tb = Instant::now();
    scene.keep_only_for_queries_and_mesh();
    let tracer = if scene.refines() {
        scene.tracer(a.backend)?
    } else {
        crate::Tracer::from_mesh(std::mem::take(&mut scene.mesh), a.backend)?
    };
    scene.keep_only_for_queries();
    let build = tb.elapsed().as_secs_f64();
    let rays = read_rays_file(&a.rays)?;
    let opts = TraceOptions {
        threads: 0, // the command's pool (`run` installs `--threads` around it)
        order: a.order,
        paths: match (a.single, a.packets) {
            (true, _) => Paths::Single,
            (_, true) => Paths::Packets,
            _ => Paths::Auto,
        },
    };
    // The answers' columns are sized (and their pages faulted in) before the timer: the
    // timed part is the trace, as `bench` times it. `seconds` keeps the whole command.
    let mut occ = Vec::new();
    let mut hits = crate::accel::HitBatch::default();
    if a.occluded {
        occ.resize(rays.len(), false);
    } else {
        hits.reset(rays.len());
    }
    let tt = Instant::now();
    let (mut refined, mut refine_seconds) = (0usize, 0.0f64);
    let (hit_count, report) = if a.occluded {
        let report = tracer.occluded_into(&rays, &opts, &mut occ);
        let trace = tt.elapsed();
        write_output(&a.output, |w| npy::write_occ_to(w, &occ))?;
        ((occ.iter().filter(|&&o| o).count(), trace), report)
    } else {
        let report = tracer.trace_into(&rays, &opts, &mut hits);
        let trace = tt.elapsed();
        let tr = Instant::now();
        refined = scene.refine_hits(&rays, &mut hits);
        refine_seconds = tr.elapsed().as_secs_f64();
        write_output(&a.output, |w| npy::write_hits_to(w, &hits))?;
        (
            (hits.prim.iter().filter(|&&p| p >= 0).count(), trace),
            report,
        )
    };
    let whole = t0.elapsed().as_secs_f64();
    let cpu = cpu0.zip(crate::pool::cpu_seconds()).map(|(a, b)| b - a);
    let (hit_count, trace) = (hit_count.0, hit_count.1.as_secs_f64());
    // --stats is refused up front for other backends, so the native BVH is at hand.
    let stats = a
        .stats
        .then(|| tracer.count(&rays, &report, a.occluded))
        .flatten();
    let phases = tracer.native().filter(|_| a.stats).map(|n| n.bvh.phases);
    let single = report.single_rays();
    let tris = tracer.triangle_count();
    let path_name = match single {
        0 => "packets".to_string(),
        n if n == rays.len() => "single rays".to_string(),
        n => format!("single rays for {n} of {}", rays.len()),
    };
    let query = if a.occluded { "occluded" } else { "nearest" };
    if a.json {
        let mut j = serde_json::json!({
            "backend": tracer.name(),
            "query": query,
            "rays": rays.len(),
            "hits": hit_count,
            "triangles": tris,
            "seconds": whole,
            "cpu_seconds": cpu,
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
            tris,
            tracer.name(),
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
            eprintln!("{}", p.memory_line());
        }
        if let (Some(n), true) = (tracer.native(), a.stats) {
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
