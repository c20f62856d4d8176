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
    /// Least hit/miss agreement, percent of rays (default 99.99).
    #[arg(long, value_name = "PERCENT", value_parser = percent)]
    pub min_hit_miss: Option<f64>,
    /// Least same-prim agreement, percent of the rays both hit (default 99.9).
    #[arg(long, value_name = "PERCENT", value_parser = percent)]
    pub min_same_prim: Option<f64>,
    /// Embree scene flags to check against: robust (no spatial splits) or default.
    #[arg(long, value_enum, default_value_t = EmbreeFlags::Robust)]
    pub embree_flags: EmbreeFlags,
    /// Disagreeing rays the f64 referee judges per set (it tests every triangle per ray).
    #[arg(long, default_value_t = 300, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(0..=100_000))]
    pub arbitrate: usize,
    /// Write every disagreeing ray of every set to this .npy: structured dtype
    /// [('set','<i4'), ('ray','<i4'), ('native_t','<f4'), ('native_prim','<i4'),
    /// ('embree_t','<f4'), ('embree_prim','<i4')], `set` numbering the sets in report order.
    #[arg(long, value_name = "OUT.npy")]
    pub dump: Option<PathBuf>,
    #[command(flatten)]
    pub load: LoadArgs,
}

/// Embree scene flags, as the command line spells them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum EmbreeFlags {
    Robust,
    Default,
}

/// A percentage in [0, 100].
fn percent(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|e| format!("{s:?} is not a number: {e}"))?;
    if (0.0..=100.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{s} is not a percentage in [0, 100]"))
    }
}

#[cfg(not(feature = "embree"))]
pub fn run(_a: CheckArgs) -> Result<(), CliError> {
    Err(CliError::input("`check` needs the Embree backend: build with `--features embree` after scripts/setup-embree"))
}

#[cfg(feature = "embree")]
/// Verdicts of the f64 referee on one backend's answers.
#[derive(Debug, Default, serde::Serialize)]
struct Verdicts {
    right: usize,
    wrong: usize,
    tie: usize,
}

#[cfg(feature = "embree")]
impl Verdicts {
    fn add(&mut self, v: crate::check::arbiter::Verdict) {
        use crate::check::arbiter::Verdict;
        match v {
            Verdict::Right => self.right += 1,
            Verdict::Wrong => self.wrong += 1,
            Verdict::Tie => self.tie += 1,
        }
    }
}

#[cfg(feature = "embree")]
/// The referee's counts on a set's disagreeing rays.
#[derive(Debug, Default, serde::Serialize)]
struct Referee {
    /// Rays on which the backends disagree (all of them, judged or not).
    disagreeing: usize,
    native: Verdicts,
    embree: Verdicts,
}

#[cfg(feature = "embree")]
impl Referee {
    fn line(&self) -> String {
        let judged = self.native.right + self.native.wrong + self.native.tie;
        format!(
            "referee (f64) on {judged} of {} disagreeing rays: native right {}, wrong {}, tie {}; embree right {}, wrong {}, tie {}",
            self.disagreeing,
            self.native.right,
            self.native.wrong,
            self.native.tie,
            self.embree.right,
            self.embree.wrong,
            self.embree.tie
        )
    }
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
    use super::RayKind;
    use crate::accel::backends::embree::{EmbreeIntersector, SceneFlags};
    use crate::accel::{
        build::bvh::BuildQuality, Coherence, HitBatch, Intersector, NativeIntersector, TraceMode,
    };
    use crate::check::agreement::{compare, Thresholds};
    use crate::check::arbiter::{reference, verdict};

    let scene = super::load_scene(&a.input, &a.load)?;
    let tris = scene.triangles();
    let native = NativeIntersector::new(&tris, BuildQuality::default()).map_err(CliError::input)?;
    let flags = match a.embree_flags {
        EmbreeFlags::Robust => SceneFlags::Robust,
        EmbreeFlags::Default => SceneFlags::Default,
    };
    let embree = EmbreeIntersector::new(&tris, flags).map_err(CliError::runtime)?;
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
    let mut th = Thresholds::default();
    if let Some(p) = a.min_hit_miss {
        th.hit_miss = p / 100.0;
    }
    if let Some(p) = a.min_same_prim {
        th.same_prim = p / 100.0;
    }
    let mut dump: Vec<[u32; 6]> = Vec::new();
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
        let mut ag = compare(rays, &tris, &hn, &he, &th, *edge);
        // A conflict (different prims at different t) fails only where the f64 referee
        // finds native's answer wrong; every conflict is judged, whatever --arbitrate says.
        crate::check::excuse_judged_conflicts(&mut ag, rays, &tris, &hn);
        let mut fails = ag.failures(&th);
        // The referee on the rays where the two disagree (hit against miss, or different
        // triangles at different distances), up to --arbitrate of them.
        let disagree: Vec<usize> = (0..rays.len())
            .filter(|&i| {
                let (n, e) = (hn.get(i), he.get(i));
                n.is_hit() != e.is_hit()
                    || (n.is_hit()
                        && n.prim != e.prim
                        && ((n.t - e.t).abs() as f64) > th.tie * n.t.abs() as f64)
            })
            .collect();
        for &i in &disagree {
            let (n, e) = (hn.get(i), he.get(i));
            let set = records.len() as u32;
            dump.push([
                set,
                i as u32,
                n.t.to_bits(),
                n.prim as u32,
                e.t.to_bits(),
                e.prim as u32,
            ]);
        }
        let mut referee = Referee::default();
        for &i in disagree.iter().take(a.arbitrate) {
            let r = rays.get(i);
            let want = reference(&tris, r.org, r.dir, r.tnear, r.tfar);
            let (n, e) = (hn.get(i), he.get(i));
            referee.native.add(verdict(&tris, &r, n.t, n.prim, want));
            referee.embree.add(verdict(&tris, &r, e.t, e.prim, want));
        }
        referee.disagreeing = disagree.len();
        // The occlusion form of the same set: rtcOccluded8/16 (Embree's width) against the native any-hit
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
                "{name:>10}: {} rays, occlusion agree {:.4} % (native-only {occ_native_only}, embree-only {occ_embree_only}), hit/miss agree {:.4} %{}, same prim {:.4} % ({} ties, {} embree leaks{}), native-only {}, embree-only {}, t err max {:.2e} p99.9 {:.2e} (|dt|/t p99.9 {:.2e}; vs f64: native {:.2e}, embree {:.2e}), bary diff p99.9 {:.2e} (vs f64: native {:.2e}, embree {:.2e}){}",
                ag.rays,
                occ_agree * 100.0,
                ag.hit_miss_fraction() * 100.0,
                if *edge {
                    format!(
                        " ({:.4} % with native-only hits excused)",
                        ag.hit_miss_fraction_excusing_embree_misses() * 100.0
                    )
                } else {
                    String::new()
                },
                ag.same_prim_fraction() * 100.0,
                ag.prim_ties,
                ag.embree_leaks,
                if ag.conflicts_excused > 0 {
                    format!(
                        ", {} conflict{} excused: native right or tie by the referee",
                        ag.conflicts_excused,
                        if ag.conflicts_excused == 1 { "" } else { "s" }
                    )
                } else {
                    String::new()
                },
                ag.native_only,
                ag.embree_only,
                ag.t_err_max,
                ag.t_err_p999,
                ag.t_rel_p999,
                ag.native_t_ref_p999,
                ag.embree_t_ref_p999,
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
            if referee.disagreeing > 0 {
                println!("            {}", referee.line());
            }
        }
        records.push(serde_json::json!({
            "set": name,
            "edge_rays": edge,
            "agreement": ag,
            "occlusion": { "agree": occ_agree, "native_only": occ_native_only, "embree_only": occ_embree_only },
            "referee": referee,
            "failures": fails,
        }));
    }
    if let Some(p) = &a.dump {
        super::write_output(p, |w| write_dump(w, &dump))?;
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
