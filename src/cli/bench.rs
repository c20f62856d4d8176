//! `packtrace bench`: the arguments, the table, and the JSON/CSV/Markdown reports of the
//! harness in [`crate::bench`].

use super::{Backend, CliError, LoadArgs, RayKind};
use crate::accel::backends::isa::EmbreeIsa;
use crate::bench::jobs::Path as JobPath;
use crate::bench::{self, BenchError, Config, KindReport, SceneReport, MAX_SET};
use clap::{Args, ValueEnum};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Scenes (.toml) or meshes (.obj); default: the object-only teapot shipped inside the
    /// binary (scenes/teapot_alone.toml: no floor, so every ray set is the teapot's own),
    /// so `packtrace bench` runs from any folder.
    pub scenes: Vec<PathBuf>,
    /// Backends to measure, comma-separated (default: every backend this build has).
    #[arg(long, value_delimiter = ',')]
    pub backend: Vec<Backend>,
    /// Also measure with this many threads (1: single-threaded only; 0: all cores).
    #[arg(long, default_value_t = 1, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(0..=1024))]
    pub threads: usize,
    /// Ray kinds to measure, comma-separated (default: all but edges; none when --rays is
    /// given).
    #[arg(long, value_delimiter = ',')]
    pub kinds: Vec<RayKind>,
    /// Also measure these ray files (RAYS.npy; repeatable, or a comma list), each exactly
    /// as a kind: every backend, path, order and flag, the same warm-up, reps, table, JSON
    /// and CSV. With --rays and no --kinds, only the files are measured.
    #[arg(long, value_name = "RAYS.npy", value_delimiter = ',')]
    pub rays: Vec<PathBuf>,
    /// Time the --rays files as any-hit queries (occlusion: rtcOccluded1/8/16 against
    /// native's occlusion paths) instead of nearest hits.
    #[arg(long)]
    pub occluded: bool,
    /// Image width of the camera-based ray sets (width × height is at most 2^25 rays).
    #[arg(long, default_value_t = 1920, value_parser = clap::value_parser!(u32).range(1..=16384))]
    pub width: u32,
    /// Image height of the camera-based ray sets.
    #[arg(long, default_value_t = 1080, value_parser = clap::value_parser!(u32).range(1..=16384))]
    pub height: u32,
    /// Rays of the random and random-hit sets (at most 2^25).
    #[arg(long, default_value_t = 1_000_000, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=MAX_SET as u64))]
    pub random: usize,
    /// Untimed rounds over every configuration before the samples.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(0..=100))]
    pub warmup: u32,
    /// Timed rounds: each configuration gets one sample per round, rounds interleave the
    /// backends; the table shows the median and the min-max spread.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub reps: u32,
    /// The highest ISA Embree may use (its device config's `max_isa`): with an x86-64-v3
    /// build of packtrace, `--embree-isa avx2` measures the AVX2 table on an AVX-512
    /// machine. The table and the JSON say which ISA and lane width each backend ran, and
    /// the packet widths Embree then has kernels for (default: the CPU's best).
    #[arg(long, value_name = "ISA", value_parser = embree_isa)]
    pub embree_isa: Option<EmbreeIsa>,
    /// Loop one kernel of this kind for `--seconds`, for a profiler (first backend given).
    #[arg(long)]
    pub kernel: Option<RayKind>,
    /// Path of the `--kernel` loop: single rays, packets, or sorted wavefront.
    #[arg(long, value_enum, default_value_t = KernelPath::Packets)]
    pub kernel_path: KernelPath,
    /// Seconds the `--kernel` loop runs (more than 0, at most 86400).
    #[arg(long, default_value_t = 10.0, value_parser = seconds)]
    pub seconds: f64,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Also write every row as CSV to this file (as hyperfine's --export-csv).
    #[arg(long, value_name = "FILE")]
    pub export_csv: Option<PathBuf>,
    /// Also write the table as Markdown to this file.
    #[arg(long, value_name = "FILE")]
    pub export_markdown: Option<PathBuf>,
    /// Also write a grouped bar chart as SVG to this file: Mrays/s per scene and kind, one
    /// bar per backend at its best, the min-max spread as error bars, the ratio on top.
    #[arg(long, value_name = "FILE.svg")]
    pub plot: Option<PathBuf>,
    /// No progress line.
    #[arg(short, long)]
    pub quiet: bool,
    #[command(flatten)]
    pub load: LoadArgs,
}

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

/// `--embree-isa`: one of Embree's ISA names.
fn embree_isa(s: &str) -> Result<EmbreeIsa, String> {
    s.parse()
}

/// The path a `--kernel` loop runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum KernelPath {
    Single,
    Packets,
    /// Sort each 16 k-ray queue, then trace packets in that order.
    Wavefront,
}

impl From<KernelPath> for JobPath {
    fn from(p: KernelPath) -> JobPath {
        match p {
            KernelPath::Single => JobPath::Single,
            KernelPath::Packets => JobPath::Packets,
            KernelPath::Wavefront => JobPath::Wavefront,
        }
    }
}

impl From<BenchError> for CliError {
    fn from(e: BenchError) -> CliError {
        match e {
            BenchError::Input(m) => CliError::input(m),
            BenchError::Runtime(m) => CliError::runtime(m),
        }
    }
}

/// The shipped object-only teapot scene, inside the binary: the default when no scene is
/// given.
const TEAPOT_TOML: &str = include_str!("../../scenes/teapot_alone.toml");
const TEAPOT_BPT: &str = include_str!("../../scenes/teapot.bpt");

/// Loads a scene given on the command line, or the built-in teapot (written to a private
/// temporary folder for the loader, which resolves `file = "teapot.bpt"` beside it).
fn load(path: Option<&Path>, load: &LoadArgs) -> Result<(String, crate::scene::Scene), CliError> {
    if let Some(p) = path {
        return Ok((p.display().to_string(), super::load_scene(p, load)?));
    }
    let dir = std::env::temp_dir().join(format!("packtrace-teapot-{}", std::process::id()));
    let write = || -> std::io::Result<()> {
        std::fs::create_dir_all(&dir)?;
        std::fs::write(dir.join("teapot.toml"), TEAPOT_TOML)?;
        std::fs::write(dir.join("teapot.bpt"), TEAPOT_BPT)
    };
    let scene = write()
        .map_err(|e| {
            CliError::runtime(format!(
                "{}: cannot unpack the built-in teapot: {e}",
                dir.display()
            ))
        })
        .and_then(|()| super::load_scene(&dir.join("teapot.toml"), load));
    let _ = std::fs::remove_dir_all(&dir);
    Ok(("teapot alone (built in)".to_string(), scene?))
}

/// `bench --direct`: the direct backend against the tessellation (`--steps` or the
/// scene's own) on each scene, one thread ([`bench::direct`]).
fn run_direct(a: &BenchArgs, cfg: &Config) -> Result<(), CliError> {
    let paths: Vec<Option<&Path>> = if a.scenes.is_empty() {
        vec![None]
    } else {
        a.scenes.iter().map(|p| Some(p.as_path())).collect()
    };
    let tess_args = LoadArgs {
        direct: false,
        ..a.load.clone()
    };
    let mut out = Vec::new();
    for p in paths {
        let (name, tess) = load(p, &tess_args)?;
        let (_, direct) = load(p, &a.load)?;
        if direct.direct.is_empty() {
            return Err(CliError::input(format!(
                "{name}: bench --direct needs Bézier objects, and this scene has none"
            )));
        }
        let b = bench::direct::bench_direct(&tess, &direct, cfg).map_err(CliError::input)?;
        out.push((name, b));
    }
    if a.json {
        let scenes: Vec<_> = out
            .iter()
            .map(|(n, b)| serde_json::json!({ "scene": n, "direct": b }))
            .collect();
        println!(
            "{}",
            serde_json::json!({ "version": version(), "cpu": bench::cpu_name(),
                "lanes": crate::math::lanes::LANES, "reps": cfg.reps, "scenes": scenes })
        );
    } else {
        println!(
            "packtrace bench --direct {} — {}, median of {} samples",
            env!("CARGO_PKG_VERSION"),
            bench::cpu_name(),
            cfg.reps
        );
        for (n, b) in &out {
            println!("{n}:");
            print!("{}", bench::direct::table(b));
        }
    }
    Ok(())
}

/// The backends this build has.
fn default_backends() -> Vec<Backend> {
    if cfg!(feature = "embree") {
        vec![Backend::Native, Backend::Embree]
    } else {
        vec![Backend::Native]
    }
}

/// The `--rays` files, read whole, each at most [`MAX_SET`] rays.
fn ray_files(a: &BenchArgs) -> Result<Vec<bench::RaySet>, CliError> {
    a.rays
        .iter()
        .map(|p| {
            let rays = crate::read_rays(p)?;
            if rays.len() > MAX_SET {
                return Err(CliError::input(format!(
                    "{}: {} rays, more than the {MAX_SET} a benchmark set may hold (about 4 GiB): cut the file",
                    p.display(),
                    rays.len()
                )));
            }
            Ok(bench::RaySet {
                name: p.display().to_string(),
                rays,
                occluded: a.occluded,
            })
        })
        .collect()
}

fn config(a: &BenchArgs) -> Config {
    let backends = if a.backend.is_empty() {
        default_backends()
    } else {
        a.backend.clone()
    };
    let mut threads = vec![1];
    let extra = if a.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        a.threads
    };
    if extra > 1 {
        threads.push(extra);
    }
    Config {
        native: backends.contains(&Backend::Native),
        embree: backends.contains(&Backend::Embree),
        threads,
        kinds: match (a.kinds.is_empty(), a.rays.is_empty()) {
            (true, true) => bench::KINDS.to_vec(),
            (true, false) => Vec::new(),
            _ => a.kinds.clone(),
        },
        size: (a.width, a.height),
        random: a.random,
        warmup: a.warmup,
        reps: a.reps,
        files: Vec::new(),
        embree_isa: a.embree_isa,
    }
}

fn print_kind(k: &KindReport) {
    if k.rays == 0 {
        println!(
            "  {}: 0 rays on this scene (nothing to bounce from, or no triangles): skipped",
            k.kind
        );
        return;
    }
    let (p, s) = (&k.packet_counters, &k.single_counters);
    println!(
        "  {}: {} rays; native nodes/ray {:.1} (single {:.1}), tris/ray {:.1} (single {:.1}), mean active lanes {:.1}",
        k.kind, k.rays, p.nodes_per_ray, s.nodes_per_ray, p.tris_per_ray, s.tris_per_ray, p.mean_active_lanes
    );
    for row in &k.rows {
        let sort = if row.sort_seconds > 0.0 {
            format!(" (sort {:.3} s)", row.sort_seconds)
        } else {
            String::new()
        };
        println!(
            "    {:7} {:9} {:6} {:7} {:10} {:>2} thr {:8.2} Mrays/s [{:.2}-{:.2}]{}",
            row.backend,
            row.path,
            row.order,
            row.flags,
            row.query,
            row.threads,
            row.mrays_per_s,
            row.spread.min,
            row.spread.max,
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

fn print_table(r: &SceneReport) {
    println!(
        "\n{} — {} triangles, SAH cost {:.1}; {}",
        r.scene,
        r.triangles,
        r.sah_cost,
        r.isa.line()
    );
    for b in &r.build {
        let (lo, hi) = b
            .samples
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(l, h), &x| (l.min(x), h.max(x)));
        println!(
            "  build {:7} {:8} {:>2} thr  {:8.3} s [{lo:.3}-{hi:.3}]",
            b.backend, b.flags, b.threads, b.seconds
        );
        if let Some(p) = &b.phases {
            println!("    {} (the median sample)", p.line());
        }
    }
    if let Some(t) = &r.build_target {
        println!(
            "  build ratio, 1 thread (embree robust time / native time): {:.2} (target >= {})",
            t.ratio,
            t.required.unwrap_or(1.0)
        );
    }
    for k in &r.kinds {
        print_kind(k);
    }
}

/// Every row as CSV, one line per configuration: scene, kind, rays, the configuration,
/// median/min/max Mrays/s.
fn csv(reports: &[SceneReport]) -> String {
    let mut out = String::from(
        "scene,triangles,kind,rays,backend,path,order,flags,query,threads,median_mrays_per_s,min_mrays_per_s,max_mrays_per_s,samples\n",
    );
    for r in reports {
        for k in &r.kinds {
            for row in &k.rows {
                let samples: Vec<String> = row.samples.iter().map(|x| format!("{x:.4}")).collect();
                out += &format!(
                    "\"{}\",{},\"{}\",{},{},{},{},{},{},{},{:.4},{:.4},{:.4},{}\n",
                    r.scene.replace('"', "\"\""),
                    r.triangles,
                    k.kind.replace('"', "\"\""),
                    k.rays,
                    row.backend,
                    row.path,
                    row.order,
                    row.flags,
                    row.query,
                    row.threads,
                    row.mrays_per_s,
                    row.spread.min,
                    row.spread.max,
                    samples.join(" ")
                );
            }
        }
    }
    out
}

/// The table as Markdown: one section per scene, one row per configuration.
fn markdown(reports: &[SceneReport]) -> String {
    let mut out = String::new();
    for r in reports {
        out += &format!(
            "## {} ({} triangles)\n\n{}\n\n",
            r.scene,
            r.triangles,
            r.isa.line()
        );
        out += "| kind | backend | path | order | flags | query | threads | Mrays/s (median) | min | max |\n";
        out += "|---|---|---|---|---|---|---|---:|---:|---:|\n";
        for k in &r.kinds {
            for row in &k.rows {
                out += &format!(
                    "| {} | {} | {} | {} | {} | {} | {} | {:.2} | {:.2} | {:.2} |\n",
                    k.kind,
                    row.backend,
                    row.path,
                    row.order,
                    row.flags,
                    row.query,
                    row.threads,
                    row.mrays_per_s,
                    row.spread.min,
                    row.spread.max
                );
            }
            if let Some(t) = &k.target {
                out += &format!(
                    "\n{}: {} / {} = **{:.2}**{}\n\n",
                    k.kind,
                    t.native,
                    t.embree,
                    t.ratio,
                    t.required
                        .map_or(String::new(), |q| format!(" (target ≥ {q})"))
                );
            }
        }
    }
    out
}

/// The build's version and, when built from a git checkout, its commit.
fn version() -> serde_json::Value {
    serde_json::json!({
        "package": env!("CARGO_PKG_VERSION"),
        "git_commit": option_env!("PACKTRACE_GIT_COMMIT"),
    })
}

fn run_kernel(a: &BenchArgs, kind: RayKind, cfg: &Config) -> Result<(), CliError> {
    let (name, scene) = load(a.scenes.first().map(|p| p.as_path()), &a.load)?;
    let tris = scene.triangles();
    let backend = a.backend.first().copied().unwrap_or(Backend::Native);
    let acc = crate::Tracer::new(&tris, backend)?;
    let rays = bench::ray_set(&scene, kind, cfg)?;
    if rays.is_empty() {
        return Err(CliError::input(format!(
            "bench --kernel {}: {name} gives no rays of this kind (no triangles, or no hits to bounce from)",
            kind.name()
        )));
    }
    let threads = *cfg.threads.last().unwrap_or(&1);
    let k = bench::kernel_loop(
        acc.intersector(),
        kind,
        &rays,
        a.kernel_path.into(),
        threads,
        a.seconds,
    );
    if a.json {
        println!(
            "{}",
            serde_json::json!({ "scene": name, "kernel": k, "version": version() })
        );
    } else {
        eprintln!(
            "kernel {}: {} rays in {:.2} s, {:.2} Mrays/s ({} {}, {} thr)",
            kind.name(),
            k.rays_traced,
            k.seconds,
            k.mrays_per_s,
            k.backend,
            k.path,
            k.threads
        );
    }
    Ok(())
}

pub fn run(a: BenchArgs) -> Result<(), CliError> {
    let mut cfg = config(&a);
    if a.occluded && a.rays.is_empty() {
        return Err(CliError::input(
            "bench --occluded times the --rays files as any-hit queries: give --rays FILE (the built-in shadow kind is timed as occlusion already)",
        ));
    }
    if a.backend.contains(&Backend::Exact) {
        return Err(CliError::input(
            "bench measures the native and Embree backends; the exact referee is a reference, not a contender: trace --exact runs it",
        ));
    }
    if cfg.embree && !cfg!(feature = "embree") {
        return Err(CliError::input("bench: this build has no Embree backend (build with --features embree, or pass --backend native)"));
    }
    if let Some(k) = a.kernel {
        if a.embree_isa.is_some() {
            return Err(CliError::input(
                "bench --embree-isa holds the table's Embree devices to an ISA; the --kernel loop runs Embree at the CPU's best: drop one of the two",
            ));
        }
        return run_kernel(&a, k, &cfg);
    }
    cfg.files = ray_files(&a)?;
    if a.load.direct {
        return run_direct(&a, &cfg);
    }
    let progress_on = !a.quiet && !a.json && std::io::stderr().is_terminal();
    let paths: Vec<Option<&Path>> = if a.scenes.is_empty() {
        vec![None]
    } else {
        a.scenes.iter().map(|p| Some(p.as_path())).collect()
    };
    let mut reports = Vec::new();
    for p in paths {
        let (name, scene) = load(p, &a.load)?;
        let mut progress = |k: &str| {
            if progress_on {
                eprint!("\r{name}: measuring {k}...{:20}", "");
            }
        };
        reports.push(bench::bench_scene(&name, &scene, &cfg, &mut progress)?);
        if progress_on {
            eprint!("\r{:80}\r", "");
        }
    }
    if let Some(f) = &a.export_csv {
        super::write_atomic(f, csv(&reports).as_bytes())?;
    }
    if let Some(f) = &a.export_markdown {
        super::write_atomic(f, markdown(&reports).as_bytes())?;
    }
    if let Some(f) = &a.plot {
        let title = format!(
            "packtrace bench {}: {}, {} lanes, median of {}",
            env!("CARGO_PKG_VERSION"),
            bench::cpu_name(),
            crate::math::lanes::LANES,
            cfg.reps
        );
        let svg = bench::plot::svg(&reports, &title).map_err(CliError::runtime)?;
        super::write_atomic(f, svg.as_bytes())?;
    }
    if a.json {
        let j = serde_json::json!({
            "version": version(),
            "cpu": bench::cpu_name(),
            "lanes": crate::math::lanes::LANES,
            "threads": cfg.threads,
            "image": [a.width, a.height],
            "warmup": cfg.warmup,
            "reps": cfg.reps,
            "scenes": reports,
        });
        println!("{j}");
    } else {
        println!(
            "packtrace bench {} — {}, {} SIMD lanes, threads {:?}, median of {} samples (after {} warm-up rounds) [min-max]",
            env!("CARGO_PKG_VERSION"),
            bench::cpu_name(),
            crate::math::lanes::LANES,
            cfg.threads,
            cfg.reps,
            cfg.warmup
        );
        for r in &reports {
            print_table(r);
        }
    }
    Ok(())
}
