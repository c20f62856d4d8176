//! The benchmark harness behind `packtrace bench` and `benches/trace.rs`: the ray set of each
//! kind, timed [`jobs`] per backend × path × order × flags, every sample kept with its median
//! and spread, and the speed targets: native at its best over Embree at its best.
//!
//! "Embree at its best" is the fastest of rtcIntersect1, rtcIntersect8 and rtcIntersect16
//! (rtcOccluded1/8/16 for shadow rays) × coherent and incoherent query flag × robust and
//! default scene flags, in the given order and in our sorted order, on the same rays. Both
//! packet widths are timed: Embree runs a width its ISA has no kernels for without its packet
//! traversal (16-wide calls on an AVX2 machine ignored the coherent flag). Native at its
//! best is the fastest of its single-ray, packet and sorted-wavefront paths on the given
//! rays (the wavefront's sort timed) and of single rays and packets on the same sorted rays
//! Embree's sorted rows get (sorted outside the timing for both).

pub mod direct;
pub mod jobs;
pub mod plot;
pub mod report;

use crate::accel::backends::isa::{native_isa, EmbreeIsa};
use crate::accel::build::bvh::BuildQuality;
use crate::accel::{Coherence, Intersector, NativeIntersector, RayBatch, TraceMode};
use crate::rays::{make_rays, RayKind};
use crate::render::sort::sort_order;
use crate::scene::Scene;
use jobs::{Job, Pass};
pub use report::*;
use serde::Serialize;
use std::time::{Duration, Instant};

/// Rays in one benchmark set at most: the set is held four times over (the set, its sorted
/// copy and the queues of both), 128 bytes a ray, so 2^25 rays take about 4 GiB.
pub const MAX_SET: usize = 1 << 25;

/// The ray kinds `bench` measures by default, in table order.
pub const KINDS: [RayKind; 7] = [
    RayKind::Primary,
    RayKind::Shadow,
    RayKind::Reflection,
    RayKind::Refraction,
    RayKind::Secondary,
    RayKind::Random,
    RayKind::RandomHit,
];

/// What to measure.
#[derive(Clone, Debug)]
pub struct Config {
    pub native: bool,
    pub embree: bool,
    /// Thread counts to measure; 1 is always measured first.
    pub threads: Vec<usize>,
    pub kinds: Vec<RayKind>,
    /// Image size of the camera-based sets.
    pub size: (u32, u32),
    /// Rays of the random sets.
    pub random: usize,
    /// Untimed rounds before the samples.
    pub warmup: u32,
    /// Timed rounds: one sample per configuration each.
    pub reps: u32,
    /// Ray files to measure beside (or instead of) the kinds, as `bench --rays` gives them.
    pub files: Vec<RaySet>,
    /// The highest ISA Embree's devices may use (`bench --embree-isa`; None: the CPU's best).
    pub embree_isa: Option<EmbreeIsa>,
}

/// A ray set from outside the harness (`bench --rays FILE`): measured exactly as a kind is,
/// with no target of its own.
#[derive(Clone, Debug)]
pub struct RaySet {
    /// How the report names it: the file's path.
    pub name: String,
    pub rays: RayBatch,
    /// Time any-hit (occlusion) instead of the nearest hit.
    pub occluded: bool,
}

/// Errors of the harness: bad input (a set too large, a scene that cannot be built) or a
/// backend that fails at run time.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("{0}")]
    Input(String),
    #[error("{0}")]
    Runtime(String),
}

/// The speed target of a kind (README, "Performance"): native's best path over Embree at
/// its best must reach this ratio. Uniform random rays, which mostly miss, have none.
pub fn required(kind: RayKind) -> Option<f64> {
    match kind {
        RayKind::Primary | RayKind::Reflection | RayKind::Refraction => Some(1.0),
        RayKind::Shadow => Some(1.2),
        RayKind::Secondary => Some(0.9),
        RayKind::RandomHit => Some(0.8),
        RayKind::Random | RayKind::Edges => None,
    }
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
}

/// `warmup` untimed calls, then `reps` samples of `f`, seconds.
fn samples(warmup: u32, reps: u32, mut f: impl FnMut() -> Duration) -> Vec<f64> {
    for _ in 0..warmup {
        f();
    }
    (0..reps.max(1)).map(|_| f().as_secs_f64()).collect()
}

/// The rays of one kind, the same set for the table, a `--kernel` loop and the criterion
/// benches.
pub fn ray_set(scene: &Scene, kind: RayKind, cfg: &Config) -> Result<RayBatch, BenchError> {
    let pixels = cfg.size.0 as usize * cfg.size.1 as usize;
    if pixels > MAX_SET {
        return Err(BenchError::Input(format!(
            "bench: --width {} --height {} is {pixels} camera rays, more than the {MAX_SET} a benchmark set may hold (about 4 GiB)",
            cfg.size.0, cfg.size.1
        )));
    }
    make_rays(scene, kind, cfg.random, 1, cfg.size, 1).map_err(|e| BenchError::Input(e.to_string()))
}

/// Measures one kind on `scene` ([`bench_set`] on its [`ray_set`]).
pub fn bench_kind(
    scene: &Scene,
    cfg: &Config,
    native: &NativeIntersector,
    embree: &[(&'static str, &'static str, Box<dyn Intersector>)],
    kind: RayKind,
) -> Result<KindReport, BenchError> {
    let rays = ray_set(scene, kind, cfg)?;
    let set = RaySet {
        name: kind.name().to_string(),
        rays,
        occluded: kind.occlusion(),
    };
    let mut r = bench_set(cfg, native, embree, &set);
    if let Some(t) = &mut r.target {
        t.required = required(kind);
    }
    Ok(r)
}

/// Measures one ray set: every job of every backend, interleaved round by round so that a
/// noisy spell on the shared machine hits them alike; the target's `required` is left
/// `None` (a kind sets its own).
pub fn bench_set(
    cfg: &Config,
    native: &NativeIntersector,
    embree: &[(&'static str, &'static str, Box<dyn Intersector>)],
    set: &RaySet,
) -> KindReport {
    let (rays, occ) = (&set.rays, set.occluded);
    let mut report = KindReport {
        kind: set.name.clone(),
        file: None,
        query: if occ { "occluded" } else { "nearest" },
        rays: rays.len(),
        rows: Vec::new(),
        packet_counters: PerRay::default(),
        single_counters: PerRay::default(),
        target: None,
        embree_coherent_speedup: None,
    };
    if rays.is_empty() {
        return report; // nothing to time: an empty scene, or no hits to bounce from
    }
    let given = jobs::queues(rays);
    let sorted = jobs::queues(&rays.permuted(&sort_order(rays)));
    let mut all: Vec<Job> = Vec::new();
    for &t in &cfg.threads {
        if cfg.native {
            all.extend(jobs::native_jobs(native, &given, &sorted, occ, t));
        }
        all.extend(jobs::embree_jobs(embree, &given, &sorted, occ, t));
    }
    let pools: Vec<(usize, rayon::ThreadPool)> = cfg
        .threads
        .iter()
        .filter(|&&t| t > 1)
        .map(|&t| (t, pool(t)))
        .collect();
    let pool_of = |t: usize| pools.iter().find(|(n, _)| *n == t).map(|(_, p)| p);
    for _ in 0..cfg.warmup {
        for j in &all {
            j.run(pool_of(j.spec.threads));
        }
    }
    let mut passes: Vec<Vec<Pass>> = vec![Vec::new(); all.len()];
    for _ in 0..cfg.reps.max(1) {
        for (j, job) in all.iter().enumerate() {
            passes[j].push(job.run(pool_of(job.spec.threads)));
        }
    }
    let n = rays.len() as f64;
    report.rows = all
        .iter()
        .zip(&passes)
        .map(|(job, p)| {
            let rates: Vec<f64> = p.iter().map(|x| n / x.trace.as_secs_f64() / 1e6).collect();
            let secs: Vec<f64> = p.iter().map(|x| x.trace.as_secs_f64()).collect();
            let sort: Vec<f64> = p.iter().map(|x| x.sort.as_secs_f64()).collect();
            let spread = Spread::of(&rates);
            Row {
                backend: job.spec.backend,
                path: job.spec.path_name,
                order: job.spec.order,
                flags: job.spec.flags,
                query: job.spec.query,
                threads: job.spec.threads,
                mrays_per_s: spread.median,
                spread,
                samples: rates,
                seconds: Spread::of(&secs).median,
                sort_seconds: Spread::of(&sort).median,
            }
        })
        .collect();
    let coh = Coherence::detect(rays);
    report.packet_counters = PerRay::of(
        native.count(rays, None, TraceMode::Packets, coh, occ),
        rays.len(),
    );
    report.single_counters = PerRay::of(
        native.count(rays, None, TraceMode::Single, coh, occ),
        rays.len(),
    );
    report.target = target_for(&report.rows);
    report.embree_coherent_speedup = coherent_speedup(&report.rows);
    report
}

/// Embree's traced scenes: (scene flags, packet path name, intersector).
pub type Named = Vec<(&'static str, &'static str, Box<dyn Intersector>)>;

/// Builds the Embree scenes to trace (robust and default flags) and times their builds into
/// `build`; the embree build target compares the robust HIGH build with native's.
#[cfg(feature = "embree")]
fn embree_scenes(
    tris: &[[glam::Vec3; 3]],
    cfg: &Config,
    build: &mut Vec<BuildRow>,
    isa: &mut Isa,
) -> Result<Named, BenchError> {
    use crate::accel::backends::embree::{EmbreeAt, EmbreeIntersector, SceneFlags};
    use crate::accel::backends::isa::DeviceConfig;
    let device = |threads| DeviceConfig {
        threads,
        max_isa: cfg.embree_isa,
    };
    let all_flags = [
        ("robust", SceneFlags::Robust),
        ("default", SceneFlags::Default),
    ];
    // Every build is timed before the traced scenes exist: a live device's threads would
    // join the build of a later "threads=1" device.
    for (name, flags) in all_flags {
        for &t in &cfg.threads {
            let s = samples(cfg.warmup, cfg.reps, || {
                // Scene build and commit only (device creation is outside Embree's timing).
                let e = EmbreeIntersector::with_config(tris, flags, &device(Some(t)));
                e.map_or(Duration::MAX, |e| e.build_time)
            });
            build.push(BuildRow {
                backend: "embree",
                flags: name,
                threads: t,
                seconds: Spread::of(&s).median,
                samples: s,
                phases: None,
            });
        }
    }
    let mut out: Named = Vec::new();
    for (name, flags) in all_flags {
        // The traced scenes' devices keep Embree's default thread setting: with
        // "threads=1" devices alive, the TBB worker that a 2-thread build started spun in
        // sched_yield for the rest of the run, a whole core taken from every later
        // measurement of both backends (rtcIntersect* runs on the caller's thread anyway).
        let e = EmbreeIntersector::with_config(tris, flags, &device(None))
            .map_err(BenchError::Runtime)?;
        isa.embree_native_packets = Some(e.native_packets());
        out.extend(EmbreeAt::each_width(e).map(|(path, acc)| (name, path, acc)));
    }
    Ok(out)
}

#[cfg(not(feature = "embree"))]
fn embree_scenes(
    _: &[[glam::Vec3; 3]],
    _: &Config,
    _: &mut Vec<BuildRow>,
    _: &mut Isa,
) -> Result<Named, BenchError> {
    Err(BenchError::Input(
        "bench: this build has no Embree backend (build with --features embree, or pass --backend native)".into(),
    ))
}

/// Measures the builds and every kind of `cfg` on one scene; `progress` hears the kind
/// being measured.
pub fn bench_scene(
    name: &str,
    scene: &Scene,
    cfg: &Config,
    progress: &mut dyn FnMut(&str),
) -> Result<SceneReport, BenchError> {
    let tris = scene.triangles();
    let mut build = Vec::new();
    // The whole native structure is timed: the BVH2 with its blocks and the 8-wide tree.
    for &t in &cfg.threads {
        let workers = pool(t);
        let mut phases = Vec::new();
        let s = samples(cfg.warmup, cfg.reps, || {
            let t0 = Instant::now();
            let b = workers.install(|| NativeIntersector::new(&tris, BuildQuality::default()));
            let d = t0.elapsed();
            phases.push(b.as_ref().map(|b| b.bvh.phases).unwrap_or_default());
            drop(b);
            d
        });
        // The timed calls are the last ones, after the warm-up.
        let timed = &phases[phases.len() - s.len()..];
        let median = Spread::of(&s).median;
        let nearest =
            (0..s.len()).min_by(|&i, &j| (s[i] - median).abs().total_cmp(&(s[j] - median).abs()));
        build.push(BuildRow {
            backend: "native",
            flags: "-",
            threads: t,
            seconds: median,
            samples: s,
            phases: nearest.map(|i| timed[i]),
        });
    }
    let native = NativeIntersector::new(&tris, BuildQuality::default())
        .map_err(|e| BenchError::Input(e.to_string()))?;
    let sah_cost = native.bvh.sah_cost();
    let (native_isa, native_lanes) = native_isa();
    let mut isa = Isa {
        native: native_isa,
        native_lanes,
        embree_max_isa: cfg.embree_isa.map(EmbreeIsa::name),
        embree_native_packets: None,
    };
    let embree = if cfg.embree {
        embree_scenes(&tris, cfg, &mut build, &mut isa)?
    } else {
        Vec::new()
    };
    let build_target = build_target(&build, tris.len());
    let mut kinds = Vec::new();
    for &k in &cfg.kinds {
        progress(k.name());
        kinds.push(bench_kind(scene, cfg, &native, &embree, k)?);
    }
    for f in &cfg.files {
        progress(&f.name);
        let mut r = bench_set(cfg, &native, &embree, f);
        r.file = Some(f.name.clone());
        kinds.push(r);
    }
    Ok(SceneReport {
        scene: name.to_string(),
        triangles: tris.len(),
        build,
        sah_cost,
        build_target,
        isa,
        kinds,
    })
}

/// Embree robust HIGH over native, one thread, medians (the build target).
fn build_target(build: &[BuildRow], triangles: usize) -> Option<Target> {
    let one = |b: &str, f: &str| {
        build
            .iter()
            .find(|r| r.backend == b && r.flags == f && r.threads == 1)
            .map(|r| r.seconds)
    };
    let (n, e) = (one("native", "-")?, one("embree", "robust")?);
    (triangles > 0).then(|| Target {
        native: "native build".into(),
        embree: "embree robust HIGH build".into(),
        ratio: e / n,
        required: Some(1.0),
    })
}

/// What a `--kernel` loop traced.
#[derive(Debug, Serialize)]
pub struct KernelReport {
    pub kind: RayKind,
    pub backend: &'static str,
    pub path: &'static str,
    pub threads: usize,
    pub set_rays: usize,
    pub rays_traced: usize,
    pub seconds: f64,
    pub mrays_per_s: f64,
}

/// Loops whole passes of `path` over `rays` on `acc` for at least `seconds` (a profiler's
/// target): the same set and the same job as the table's row.
pub fn kernel_loop(
    acc: &dyn Intersector,
    kind: RayKind,
    rays: &RayBatch,
    path: jobs::Path,
    threads: usize,
    seconds: f64,
) -> KernelReport {
    let queues = jobs::queues(rays);
    let job = Job {
        spec: jobs::JobSpec {
            backend: acc.name(),
            path,
            path_name: path.name(),
            order: "given",
            flags: "-",
            query: "auto",
            threads,
        },
        acc,
        queues: &queues,
        occlusion: kind.occlusion(),
        coherence: None,
    };
    let pool = (threads > 1).then(|| pool(threads));
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    let t0 = Instant::now();
    let mut traced = 0;
    while Instant::now() < end {
        job.run(pool.as_ref());
        traced += rays.len();
    }
    let secs = t0.elapsed().as_secs_f64();
    KernelReport {
        kind,
        backend: acc.name(),
        path: path.name(),
        threads,
        set_rays: rays.len(),
        rays_traced: traced,
        seconds: secs,
        mrays_per_s: traced as f64 / secs / 1e6,
    }
}

/// The CPU model, from /proc/cpuinfo.
pub fn cpu_name() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

#[cfg(test)]
#[path = "tests.rs"]
mod tests;
