//! `packtrace bench`: trace throughput per ray kind, per backend and path, on the same rays
//! in the same run, with the native/Embree ratios of the speed targets.

use super::{make_rays, CliError, LoadArgs, RayKind};
use crate::accel::build::bvh::BuildQuality;
use crate::accel::stats::Counters;
use crate::accel::{Coherence, HitBatch, Intersector, NativeIntersector, RayBatch, TraceMode};
use crate::render::wavefront::{queue_order, sort_order};
use crate::scene::Scene;
use clap::{Args, ValueEnum};
use serde::Serialize;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Scenes (.toml) or meshes (.obj); default: scenes/teapot.toml.
    pub scenes: Vec<PathBuf>,
    /// Backends to measure, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "native,embree")]
    pub backend: Vec<super::Backend>,
    /// Also measure with this many threads (1: single-threaded only).
    #[arg(long, default_value_t = 1, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=1024))]
    pub threads: usize,
    /// Ray kinds to measure, comma-separated (default: all).
    #[arg(long, value_delimiter = ',')]
    pub kinds: Vec<Kind>,
    /// Image width of the camera-based ray sets (width × height is at most 2^25 rays).
    #[arg(long, default_value_t = 1920, value_parser = clap::value_parser!(u32).range(1..=16384))]
    pub width: u32,
    /// Image height of the camera-based ray sets.
    #[arg(long, default_value_t = 1080, value_parser = clap::value_parser!(u32).range(1..=16384))]
    pub height: u32,
    /// Rays of the random and random-hit sets (at most 2^25).
    #[arg(long, default_value_t = 1_000_000, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=MAX_SET as u64))]
    pub random: usize,
    /// Repetitions per measurement (the best is kept).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub reps: u32,
    /// Loop one native kernel of this kind for `--seconds`, for a profiler.
    #[arg(long)]
    pub kernel: Option<Kind>,
    /// Path of the `--kernel` loop: single rays, packets, or sorted wavefront.
    #[arg(long, value_enum, default_value_t = KernelPath::Packets)]
    pub kernel_path: KernelPath,
    /// Seconds the `--kernel` loop runs (more than 0, at most 86400).
    #[arg(long, default_value_t = 10.0, value_parser = seconds)]
    pub seconds: f64,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub load: LoadArgs,
}

/// Rays in one benchmark set at most: the set is held four times over (given, sorted and
/// their chunks), 128 bytes a ray, so 2^25 rays take about 4 GiB.
pub const MAX_SET: usize = 1 << 25;

/// `--seconds`: a finite duration in (0, 86400].
fn seconds(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|e| format!("{s:?} is not a number: {e}"))?;
    if v.is_finite() && v > 0.0 && v <= 86400.0 {
        Ok(v)
    } else {
        Err(format!("{s} is not a duration in (0, 86400] seconds"))
    }
}

/// Ray kinds of the benchmark.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Kind {
    /// Camera rays, width × height, 1 spp.
    Primary,
    /// Occlusion rays from the primary hits to the first light.
    Shadow,
    /// Mirror rays from the primary hits.
    Reflection,
    /// Refracted rays from the primary hits.
    Refraction,
    /// Mirror rays of generations 2 to 4, one set.
    Secondary,
    /// Uniform random rays in the scene bounds (most miss).
    Random,
    /// Rays from a sphere around the scene aimed at random points of its surface.
    RandomHit,
}

impl Kind {
    const ALL: [Kind; 7] = [
        Kind::Primary,
        Kind::Shadow,
        Kind::Reflection,
        Kind::Refraction,
        Kind::Secondary,
        Kind::Random,
        Kind::RandomHit,
    ];
    fn occlusion(self) -> bool {
        self == Kind::Shadow
    }
    /// The speed target (README, "Performance"): native's best path over Embree at its
    /// best must reach this ratio. Uniform random rays, mostly misses, have none.
    fn required(self) -> Option<f64> {
        match self {
            Kind::Primary | Kind::Reflection | Kind::Refraction => Some(1.0),
            Kind::Shadow => Some(1.2),
            Kind::Secondary => Some(0.9),
            Kind::RandomHit => Some(0.8),
            Kind::Random => None,
        }
    }
}

/// Embree's ray-query flag of a row, spelled as in the report.
fn query_name(c: Coherence) -> &'static str {
    match c {
        Coherence::Coherent => "coherent",
        Coherence::Incoherent => "incoherent",
    }
}

/// One measured configuration.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    pub backend: &'static str,
    /// `single`, `packets` or `wavefront` (native sort + packets).
    pub path: &'static str,
    /// `given` or `sorted` (rays pre-sorted by our key, sort not timed).
    pub order: &'static str,
    /// Embree scene flags (`robust`/`default`); `-` for native.
    pub flags: &'static str,
    /// The coherence hint: Embree's ray-query flag (`coherent`/`incoherent`), or `auto` for
    /// native, which decides per 64 k-ray chunk from the rays ([`Coherence::detect`],
    /// inside the timing) as `trace` does.
    pub query: &'static str,
    pub threads: usize,
    pub mrays_per_s: f64,
    pub seconds: f64,
    /// Sort time inside `seconds` (wavefront path only).
    pub sort_seconds: f64,
}

#[derive(Debug, Serialize)]
pub struct KindReport {
    pub kind: Kind,
    pub rays: usize,
    pub rows: Vec<Row>,
    /// Native counters per ray (packets path).
    pub packet_counters: PerRay,
    pub single_counters: PerRay,
    /// Native at its best over Embree at its best, one thread (see README).
    pub target: Option<Target>,
    /// Embree's best coherent-flag packet rate over its best incoherent one (given order,
    /// one thread): near 1 means the hint does not take effect.
    pub embree_coherent_speedup: Option<f64>,
}

#[derive(Debug, Serialize, Default)]
pub struct PerRay {
    pub nodes_per_ray: f64,
    pub tris_per_ray: f64,
    /// Mean active lanes per node visit (packets).
    pub mean_active_lanes: f64,
}

#[derive(Debug, Serialize)]
pub struct Target {
    /// The winning native configuration.
    pub native: String,
    /// The winning Embree configuration.
    pub embree: String,
    pub ratio: f64,
    /// The ratio the target asks for; `null` where there is none.
    pub required: Option<f64>,
}

#[derive(Debug, Serialize)]
pub struct SceneReport {
    pub scene: String,
    pub triangles: usize,
    pub build: Vec<BuildRow>,
    pub sah_cost: f64,
    pub build_target: Option<Target>,
    pub kinds: Vec<KindReport>,
}

#[derive(Debug, Serialize)]
pub struct BuildRow {
    pub backend: &'static str,
    pub flags: &'static str,
    pub threads: String,
    pub seconds: f64,
}

fn best_of(reps: u32, mut f: impl FnMut() -> Duration) -> f64 {
    (0..reps.max(1))
        .map(|_| f().as_secs_f64())
        .fold(f64::INFINITY, f64::min)
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
}

/// Traces `rays` (chunks of [`CHUNK`] rays, the unit a thread takes) with `threads` threads,
/// timing the trace only. `coh: None` decides each chunk's hint from its rays, in the timing.
fn trace_time(
    acc: &dyn Intersector,
    rays: &[RayBatch],
    occlusion: bool,
    mode: TraceMode,
    coh: Option<Coherence>,
    threads: usize,
) -> Duration {
    use rayon::prelude::*;
    let run = |b: &RayBatch| {
        let coh = coh.unwrap_or_else(|| Coherence::detect(b));
        if occlusion {
            let mut o = Vec::new();
            acc.occluded(b, &mut o, mode, coh);
        } else {
            let mut h = HitBatch::default();
            acc.intersect(b, &mut h, mode, coh);
        }
    };
    if threads <= 1 {
        let t = Instant::now();
        rays.iter().for_each(run);
        return t.elapsed();
    }
    // The pool's threads start outside the timing.
    let pool = pool(threads);
    let t = Instant::now();
    pool.install(|| rays.par_iter().for_each(run));
    t.elapsed()
}

/// Cuts a batch into chunks (the unit a thread takes), copying once, outside the timing.
fn chunks(rays: &RayBatch, n: usize) -> Vec<RayBatch> {
    (0..rays.len())
        .step_by(n)
        .map(|s| rays.permuted(&(s as u32..(s + n).min(rays.len()) as u32).collect::<Vec<_>>()))
        .collect()
}

const CHUNK: usize = 1 << 16;

/// The path a `--kernel` loop runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum KernelPath {
    Single,
    Packets,
    /// Sort each 64 k-ray chunk, then trace packets in that order.
    Wavefront,
}

/// The native sorted wavefront over one queue: its wavefront order ([`queue_order`]: sorted
/// unless coherent already), then packets in that order. Returns the sort stage's share of
/// the time.
fn wavefront(native: &NativeIntersector, q: &RayBatch, occ: bool) -> Duration {
    let ts = Instant::now();
    let order = queue_order(q);
    let coh = Coherence::detect(q);
    let sort = ts.elapsed();
    let packets = TraceMode::Packets;
    match (order, occ) {
        (Some(o), true) => native.occluded_ordered(q, &o, &mut Vec::new(), packets, coh),
        (Some(o), false) => native.intersect_ordered(q, &o, &mut HitBatch::default(), packets, coh),
        (None, true) => native.occluded(q, &mut Vec::new(), packets, coh),
        (None, false) => native.intersect(q, &mut HitBatch::default(), packets, coh),
    }
    sort
}

/// The rays of one kind, the same set for the table and for a `--kernel` loop.
fn ray_set(a: &BenchArgs, scene: &Scene, kind: Kind) -> Result<RayBatch, CliError> {
    let size = (a.width, a.height);
    let pixels = a.width as usize * a.height as usize;
    if pixels > MAX_SET {
        return Err(CliError::input(format!(
            "bench: --width {} --height {} is {pixels} camera rays, more than the {MAX_SET} a benchmark set may hold (about 4 GiB)",
            a.width, a.height
        )));
    }
    Ok(match kind {
        Kind::Primary => make_rays(scene, RayKind::Primary, 0, 1, size, 1)?,
        Kind::Shadow => make_rays(scene, RayKind::Shadow, 0, 1, size, 1)?,
        Kind::Reflection => make_rays(scene, RayKind::Reflection, 0, 1, size, 1)?,
        Kind::Refraction => make_rays(scene, RayKind::Refraction, 0, 1, size, 1)?,
        Kind::Random => make_rays(scene, RayKind::Random, a.random, 1, size, 1)?,
        Kind::RandomHit => make_rays(scene, RayKind::RandomHit, a.random, 1, size, 1)?,
        Kind::Secondary => {
            let mut all = RayBatch::default();
            for g in 2..=4 {
                let r = make_rays(scene, RayKind::Reflection, 0, 1, size, g)?;
                for i in 0..r.len() {
                    all.push(r.get(i));
                }
            }
            all
        }
    })
}

/// One configuration of the table: who traces, how, and the closure that times one round
/// (trace time, and the sort's share of it).
struct Job<'a> {
    backend: &'static str,
    path: &'static str,
    order: &'static str,
    flags: &'static str,
    query: &'static str,
    threads: usize,
    run: Box<dyn Fn() -> (Duration, Duration) + 'a>,
}

/// The native jobs at `t` threads: single rays, packets and the sorted wavefront, each
/// deciding coherence from the rays.
fn native_jobs<'a>(
    native: &'a NativeIntersector,
    given: &'a [RayBatch],
    occ: bool,
    t: usize,
) -> Vec<Job<'a>> {
    let mut jobs = Vec::new();
    for (path, mode) in [
        ("single", TraceMode::Single),
        ("packets", TraceMode::Packets),
    ] {
        jobs.push(Job {
            backend: "native",
            path,
            order: "given",
            flags: "-",
            query: "auto",
            threads: t,
            run: Box::new(move || {
                (
                    trace_time(native, given, occ, mode, None, t),
                    Duration::ZERO,
                )
            }),
        });
    }
    // Sorted wavefront: order each chunk (as the renderer orders a queue), then trace.
    jobs.push(Job {
        backend: "native",
        path: "wavefront",
        order: "given",
        flags: "-",
        query: "auto",
        threads: t,
        run: Box::new(move || {
            let work = |c: &RayBatch| wavefront(native, c, occ);
            if t <= 1 {
                let t0 = Instant::now();
                let st = given.iter().map(work).sum::<Duration>();
                return (t0.elapsed(), st);
            }
            use rayon::prelude::*;
            let pool = pool(t); // started outside the timing
            let t0 = Instant::now();
            let st = pool.install(|| given.par_iter().map(work).sum::<Duration>());
            (t0.elapsed(), st / t as u32)
        }),
    });
    jobs
}

/// The Embree jobs at `t` threads: rtcIntersect1/rtcOccluded1 and the 16-wide packet calls,
/// × given and sorted order × coherent and incoherent query flag, for each scene in `embree`
/// (one per scene-flag setting). The best of them is "Embree at its best".
fn embree_jobs<'a>(
    embree: &'a [(&'static str, Box<dyn Intersector>)],
    given: &'a [RayBatch],
    sorted: &'a [RayBatch],
    occ: bool,
    t: usize,
) -> Vec<Job<'a>> {
    let mut jobs = Vec::new();
    for (flags, e) in embree {
        for (path, mode) in [
            ("single", TraceMode::Single),
            ("packets", TraceMode::Packets),
        ] {
            for (order, set) in [("given", given), ("sorted", sorted)] {
                for coh in [Coherence::Coherent, Coherence::Incoherent] {
                    let e = e.as_ref();
                    jobs.push(Job {
                        backend: "embree",
                        path,
                        order,
                        flags,
                        query: query_name(coh),
                        threads: t,
                        run: Box::new(move || {
                            (trace_time(e, set, occ, mode, Some(coh), t), Duration::ZERO)
                        }),
                    });
                }
            }
        }
    }
    jobs
}

fn bench_kind(
    a: &BenchArgs,
    scene: &Scene,
    native: &NativeIntersector,
    embree: &[(&'static str, Box<dyn Intersector>)],
    kind: Kind,
) -> Result<KindReport, CliError> {
    let rays = ray_set(a, scene, kind)?;
    if rays.is_empty() {
        // Nothing to time (an empty scene, or no hits to bounce from): no rows, no rate.
        return Ok(KindReport {
            kind,
            rays: 0,
            rows: Vec::new(),
            packet_counters: PerRay::default(),
            single_counters: PerRay::default(),
            target: None,
            embree_coherent_speedup: None,
        });
    }
    let occ = kind.occlusion();
    let given = chunks(&rays, CHUNK);
    let perm = sort_order(&rays);
    let sorted = chunks(&rays.permuted(&perm), CHUNK);
    let n = rays.len().max(1) as f64;
    let mut threads = vec![1];
    if a.threads > 1 {
        threads.push(a.threads);
    }
    let mut jobs = Vec::new();
    for &t in &threads {
        if a.backend.contains(&super::Backend::Native) {
            jobs.extend(native_jobs(native, &given, occ, t));
        }
        jobs.extend(embree_jobs(embree, &given, &sorted, occ, t));
    }
    // Every configuration is measured once per round and the best round kept: rounds
    // interleave the backends, so a noisy spell on the shared machine hits them alike.
    let mut best = vec![(f64::INFINITY, 0.0); jobs.len()];
    for _ in 0..a.reps.max(1) {
        for (j, job) in jobs.iter().enumerate() {
            let (d, sort) = (job.run)();
            if d.as_secs_f64() < best[j].0 {
                best[j] = (d.as_secs_f64(), sort.as_secs_f64());
            }
        }
    }
    let rows: Vec<Row> = jobs
        .iter()
        .zip(&best)
        .map(|(j, &(secs, sort))| Row {
            backend: j.backend,
            path: j.path,
            order: j.order,
            flags: j.flags,
            query: j.query,
            threads: j.threads,
            mrays_per_s: n / secs / 1e6,
            seconds: secs,
            sort_seconds: sort,
        })
        .collect();
    let per_ray = |c: Counters| PerRay {
        nodes_per_ray: c.nodes as f64 / n,
        tris_per_ray: c.tris as f64 / n,
        mean_active_lanes: if c.nodes > 0 {
            c.active_lanes as f64 / c.nodes as f64
        } else {
            0.0
        },
    };
    let coh = Coherence::detect(&rays);
    let packet_counters = per_ray(native.count(&rays, TraceMode::Packets, coh, occ));
    let single_counters = per_ray(native.count(&rays, TraceMode::Single, coh, occ));
    Ok(KindReport {
        kind,
        rays: rays.len(),
        target: target_for(kind, &rows),
        embree_coherent_speedup: coherent_speedup(&rows),
        rows,
        packet_counters,
        single_counters,
    })
}

/// The fastest one-thread row that `f` accepts.
fn fastest<'r>(rows: &'r [Row], f: impl Fn(&Row) -> bool) -> Option<&'r Row> {
    rows.iter()
        .filter(|r| r.threads == 1 && f(r))
        .max_by(|a, b| a.mrays_per_s.total_cmp(&b.mrays_per_s))
}

fn describe(r: &Row) -> String {
    if r.backend == "native" {
        format!("native {}", r.path)
    } else {
        format!("embree {} {} {} {}", r.path, r.order, r.flags, r.query)
    }
}

/// The speed target of a kind (README, "Performance"): native at its best (any path) over
/// Embree at its best (any call, order, query flag and scene flags), one thread.
fn target_for(kind: Kind, rows: &[Row]) -> Option<Target> {
    let n = fastest(rows, |r| r.backend == "native")?;
    let e = fastest(rows, |r| r.backend == "embree")?;
    Some(Target {
        native: describe(n),
        embree: describe(e),
        ratio: n.mrays_per_s / e.mrays_per_s,
        required: kind.required(),
    })
}

/// Embree's coherent-flag packets over its incoherent ones, both at their best (given order).
fn coherent_speedup(rows: &[Row]) -> Option<f64> {
    let pk = |q: &'static str| {
        fastest(rows, |r| {
            r.backend == "embree" && r.path == "packets" && r.order == "given" && r.query == q
        })
    };
    Some(pk("coherent")?.mrays_per_s / pk("incoherent")?.mrays_per_s)
}

fn bench_scene(a: &BenchArgs, path: &std::path::Path) -> Result<SceneReport, CliError> {
    let scene = super::load_scene(path, &a.load)?;
    let tris = scene.triangles();
    let mut build = Vec::new();
    let mut threads = vec![1usize];
    if a.threads > 1 {
        threads.push(a.threads);
    }
    // The target compares single-threaded builds; the whole native structure is timed
    // (the BVH2 with its triangle blocks, and the 8-wide tree for single rays).
    for &t in &threads {
        let workers = pool(t);
        let s = best_of(a.reps, || {
            let t0 = Instant::now();
            let b = workers.install(|| NativeIntersector::new(&tris, BuildQuality::default()));
            let d = t0.elapsed();
            drop(b);
            d
        });
        build.push(BuildRow {
            backend: "native",
            flags: "-",
            threads: t.to_string(),
            seconds: s,
        });
    }
    let native = NativeIntersector::new(&tris, BuildQuality::default()).map_err(CliError::input)?;
    let sah_cost = native.bvh.sah_cost();
    #[allow(unused_mut)]
    let mut embree: Vec<(&'static str, Box<dyn Intersector>)> = Vec::new();
    #[allow(unused_mut)]
    let mut build_target = None;
    if a.backend.contains(&super::Backend::Embree) {
        #[cfg(feature = "embree")]
        {
            use crate::accel::backends::embree::{EmbreeIntersector, SceneFlags};
            let mut best_e = f64::INFINITY;
            let all_flags = [
                ("robust", SceneFlags::Robust),
                ("default", SceneFlags::Default),
            ];
            // Every build is timed before the traced scenes exist: a live device's threads
            // would join the build of a later "threads=1" device.
            for (name, flags) in all_flags {
                for &t in &threads {
                    let s = best_of(a.reps, || {
                        // Scene build and commit only: a device is made once per program.
                        let e = EmbreeIntersector::with_threads(&tris, flags, Some(t));
                        e.map_or(Duration::MAX, |e| e.build_time)
                    });
                    if t == 1 {
                        best_e = best_e.min(s);
                    }
                    build.push(BuildRow {
                        backend: "embree",
                        flags: name,
                        threads: t.to_string(),
                        seconds: s,
                    });
                }
            }
            for (name, flags) in all_flags {
                // The traced scenes' devices keep Embree's default thread setting: with
                // "threads=1" devices alive, the TBB worker that a 2-thread build started
                // spun in sched_yield for the rest of the run, a whole core taken from
                // every later measurement of both backends (rtcIntersect* itself runs on
                // the caller's thread whatever the setting).
                embree.push((
                    name,
                    Box::new(
                        EmbreeIntersector::with_threads(&tris, flags, None)
                            .map_err(CliError::runtime)?,
                    ),
                ));
            }
            let native_secs = build[0].seconds; // the single-threaded native build
            build_target = (!tris.is_empty()).then(|| Target {
                native: "native build".into(),
                embree: "embree HIGH build (faster flags)".into(),
                ratio: best_e / native_secs,
                required: Some(1.0),
            });
        }
        #[cfg(not(feature = "embree"))]
        return Err(CliError::input("bench: this build has no Embree backend (build with --features embree, or pass --backend native)"));
    }
    let kinds = if a.kinds.is_empty() {
        Kind::ALL.to_vec()
    } else {
        a.kinds.clone()
    };
    let mut reports = Vec::new();
    for k in kinds {
        if !a.json {
            eprint!("\r{}: measuring {:?}...          ", path.display(), k);
        }
        reports.push(bench_kind(a, &scene, &native, &embree, k)?);
    }
    if !a.json {
        eprint!("\r{:60}\r", "");
    }
    Ok(SceneReport {
        scene: path.display().to_string(),
        triangles: tris.len(),
        build,
        sah_cost,
        build_target,
        kinds: reports,
    })
}

fn cpu_name() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

fn print_table(r: &SceneReport) {
    println!(
        "\n{} — {} triangles, SAH cost {:.1}",
        r.scene, r.triangles, r.sah_cost
    );
    for b in &r.build {
        println!(
            "  build {:7} {:8} {:>2} thr  {:8.3} s",
            b.backend, b.flags, b.threads, b.seconds
        );
    }
    if let Some(t) = &r.build_target {
        println!(
            "  build ratio, 1 thread (embree time / native time): {:.2} (target >= {})",
            t.ratio,
            t.required.unwrap_or(1.0)
        );
    }
    for k in &r.kinds {
        if k.rays == 0 {
            println!(
                "  {:?}: 0 rays on this scene (nothing to bounce from, or no triangles): skipped",
                k.kind
            );
            continue;
        }
        println!("  {:?}: {} rays; native nodes/ray {:.1} (single {:.1}), tris/ray {:.1} (single {:.1}), mean active lanes {:.1}", k.kind, k.rays, k.packet_counters.nodes_per_ray, k.single_counters.nodes_per_ray, k.packet_counters.tris_per_ray, k.single_counters.tris_per_ray, k.packet_counters.mean_active_lanes);
        for row in &k.rows {
            let sort = if row.sort_seconds > 0.0 {
                format!(" (sort {:.3} s)", row.sort_seconds)
            } else {
                String::new()
            };
            println!(
                "    {:7} {:9} {:6} {:7} {:10} {:>2} thr {:8.2} Mrays/s{}",
                row.backend,
                row.path,
                row.order,
                row.flags,
                row.query,
                row.threads,
                row.mrays_per_s,
                sort
            );
        }
        if let Some(c) = k.embree_coherent_speedup {
            println!("    embree coherent / incoherent flag, packets: {c:.2}");
        }
        if let Some(t) = &k.target {
            let req = t
                .required
                .map_or("no target".into(), |r| format!("target >= {r}"));
            println!(
                "    ratio {} / {}: {:.2} ({req})",
                t.native, t.embree, t.ratio
            );
        }
    }
}

pub fn run(a: BenchArgs) -> Result<(), CliError> {
    let scenes = if a.scenes.is_empty() {
        vec![PathBuf::from("scenes/teapot.toml")]
    } else {
        a.scenes.clone()
    };
    if let Some(k) = a.kernel {
        let scene = super::load_scene(&scenes[0], &a.load)?;
        let native = NativeIntersector::new(&scene.triangles(), BuildQuality::default())
            .map_err(CliError::input)?;
        let rays = ray_set(&a, &scene, k)?;
        if rays.is_empty() {
            return Err(CliError::input(format!(
                "bench --kernel {k:?}: {} gives no rays of this kind (no triangles, or no hits to bounce from)",
                scenes[0].display()
            )));
        }
        let set = chunks(&rays, CHUNK);
        let end = Instant::now() + Duration::from_secs_f64(a.seconds);
        let mut traced = 0usize;
        let t0 = Instant::now();
        while Instant::now() < end {
            let occ = k.occlusion();
            match a.kernel_path {
                KernelPath::Single => {
                    trace_time(&native, &set, occ, TraceMode::Single, None, 1);
                }
                KernelPath::Packets => {
                    trace_time(&native, &set, occ, TraceMode::Packets, None, 1);
                }
                KernelPath::Wavefront => {
                    for c in &set {
                        wavefront(&native, c, occ);
                    }
                }
            }
            traced += rays.len();
        }
        eprintln!(
            "kernel {k:?}: {traced} rays in {:.2} s, {:.2} Mrays/s",
            t0.elapsed().as_secs_f64(),
            traced as f64 / t0.elapsed().as_secs_f64() / 1e6
        );
        return Ok(());
    }
    let mut reports = Vec::new();
    for s in &scenes {
        reports.push(bench_scene(&a, s)?);
    }
    if a.json {
        let j = serde_json::json!({
            "cpu": cpu_name(),
            "lanes": crate::math::lanes::LANES,
            "threads": a.threads,
            "image": [a.width, a.height],
            "scenes": reports,
        });
        println!("{j}");
    } else {
        println!(
            "packtrace bench — {}, {} SIMD lanes, rays traced on 1 thread{}",
            cpu_name(),
            crate::math::lanes::LANES,
            if a.threads > 1 {
                format!(" and {}", a.threads)
            } else {
                String::new()
            }
        );
        for r in &reports {
            print_table(r);
        }
    }
    Ok(())
}
