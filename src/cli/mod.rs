//! Command line: `render`, `export`, `trace`, `rays`, `check`, `bench`.
//!
//! Exit statuses: 0 success; 1 a runtime failure (cannot write the output, `check` below its
//! thresholds); 2 bad input (command line, scene, mesh, ray file).

pub mod bench;
pub mod check;
pub mod check_direct;
pub mod trace;

pub use trace::{read_rays_file, TraceArgs};

use crate::accel::{RayBatch, TraceMode};
use crate::driver::TraceStats;
use crate::io::npy;
pub use crate::rays::RayKind;
use crate::render::RenderOptions;
use crate::scene::{self, Limits, Scene};
pub use crate::{Backend, Order};
use clap::builder::PossibleValue;
use clap::{Args, Parser, Subcommand, ValueEnum};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// An error that ends the command, with its exit status.
#[derive(Debug)]
pub struct CliError {
    pub code: u8,
    pub msg: String,
}

impl CliError {
    /// Bad input: exit 2.
    pub fn input(msg: impl std::fmt::Display) -> Self {
        Self {
            code: 2,
            msg: msg.to_string(),
        }
    }
    /// Runtime failure: exit 1.
    pub fn runtime(msg: impl std::fmt::Display) -> Self {
        Self {
            code: 1,
            msg: msg.to_string(),
        }
    }
}

impl From<crate::Error> for CliError {
    fn from(e: crate::Error) -> CliError {
        if e.is_input() {
            CliError::input(e)
        } else {
            CliError::runtime(e)
        }
    }
}

type Result<T> = std::result::Result<T, CliError>;

#[derive(Parser, Debug)]
#[command(
    name = "packtrace",
    version,
    about = "A data-oriented Whitted ray tracer for Bézier-patch scenes, cross-checked against Embree 4",
    long_about = "A data-oriented Whitted ray tracer for bicubic Bézier-patch scenes (the Utah teapot and friends): Phong shading, shadows, reflection, refraction with total internal reflection, solid textures. Triangles in SoA layout under an obvhs BVH, traced as SIMD packets; secondary rays as sorted wavefronts. With the `embree` feature every hit can be cross-checked against Intel Embree 4.\n\nExit status: 0 success, 1 runtime failure (output not writable, check below thresholds), 2 bad input."
)]
pub struct Cli {
    #[command(subcommand)]
    pub cmd: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Render a scene to PNG (sRGB) or EXR (linear, when the name ends in .exr).
    Render(RenderArgs),
    /// Write the exact triangles that render and trace use as OBJ (prim id = f-line order).
    Export(ExportArgs),
    /// Trace a NumPy ray file and write the hits as a NumPy file.
    Trace(TraceArgs),
    /// Write a ray set in the RAYS .npy format.
    Rays(RaysArgs),
    /// Trace with both backends (native and Embree) and report their agreement.
    Check(check::CheckArgs),
    /// Measure tracing speed per ray kind and backend.
    Bench(bench::BenchArgs),
}

/// The backends on the command line: the library's [`Backend`].
impl ValueEnum for Backend {
    fn value_variants<'a>() -> &'a [Self] {
        &[Backend::Native, Backend::Embree, Backend::Exact]
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(match self {
            Backend::Native => PossibleValue::new("native").help("our BVH and SIMD kernels"),
            Backend::Embree => {
                PossibleValue::new("embree").help("Intel Embree 4 (a build with --features embree)")
            }
            Backend::Exact => PossibleValue::new("exact").help(
                "the exact referee: exact answers, t correctly rounded; slow, for small meshes and ray sets",
            ),
        })
    }
}

/// The trace orders on the command line: the library's [`Order`].
impl ValueEnum for Order {
    fn value_variants<'a>() -> &'a [Self] {
        &[Order::Given, Order::Sorted]
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(match self {
            Order::Given => PossibleValue::new("given").help("trace in file order"),
            Order::Sorted => PossibleValue::new("sorted").help(
                "the wavefront's order, in queues of 64 k rays: sorted by its key unless a queue's rays already come in runs of one key (then as given); hits come back in file order",
            ),
        })
    }
}

/// Options shared by every command that loads a scene.
#[derive(Args, Debug, Clone)]
pub struct LoadArgs {
    /// Refuse scenes that tessellate to more triangles than this (a memory budget).
    #[arg(long, default_value_t = Limits::default().max_triangles, value_name = "N")]
    pub max_triangles: u64,
    /// Tessellate every Bézier object on a uniform N×N grid per patch, whatever the scene
    /// says (e.g. the teapot: 11 → 7.7 k, 45 → 130 k, 64 → 262 k, 125 → 1 M triangles).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=1024))]
    pub steps: Option<u32>,
    /// Trace every Bézier object's patches themselves instead of a tessellation (as
    /// `direct = true` on each): exact silhouettes. A hit's prim is then its patch's index
    /// (the objects' patches in file order; other objects' triangles after them) and its
    /// (u, v) the patch parameters (README, "Direct patches").
    #[arg(long)]
    pub direct: bool,
}

impl LoadArgs {
    pub fn limits(&self) -> Limits {
        Limits {
            max_triangles: self.max_triangles,
            steps_override: self.steps,
            refine_all: false,
            direct_all: self.direct,
            queries_only: false,
        }
    }
}

#[derive(Args, Debug)]
pub struct RenderArgs {
    /// Scene file (.toml).
    pub scene: PathBuf,
    /// Output image (.png or .exr).
    #[arg(short, long, value_name = "OUT")]
    pub output: PathBuf,
    /// Image width (overrides the scene).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=16384))]
    pub width: Option<u32>,
    /// Image height (overrides the scene).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=16384))]
    pub height: Option<u32>,
    /// Samples per pixel (overrides the scene).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub spp: Option<u32>,
    /// Maximum bounce depth (overrides the scene).
    #[arg(long, value_parser = clap::value_parser!(u32).range(0..=64))]
    pub depth: Option<u32>,
    /// Worker threads of every phase: load, BVH build and render (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Intersector backend.
    #[arg(long, value_enum, default_value_t = Backend::Native)]
    pub backend: Backend,
    /// Trace rays singly instead of as packets (for comparison).
    #[arg(long)]
    pub single: bool,
    /// Move every hit on a Bézier object onto its bicubic surface by Newton steps, and shade
    /// it with the exact normal ∂Q/∂u × ∂Q/∂v (as `refine = true` on each Bézier object).
    /// Silhouettes stay those of the tessellation.
    #[arg(long)]
    pub refine: bool,
    /// No progress bar and no summary line.
    #[arg(short, long)]
    pub quiet: bool,
    /// After the timed render, render again through the native kernels' counting
    /// instantiation and print per-ray counters: nodes visited, triangles tested, mean
    /// active lanes per node visit (native backend; the timed render pays nothing).
    #[arg(long)]
    pub stats: bool,
    /// Print one JSON object on standard output instead of the summary line: output,
    /// backend, width, height, spp, depth, triangles, seconds (the whole command),
    /// cpu_seconds (its user + system CPU time: over seconds, the cores it kept busy),
    /// load_seconds, build_seconds, render_seconds, tile_seconds (summed over the
    /// threads) with its parts trace_seconds and shade_seconds, rays {primary, shadow,
    /// secondary}, mrays_per_s, nonfinite, and with --stats the counters (stats).
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub load: LoadArgs,
}

#[derive(Args, Debug)]
pub struct ExportArgs {
    /// Scene file (.toml) or mesh (.obj).
    pub scene: PathBuf,
    /// Output mesh (.obj); `-` for standard output. A symlink is written through; a
    /// device or FIFO is written straight; a regular file is replaced whole.
    #[arg(short, long, value_name = "MESH.obj")]
    pub output: PathBuf,
    /// No summary line.
    #[arg(short, long)]
    pub quiet: bool,
    #[command(flatten)]
    pub load: LoadArgs,
}

#[derive(Args, Debug)]
pub struct RaysArgs {
    /// What rays to make.
    #[arg(value_enum)]
    pub kind: RayKind,
    /// Scene file (.toml) or mesh (.obj).
    pub input: PathBuf,
    /// Output ray file (.npy); `-` for standard output (symlinks written through, devices
    /// and FIFOs straight, regular files replaced whole).
    #[arg(short, long, value_name = "RAYS.npy")]
    pub output: PathBuf,
    /// Number of rays (random, random-hit, edges); at most 2^28, the ray-file limit.
    #[arg(short = 'n', long, default_value_t = 100_000, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=npy::MAX_RAYS as u64))]
    pub count: usize,
    /// Seed of the random generators (random, random-hit, edges): the same seed gives the
    /// same rays.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Image width for camera-based kinds (default: the scene's).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=16384))]
    pub width: Option<u32>,
    /// Image height for camera-based kinds (default: the scene's).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=16384))]
    pub height: Option<u32>,
    /// Bounce generation for shadow/reflection/refraction (1 = from the primary hits).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=16))]
    pub generation: u32,
    /// No summary line.
    #[arg(short, long)]
    pub quiet: bool,
    #[command(flatten)]
    pub load: LoadArgs,
}

/// The ray kinds on the command line: the library's [`RayKind`], with its names and help.
impl ValueEnum for RayKind {
    fn value_variants<'a>() -> &'a [Self] {
        &RayKind::ALL
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.name()).help(self.about()))
    }
}

/// [`crate::rays::make_rays`], its build error as bad input.
pub fn make_rays(
    scene: &Scene,
    kind: RayKind,
    n: usize,
    seed: u64,
    size: (u32, u32),
    generation: u32,
) -> Result<RayBatch> {
    crate::rays::make_rays(scene, kind, n, seed, size, generation).map_err(CliError::input)
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    crate::io::output::install_interrupt_cleanup();
    match cli.cmd {
        // `--threads` bounds every phase of the command: load, build, trace, render.
        Command::Render(a) => crate::with_threads(a.threads, || cmd_render(a)),
        Command::Export(a) => cmd_export(a),
        Command::Trace(a) => crate::with_threads(a.threads, || trace::cmd_trace(a)),
        Command::Rays(a) => cmd_rays(a),
        // `--direct`: the direct patches against a tessellation; else native against Embree.
        Command::Check(a) if a.load.direct => check_direct::run(a),
        Command::Check(a) => check::run(a),
        Command::Bench(a) => bench::run(a),
    }
}

/// Loads a scene or mesh; errors are bad input.
pub fn load_scene(path: &Path, load: &LoadArgs) -> Result<Scene> {
    load_scene_refined(path, load, false)
}

/// [`load_scene`], with `--refine` turning refinement on for every Bézier object.
pub fn load_scene_refined(path: &Path, load: &LoadArgs, refine: bool) -> Result<Scene> {
    let limits = Limits {
        refine_all: refine,
        ..load.limits()
    };
    scene::load(path, &limits).map_err(CliError::input)
}

/// Loads a scene or mesh for ray queries only (no shading normals for an OBJ), its hits
/// refined if `refine`; errors are bad input.
pub fn load_scene_for_queries(path: &Path, load: &LoadArgs, refine: bool) -> Result<Scene> {
    let limits = Limits {
        refine_all: refine,
        queries_only: true,
        ..load.limits()
    };
    scene::load(path, &limits).map_err(CliError::input)
}

/// Builds the chosen backend over the scene's triangles ([`crate::Tracer::new`]).
pub fn build(backend: Backend, tris: &[[glam::Vec3; 3]]) -> Result<crate::Tracer> {
    Ok(crate::Tracer::new(tris, backend)?)
}

fn check_output_dir(p: &Path) -> Result<()> {
    match p.parent() {
        Some(d) if !d.as_os_str().is_empty() && !d.is_dir() => Err(CliError::runtime(format!(
            "{}: the output folder {} does not exist",
            p.display(),
            d.display()
        ))),
        _ => Ok(()),
    }
}

/// Writes bytes atomically (temporary file beside the target, then rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_output(path, |w| w.write_all(bytes))
}

/// Writes an output whole, streamed through `write` ([`crate::io::output`]: `-` and devices
/// straight, regular files through a temporary and a rename, symlinks written through).
pub fn write_output(
    path: &Path,
    write: impl FnOnce(&mut (dyn std::io::Write + Send)) -> std::io::Result<()>,
) -> Result<()> {
    crate::io::output::write_with(path, write).map_err(CliError::runtime)
}

fn cmd_render(a: RenderArgs) -> Result<()> {
    if crate::render::film::Format::from_path(&a.output).is_none() {
        return Err(CliError::input(format!(
            "{}: unknown image type (use .png or .exr)",
            a.output.display()
        )));
    }
    if a.stats && a.backend != Backend::Native {
        return Err(CliError::input(
            "--stats counts the native kernels' steps: use it with --backend native",
        ));
    }
    check_output_dir(&a.output)?;
    let t0 = Instant::now();
    let cpu0 = crate::pool::cpu_seconds();
    let scene = load_scene_refined(&a.scene, &a.load, a.refine)?;
    let mut o = RenderOptions::from_scene(&scene);
    o.width = a.width.unwrap_or(o.width);
    o.height = a.height.unwrap_or(o.height);
    o.spp = a.spp.unwrap_or(o.spp);
    o.max_depth = a.depth.unwrap_or(o.max_depth);
    o.threads = a.threads;
    o.mode = if a.single {
        TraceMode::Single
    } else {
        TraceMode::Packets
    };
    o.progress = !a.quiet && std::io::stderr().is_terminal();
    let bytes = o.width as u64 * o.height as u64 * 28;
    if bytes > 8 << 30 {
        return Err(CliError::input(format!(
            "{}x{} needs about {} MiB of framebuffer; the limit is 8192 MiB",
            o.width,
            o.height,
            bytes >> 20
        )));
    }
    let tb = Instant::now();
    let tracer = scene.tracer(a.backend)?;
    let build = tb.elapsed().as_secs_f64();
    let (film, st) = scene.render(&tracer, &o);
    film.save(&a.output).map_err(CliError::runtime)?;
    // The whole command's time and CPU time, before the counting pass of --stats.
    let whole = t0.elapsed().as_secs_f64();
    let cpu = cpu0.zip(crate::pool::cpu_seconds()).map(|(a, b)| b - a);
    let stats = if let (true, Some(native)) = (a.stats, tracer.native()) {
        let counting = crate::accel::backends::counting::Counting::new(native);
        let quiet = RenderOptions {
            progress: false,
            ..o.clone()
        };
        let _ = crate::render::render(&scene, &counting, &quiet);
        let c = *counting.counters.lock().expect("counters");
        let n = counting.rays.load(std::sync::atomic::Ordering::Relaxed) as usize;
        Some(TraceStats::of(c, n))
    } else {
        None
    };
    if st.nonfinite > 0 {
        eprintln!("warning: {} NaN or infinite contributions were kept out of the image (a bug: please report the scene)", st.nonfinite);
    }
    if a.json {
        let mut j = serde_json::json!({
            "output": a.output.display().to_string(),
            "backend": tracer.name(),
            "width": o.width,
            "height": o.height,
            "spp": o.spp,
            "depth": o.max_depth,
            "triangles": tracer.triangle_count(),
            "seconds": whole,
            "cpu_seconds": cpu,
            "load_seconds": tb.duration_since(t0).as_secs_f64(),
            "build_seconds": build,
            "render_seconds": st.seconds,
            "tile_seconds": st.tile_seconds,
            "trace_seconds": st.trace_seconds,
            "shade_seconds": st.shade_seconds,
            "rays": {"primary": st.primary, "shadow": st.shadow, "secondary": st.secondary},
            "mrays_per_s": st.total() as f64 / st.seconds.max(1e-12) / 1e6,
            "nonfinite": st.nonfinite,
        });
        if let Some(s) = &stats {
            j["stats"] = serde_json::to_value(s).expect("plain numbers");
        }
        println!("{j}");
        return Ok(());
    }
    if !a.quiet {
        eprintln!(
            "{}: {}x{} spp {} depth {} [{}] in {:.2} s (load {:.2} s, build {:.3} s, {} triangles; render {:.2} s, {:.0} % of it tracing, {:.0} % shading); rays: {} primary, {} shadow, {} secondary; {:.2} Mrays/s",
            a.output.display(),
            o.width,
            o.height,
            o.spp,
            o.max_depth,
            tracer.name(),
            whole,
            tb.duration_since(t0).as_secs_f64(),
            build,
            tracer.triangle_count(),
            st.seconds,
            100.0 * st.trace_seconds / st.tile_seconds.max(1e-9),
            100.0 * st.shade_seconds / st.tile_seconds.max(1e-9),
            st.primary,
            st.shadow,
            st.secondary,
            st.total() as f64 / st.seconds / 1e6
        );
    }
    if let Some(s) = stats {
        eprintln!("{} ({} rays counted)", s.line(), s.rays);
    }
    Ok(())
}

fn cmd_export(a: ExportArgs) -> Result<()> {
    check_output_dir(&a.output)?;
    if a.load.direct {
        return Err(CliError::input(
            "export writes the triangles that render and trace use, and --direct has none for the Bézier objects: drop --direct (or give --steps)",
        ));
    }
    let scene = load_scene(&a.scene, &a.load)?;
    write_atomic(
        &a.output,
        crate::geometry::mesh::write_obj(&scene.mesh).as_bytes(),
    )?;
    if !a.quiet {
        eprintln!(
            "{}: {} triangles, {} vertices",
            a.output.display(),
            scene.mesh.tris.len(),
            scene.mesh.positions.len()
        );
    }
    Ok(())
}

fn cmd_rays(a: RaysArgs) -> Result<()> {
    check_output_dir(&a.output)?;
    let scene = load_scene(&a.input, &a.load)?;
    let size = (
        a.width.unwrap_or(scene.settings.width),
        a.height.unwrap_or(scene.settings.height),
    );
    if a.kind == RayKind::Shadow && scene.lights.is_empty() {
        return Err(CliError::input(format!(
            "{}: the scene has no lights, and shadow rays run to a light (add a [[lights]] table)",
            a.input.display()
        )));
    }
    let pixels = size.0 as u64 * size.1 as u64;
    if pixels > npy::MAX_RAYS as u64 {
        return Err(CliError::input(format!(
            "{}x{} is {pixels} camera rays, more than a ray file holds ({})",
            size.0,
            size.1,
            npy::MAX_RAYS
        )));
    }
    let rays = make_rays(&scene, a.kind, a.count, a.seed, size, a.generation)?;
    write_output(&a.output, |w| npy::write_rays_to(w, &rays))?;
    let why = match a.kind {
        _ if !rays.is_empty() => "",
        RayKind::Edges => {
            " (no interior edge or vertex clear of the mesh boundary and of silhouettes to aim at)"
        }
        RayKind::Shadow | RayKind::Reflection | RayKind::Refraction => {
            " (no camera ray hits anything to bounce from)"
        }
        _ => " (the scene has no triangles)",
    };
    if !a.quiet || rays.is_empty() {
        eprintln!("{}: {} rays{why}", a.output.display(), rays.len());
    }
    Ok(())
}
