//! `packtrace check`: native and Embree on the same rays, each judged against the exact
//! answer ([`crate::check::referee`]); exit 1 where native is wrong (or Embree, with
//! `--strict-embree`).

use super::{CliError, LoadArgs};
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct CheckArgs {
    /// Scene file (.toml) or mesh (.obj).
    pub input: PathBuf,
    /// Rays to check (default: primary, shadow, reflection, refraction, random and edge
    /// sets made from the scene).
    #[arg(long, value_name = "RAYS.npy")]
    pub rays: Option<PathBuf>,
    /// Label the given ray file as edge/vertex rays in the report (the exact rule is the
    /// same for every set).
    #[arg(long)]
    pub edge_rays: bool,
    /// Rays per generated random/edge set; camera sets use the scene's image size.
    #[arg(short = 'n', long, default_value_t = 100_000)]
    pub count: usize,
    /// Print one JSON object with a record per ray set.
    #[arg(long)]
    pub json: bool,
    /// Print only the failing sets and the PASS/FAIL line.
    #[arg(short, long)]
    pub quiet: bool,
    /// Embree scene flags to check against: robust (no spatial splits) or default.
    #[arg(long, value_enum, default_value_t = EmbreeFlags::Robust)]
    pub embree_flags: EmbreeFlags,
    /// Which rays the exact referee judges: every ray where the backends disagree (hit
    /// against miss, or different triangles), or every ray of every set (`exact`: a third
    /// opinion on whole sets, slow on big ones).
    #[arg(long, value_enum, default_value_t = Reference::Disagreements)]
    pub reference: Reference,
    /// Fail on Embree's own errors against the exact answer too (by default they are
    /// reported as Embree's and fail nothing).
    #[arg(long)]
    pub strict_embree: bool,
    /// Write every disagreeing ray of every set to this .npy: structured dtype
    /// [('set','<i4'), ('ray','<i4'), ('native_t','<f4'), ('native_prim','<i4'),
    /// ('embree_t','<f4'), ('embree_prim','<i4')], `set` numbering the sets in report order.
    #[arg(long, value_name = "OUT.npy")]
    pub dump: Option<PathBuf>,
    #[command(flatten)]
    pub load: LoadArgs,
}

/// The rays the exact referee judges.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Reference {
    Disagreements,
    Exact,
}

/// Embree scene flags, as the command line spells them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum EmbreeFlags {
    Robust,
    Default,
}

#[cfg(not(feature = "embree"))]
pub fn run(_a: CheckArgs) -> Result<(), CliError> {
    Err(CliError::input("`check` needs the Embree backend: build with `--features embree` after scripts/setup-embree"))
}

#[cfg(feature = "embree")]
/// The `--dump` file: one record per disagreeing ray (t fields carried as their bits).
fn write_dump(w: &mut dyn std::io::Write, rows: &[[u32; 6]]) -> std::io::Result<()> {
    let descr = "[('set', '<i4'), ('ray', '<i4'), ('native_t', '<f4'), ('native_prim', '<i4'), ('embree_t', '<f4'), ('embree_prim', '<i4')]";
    w.write_all(&crate::io::npy::header(
        descr,
        &format!("({},)", rows.len()),
    ))?;
    for r in rows {
        for x in r {
            w.write_all(&x.to_le_bytes())?;
        }
    }
    Ok(())
}

#[cfg(feature = "embree")]
pub fn run(a: CheckArgs) -> Result<(), CliError> {
    use crate::accel::backends::embree::{EmbreeIntersector, SceneFlags};
    use crate::accel::{
        build::bvh::BuildQuality, Coherence, HitBatch, Intersector, NativeIntersector, TraceMode,
    };
    use crate::check::agreement::{compare, compare_occlusion, Bounds};
    use crate::check::referee::Referee;

    let scene = super::load_scene(&a.input, &a.load)?;
    let tris = scene.triangles();
    let native = NativeIntersector::new(&tris, BuildQuality::default()).map_err(CliError::input)?;
    let flags = match a.embree_flags {
        EmbreeFlags::Robust => SceneFlags::Robust,
        EmbreeFlags::Default => SceneFlags::Default,
    };
    let embree = EmbreeIntersector::new(&tris, flags).map_err(CliError::runtime)?;
    let referee = Referee::new(&tris);
    let sets = ray_sets(&a, &scene)?;
    let bounds = Bounds::default();
    let exact_all = a.reference == Reference::Exact;
    let mut dump: Vec<[u32; 6]> = Vec::new();
    let mut failed = false;
    let mut records = Vec::new();
    let started = std::time::Instant::now();
    for (name, rays, edge) in &sets {
        if rays.is_empty() {
            // Nothing to compare: say so instead of printing a rate of nothing.
            if !a.json {
                println!("{name:>10}: 0 rays, nothing to compare (skipped)");
            }
            records.push(
                serde_json::json!({ "set": name, "edge_rays": edge, "rays": 0, "skipped": true }),
            );
            continue;
        }
        let mut hn = HitBatch::default();
        let mut he = HitBatch::default();
        native.intersect(rays, &mut hn, TraceMode::Packets, Coherence::Incoherent);
        embree.intersect(rays, &mut he, TraceMode::Packets, Coherence::Incoherent);
        let t0 = std::time::Instant::now();
        let ag = compare(rays, &referee, &hn, &he, exact_all);
        for i in 0..rays.len() {
            let (n, e) = (hn.get(i), he.get(i));
            if n.is_hit() != e.is_hit() || (n.is_hit() && n.prim != e.prim) {
                dump.push([
                    records.len() as u32,
                    i as u32,
                    n.t.to_bits(),
                    n.prim as u32,
                    e.t.to_bits(),
                    e.prim as u32,
                ]);
            }
        }
        // The occlusion form of the same set: rtcOccluded8/16 (Embree's width) against the
        // native any-hit packets, each disagreement judged exactly too.
        let (mut on, mut oe) = (Vec::new(), Vec::new());
        native.occluded(rays, &mut on, TraceMode::Packets, Coherence::Incoherent);
        embree.occluded(rays, &mut oe, TraceMode::Packets, Coherence::Incoherent);
        let occ = compare_occlusion(rays, &referee, &on, &oe, exact_all);
        let referee_seconds = t0.elapsed().as_secs_f64();
        let mut fails = ag.failures(&bounds, a.strict_embree);
        fails.extend(occ.failures(a.strict_embree));
        failed |= !fails.is_empty();
        if !a.json && (!a.quiet || !fails.is_empty()) {
            print_set(name, &ag, &occ, &fails, referee_seconds);
        }
        records.push(serde_json::json!({
            "set": name,
            "edge_rays": edge,
            "agreement": ag,
            "occlusion": occ,
            "referee_seconds": referee_seconds,
            "failures": fails,
        }));
    }
    if let Some(p) = &a.dump {
        super::write_output(p, |w| write_dump(w, &dump))?;
    }
    let n = records.len();
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "triangles": tris.len(),
                "embree_version": embree.version,
                "reference": if exact_all { "exact" } else { "disagreements" },
                "strict_embree": a.strict_embree,
                "bounds": bounds,
                "kernel_k": crate::check::referee::KERNEL_K,
                "seconds": started.elapsed().as_secs_f64(),
                "sets": records,
            })
        );
    } else if failed {
        println!("FAIL: {n} ray sets checked; the FAIL lines above name each backend's own errors against the exact answer");
    } else {
        println!(
            "PASS: {n} ray sets checked in {:.1} s, native right against the exact answer on every judged ray, t within {} ulp of the exact t at p99.9{}",
            started.elapsed().as_secs_f64(),
            bounds.t_ulps_p999,
            if a.strict_embree { " (Embree too)" } else { "" }
        );
    }
    if failed {
        Err(CliError::runtime(
            "a backend is wrong against the exact answer",
        ))
    } else {
        Ok(())
    }
}

#[cfg(feature = "embree")]
type Sets = Vec<(String, crate::accel::RayBatch, bool)>;

/// The ray sets to check: the given file, or every kind made from the scene.
#[cfg(feature = "embree")]
fn ray_sets(a: &CheckArgs, scene: &crate::scene::Scene) -> Result<Sets, CliError> {
    use super::RayKind;
    if let Some(p) = &a.rays {
        return Ok(vec![(
            p.display().to_string(),
            super::read_rays_file(p)?,
            a.edge_rays,
        )]);
    }
    let size = (scene.settings.width, scene.settings.height);
    let mut v = Vec::new();
    for (name, k) in [
        ("primary", RayKind::Primary),
        ("shadow", RayKind::Shadow),
        ("reflection", RayKind::Reflection),
        ("refraction", RayKind::Refraction),
        ("random", RayKind::Random),
        ("random-hit", RayKind::RandomHit),
        ("edges", RayKind::Edges),
    ] {
        v.push((
            name.to_string(),
            super::make_rays(scene, k, a.count, 1, size, 1)?,
            k == RayKind::Edges,
        ));
    }
    Ok(v)
}

/// One set's report: the backends' differences, then each one against the exact answer.
#[cfg(feature = "embree")]
fn print_set(
    name: &str,
    ag: &crate::check::agreement::Agreement,
    occ: &crate::check::agreement::Occlusion,
    fails: &[String],
    seconds: f64,
) {
    println!(
        "{name:>10}: {} rays; hit/miss agree {:.4} % (native-only {}, embree-only {}), same prim {:.4} % of both-hit ({} other, {} of them exact ties); between the backends t p99.9 {:.1e} max {:.1e}, bary p99.9 {:.1e}; referee {seconds:.2} s",
        ag.rays,
        ag.hit_miss_fraction() * 100.0,
        ag.native_only,
        ag.embree_only,
        ag.same_prim_fraction() * 100.0,
        ag.other_prim,
        ag.exact_ties,
        ag.diff_t_rel_p999,
        ag.diff_t_rel_max,
        ag.diff_bary_p999
    );
    println!("            native {}", ag.native.line());
    println!("            embree {}", ag.embree.line());
    println!(
        "            occlusion agree {:.4} % (native-only {}, embree-only {}); native judged {}: wrong {}; embree judged {}: wrong {}",
        occ.agree_fraction() * 100.0,
        occ.native_only,
        occ.embree_only,
        occ.native.judged,
        occ.native.wrong,
        occ.embree.judged,
        occ.embree.wrong
    );
    for d in ag.first.iter().take(3) {
        println!(
            "            ray {} {:?}: native {:?} ({:?}), embree {:?} ({:?}); exact: prims {:?} at t {:?}",
            d.index,
            d.ray,
            d.native,
            d.native_verdict,
            d.embree,
            d.embree_verdict,
            d.exact_prims,
            d.exact_t
        );
    }
    if !fails.is_empty() {
        println!("            FAIL: {}", fails.join("; "));
    }
}
