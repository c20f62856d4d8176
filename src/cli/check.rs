//! `packtrace check`: native against Embree on the same rays; exit 1 below the thresholds.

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
    /// Treat the given ray file as edge/vertex rays (native-only hits are excused, native
    /// misses where Embree hits are not).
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
    #[command(flatten)]
    pub load: LoadArgs,
}

#[cfg(not(feature = "embree"))]
pub fn run(_a: CheckArgs) -> Result<(), CliError> {
    Err(CliError::input("`check` needs the Embree backend: build with `--features embree` after scripts/setup-embree"))
}

#[cfg(feature = "embree")]
pub fn run(a: CheckArgs) -> Result<(), CliError> {
    use super::RayKind;
    use crate::accel::backends::embree::{EmbreeIntersector, SceneFlags};
    use crate::accel::{
        build::bvh::BuildQuality, Coherence, HitBatch, Intersector, NativeIntersector, TraceMode,
    };
    use crate::check::agreement::{compare, Thresholds};

    let scene = super::load_scene(&a.input, &a.load)?;
    let tris = scene.triangles();
    let native = NativeIntersector::new(&tris, BuildQuality::default()).map_err(CliError::input)?;
    let embree = EmbreeIntersector::new(&tris, SceneFlags::Robust).map_err(CliError::runtime)?;
    let sets: Vec<(String, crate::accel::RayBatch, bool)> = match &a.rays {
        Some(p) => vec![(
            p.display().to_string(),
            super::read_rays_file(p)?,
            a.edge_rays,
        )],
        None => {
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
                    super::make_rays(&scene, k, a.count, 1, size, 1)?,
                    k == RayKind::Edges,
                ));
            }
            v
        }
    };
    let th = Thresholds::default();
    let mut failed = false;
    let mut records = Vec::new();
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
        let ag = compare(rays, &tris, &hn, &he, &th, *edge);
        let mut fails = ag.failures(&th);
        // The occlusion form of the same set: rtcOccluded16 against the native any-hit
        // packets. On edge/vertex rays a native-only block is excused, as a native-only hit.
        let (mut on, mut oe) = (Vec::new(), Vec::new());
        native.occluded(rays, &mut on, TraceMode::Packets, Coherence::Incoherent);
        embree.occluded(rays, &mut oe, TraceMode::Packets, Coherence::Incoherent);
        let occ_native_only = on.iter().zip(&oe).filter(|(n, e)| **n && !**e).count();
        let occ_embree_only = on.iter().zip(&oe).filter(|(n, e)| !**n && **e).count();
        let excused = if *edge { occ_native_only } else { 0 };
        let occ_agree =
            1.0 - (occ_native_only + occ_embree_only - excused) as f64 / rays.len() as f64;
        if occ_agree < th.hit_miss {
            fails.push(format!(
                "occlusion agreement {:.4} % < {:.4} %",
                occ_agree * 100.0,
                th.hit_miss * 100.0
            ));
        }
        failed |= !fails.is_empty();
        if !a.json && (!a.quiet || !fails.is_empty()) {
            println!(
                "{name:>10}: {} rays, occlusion agree {:.4} % (native-only {occ_native_only}, embree-only {occ_embree_only}), hit/miss agree {:.4} %, same prim {:.4} % ({} ties, {} embree leaks), native-only {}, embree-only {}, t err max {:.2e} p99.9 {:.2e} (|dt|/t p99.9 {:.2e}), bary diff p99.9 {:.2e} (vs f64: native {:.2e}, embree {:.2e}){}",
                ag.rays,
                occ_agree * 100.0,
                ag.hit_miss_fraction() * 100.0,
                ag.same_prim_fraction() * 100.0,
                ag.prim_ties,
                ag.embree_leaks,
                ag.native_only,
                ag.embree_only,
                ag.t_err_max,
                ag.t_err_p999,
                ag.t_rel_p999,
                ag.bary_p999,
                ag.native_bary_ref_p999,
                ag.embree_bary_ref_p999,
                if fails.is_empty() { String::new() } else { format!("\n            FAIL: {}", fails.join("; ")) }
            );
            for d in ag
                .first
                .iter()
                .filter(|d| !*edge || d.why != "native hit, embree miss")
                .take(3)
            {
                println!(
                    "            ray {} {:?}: native {:?} embree {:?} ({})",
                    d.index, d.ray, d.native, d.embree, d.why
                );
            }
        }
        records.push(serde_json::json!({
            "set": name,
            "edge_rays": edge,
            "agreement": ag,
            "occlusion": { "agree": occ_agree, "native_only": occ_native_only, "embree_only": occ_embree_only },
            "failures": fails,
        }));
    }
    if a.json {
        println!(
            "{}",
            serde_json::json!({ "triangles": tris.len(), "embree_version": embree.version, "thresholds": th, "sets": records })
        );
    }
    if !a.json {
        let n = records.len();
        if failed {
            println!(
                "FAIL: {n} ray sets checked, some below the thresholds (see FAIL lines above)"
            );
        } else {
            println!("PASS: {n} ray sets checked, every one within the thresholds");
        }
    }
    if failed {
        Err(CliError::runtime("agreement below the thresholds"))
    } else {
        Ok(())
    }
}
