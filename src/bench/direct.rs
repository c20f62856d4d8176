//! `bench --direct`: the direct backend against the tessellation it replaces, on the same
//! rays (the harness's sets, made from the tessellated scene), one thread, interleaved
//! round by round; builds and the bytes of each structure beside them.

use super::report::Spread;
use super::{ray_set, BenchError, Config};
use crate::accel::{HitBatch, RayBatch};
use crate::rays::RayKind;
use crate::scene::Scene;
use crate::{TraceOptions, Tracer};
use std::time::Instant;

/// One kind: both tracers' rates (Mrays/s, median and spread) and their ratio.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DirectRow {
    pub kind: String,
    pub rays: usize,
    pub query: &'static str,
    pub tessellation: Spread,
    pub direct: Spread,
    /// Direct over tessellation, medians.
    pub ratio: f64,
}

/// The whole comparison on one scene.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DirectBench {
    pub triangles: usize,
    pub patches: usize,
    pub sub_patches: usize,
    /// Build seconds, medians.
    pub tessellation_build: f64,
    pub direct_build: f64,
    /// Bytes of each structure.
    pub tessellation_bytes: usize,
    pub direct_bytes: usize,
    pub rows: Vec<DirectRow>,
}

/// Measures `direct` (its patches and other triangles) against the native tracer over
/// `tess` on `cfg.kinds` and `cfg.files`, one thread.
pub fn bench_direct(tess: &Scene, direct: &Scene, cfg: &Config) -> Result<DirectBench, BenchError> {
    crate::with_threads(1, || run(tess, direct, cfg))
}

fn run(tess: &Scene, direct: &Scene, cfg: &Config) -> Result<DirectBench, BenchError> {
    let input = |e: crate::Error| BenchError::Input(e.to_string());
    let build = || {
        direct
            .direct_intersector()
            .map_err(|e| BenchError::Input(e.to_string()))
    };
    let (mut tb, mut db) = (Vec::new(), Vec::new());
    for _ in 0..cfg.reps.max(1) {
        let t0 = Instant::now();
        drop(tess.tracer(crate::Backend::Native).map_err(input)?);
        tb.push(t0.elapsed().as_secs_f64());
        let t0 = Instant::now();
        drop(build()?);
        db.push(t0.elapsed().as_secs_f64());
    }
    let tt = tess.tracer(crate::Backend::Native).map_err(input)?;
    let tess_bytes = tt
        .native()
        .map_or(0, |n| n.memory().iter().map(|m| m.1).sum());
    let d = build()?;
    let (direct_bytes, sub_patches) = (d.memory_bytes(), d.sub_patch_count());
    let dt = Tracer::Other(Box::new(d));
    let mut sets: Vec<(String, RayBatch, bool)> = Vec::new();
    for &k in &cfg.kinds {
        sets.push((
            k.name().to_string(),
            ray_set(tess, k, cfg)?,
            k == RayKind::Shadow,
        ));
    }
    for f in &cfg.files {
        sets.push((f.name.clone(), f.rays.clone(), f.occluded));
    }
    let mut rows = Vec::new();
    for (name, rays, occ) in &sets {
        if rays.is_empty() {
            continue;
        }
        let (mut ts, mut ds) = (Vec::new(), Vec::new());
        let mut hits = HitBatch::misses(rays.len());
        let mut occl = vec![false; rays.len()];
        let o = TraceOptions {
            threads: 1,
            ..Default::default()
        };
        let mut time = |t: &Tracer| {
            let t0 = Instant::now();
            if *occ {
                t.occluded_into(rays, &o, &mut occl);
            } else {
                t.trace_into(rays, &o, &mut hits);
            }
            rays.len() as f64 / t0.elapsed().as_secs_f64() / 1e6
        };
        for round in 0..cfg.warmup + cfg.reps.max(1) {
            let (a, b) = (time(&tt), time(&dt));
            if round >= cfg.warmup {
                ts.push(a);
                ds.push(b);
            }
        }
        let (t, d) = (Spread::of(&ts), Spread::of(&ds));
        rows.push(DirectRow {
            kind: name.clone(),
            rays: rays.len(),
            query: if *occ { "occluded" } else { "nearest" },
            ratio: d.median / t.median,
            tessellation: t,
            direct: d,
        });
    }
    Ok(DirectBench {
        triangles: tess.mesh.tris.len(),
        patches: direct.direct.len(),
        sub_patches,
        tessellation_build: Spread::of(&tb).median,
        direct_build: Spread::of(&db).median,
        tessellation_bytes: tess_bytes,
        direct_bytes,
        rows,
    })
}

/// The table of [`bench_direct`].
pub fn table(b: &DirectBench) -> String {
    let mut s = format!(
        "{} patches ({} sub-patches, {:.1} MB, built in {:.3} s) against {} triangles ({:.1} MB, built in {:.3} s); one thread, Mrays/s median [min-max]\n",
        b.patches,
        b.sub_patches,
        b.direct_bytes as f64 / 1e6,
        b.direct_build,
        b.triangles,
        b.tessellation_bytes as f64 / 1e6,
        b.tessellation_build
    );
    s += &format!(
        "{:<12} {:>9} {:>9} {:>24} {:>24} {:>8}\n",
        "kind", "rays", "query", "tessellation", "direct", "ratio"
    );
    for r in &b.rows {
        let f = |x: &Spread| format!("{:.2} [{:.2}-{:.2}]", x.median, x.min, x.max);
        s += &format!(
            "{:<12} {:>9} {:>9} {:>24} {:>24} {:>8.3}\n",
            r.kind,
            r.rays,
            r.query,
            f(&r.tessellation),
            f(&r.direct),
            r.ratio
        );
    }
    s
}
