//! `packtrace check --direct`: direct patches against a fine tessellation of the same
//! scene, refined, every disagreement judged by the f64 Newton referee
//! ([`crate::check::direct`]), and the silhouette pairs (their rays judged the same way);
//! exit 1 where the direct tracer is wrong against the referee.

use super::check::CheckArgs;
use super::{CliError, RayKind};
use crate::accel::RayBatch;
use crate::check::direct::{
    compare_direct, pairs_right, scene_size, silhouette_pairs, DirectCheck,
};
use crate::scene::{Limits, Scene};
use crate::{Backend, TraceOptions, Tracer};

/// Steps of the reference tessellation when `--steps` is not given.
pub const REFERENCE_STEPS: u32 = 256;

pub fn run(a: CheckArgs) -> Result<(), CliError> {
    let started = std::time::Instant::now();
    let direct = super::load_scene(&a.input, &a.load)?;
    if direct.direct.is_empty() {
        return Err(CliError::input(format!(
            "{}: --direct needs Bézier objects, and this scene has none",
            a.input.display()
        )));
    }
    let steps = a.load.steps.unwrap_or(REFERENCE_STEPS);
    let limits = Limits {
        steps_override: Some(steps),
        refine_all: true,
        direct_all: false,
        ..a.load.limits()
    };
    let tess = crate::scene::load(&a.input, &limits).map_err(CliError::input)?;
    let (td, tt) = (
        direct.tracer(Backend::Native)?,
        tess.tracer(Backend::Native)?,
    );
    let sets = ray_sets(&a, &direct)?;
    let mut records = Vec::new();
    let mut failed = false;
    for (name, rays) in &sets {
        let (hd, ht) = trace_both(rays, &td, (&tess, &tt));
        let c = compare_direct(rays, &direct, &hd, &tess, &ht);
        let wrong = c.direct_wrong > 0;
        failed |= wrong;
        if !a.json && (!a.quiet || wrong) {
            print_set(name, &c);
        }
        records.push(serde_json::json!({ "set": name, "agreement": c }));
    }
    // Silhouette pairs: rays a hair either side of the exact surface.
    let size = scene_size(&direct);
    let (pairs, reach) = silhouette_pairs(&direct.direct, size, a.count / 2, 1, td.intersector());
    let (hd, ht) = trace_both(&pairs, &td, (&tess, &tt));
    let c = compare_direct(&pairs, &direct, &hd, &tess, &ht);
    failed |= c.direct_wrong > 0;
    if !a.json && (!a.quiet || c.direct_wrong > 0) {
        print_set("silhouette", &c);
    }
    let ((dr, n), (tr, _)) = (pairs_right(&hd, reach), pairs_right(&ht, reach));
    // The pairs' rate is information (a pair's point may sit where another part of the
    // object passes within its window); the referee's verdicts on their rays decide.
    let frac = |r: usize| r as f64 / n.max(1) as f64;
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "direct_patches": direct.direct.len(),
                "reference_steps": steps,
                "reference_triangles": tess.mesh.tris.len(),
                "seconds": started.elapsed().as_secs_f64(),
                "sets": records,
                "silhouette_pairs": { "pairs": n, "gap": crate::check::direct::PAIR_GAP,
                    "direct_right": dr, "tessellation_right": tr, "agreement": c },
            })
        );
    } else {
        println!(
            "silhouettes: {n} pairs {:.0e} of the scene's size either side of the surface; right: direct {:.3} %, {steps}-step tessellation {:.3} %",
            crate::check::direct::PAIR_GAP,
            frac(dr) * 100.0,
            frac(tr) * 100.0
        );
        println!(
            "{}: {} ray sets and the pairs against a {steps}-step tessellation ({} triangles), refined, in {:.1} s",
            if failed { "FAIL" } else { "PASS" },
            sets.len(),
            tess.mesh.tris.len(),
            started.elapsed().as_secs_f64()
        );
    }
    if failed {
        Err(CliError::runtime(
            "the direct tracer is wrong against the Newton referee",
        ))
    } else {
        Ok(())
    }
}

/// Hits of both tracers, the tessellation's refined onto its patches.
fn trace_both(
    rays: &RayBatch,
    td: &Tracer,
    (tess, tt): (&Scene, &Tracer),
) -> (crate::accel::HitBatch, crate::accel::HitBatch) {
    let o = TraceOptions::default();
    let hd = td.trace(rays, &o);
    let mut ht = tt.trace(rays, &o);
    tess.refine_hits(rays, &mut ht);
    (hd, ht)
}

/// The given ray file, or the kinds made from the direct scene (its own hits for the
/// bounce kinds).
fn ray_sets(a: &CheckArgs, scene: &Scene) -> Result<Vec<(String, RayBatch)>, CliError> {
    if let Some(p) = &a.rays {
        return Ok(vec![(p.display().to_string(), super::read_rays_file(p)?)]);
    }
    let size = (scene.settings.width, scene.settings.height);
    let mut v = Vec::new();
    for k in [
        RayKind::Primary,
        RayKind::Shadow,
        RayKind::Reflection,
        RayKind::Refraction,
        RayKind::Random,
        RayKind::RandomHit,
    ] {
        v.push((
            k.name().to_string(),
            super::make_rays(scene, k, a.count, 1, size, 1)?,
        ));
    }
    Ok(v)
}

fn print_set(name: &str, c: &DirectCheck) {
    println!(
        "{name:>10}: {} rays; hit/miss agree {:.4} % (direct-only {}, tessellation-only {}); both hit at points {:.0e} of the scene's size apart or more: {}; t distance p99.9 {:.1e} max {:.1e}; direct off its surface p99.9 {:.1e} max {:.1e}",
        c.rays,
        c.hit_miss_fraction() * 100.0,
        c.direct_only,
        c.tessellation_only,
        crate::check::direct::AGREE,
        c.other_point,
        c.t_dist_p999,
        c.t_dist_max,
        c.surface_p999,
        c.surface_max
    );
    println!(
        "            referee judged {}: direct wrong {}, tessellation wrong {}",
        c.judged, c.direct_wrong, c.tessellation_wrong
    );
    for w in &c.wrong_rays {
        println!(
            "            ray {}: direct {:?}, tessellation {:?}, referee t {:e}",
            w.0, w.1, w.2, w.3
        );
    }
}
