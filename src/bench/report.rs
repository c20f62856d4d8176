//! What `bench` reports: every measured row with its samples and spread, per-ray
//! counters, the ratio of the two bests (`Target`), and the records of a kind, a build and
//! a scene; and how the bests are picked from the rows.

use crate::accel::build::bvh::BuildPhases;
use crate::accel::stats::Counters;
use serde::Serialize;

/// Median, minimum and maximum of a set of samples.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Spread {
    pub median: f64,
    pub min: f64,
    pub max: f64,
}

impl Spread {
    pub fn of(samples: &[f64]) -> Spread {
        let mut v: Vec<f64> = samples.to_vec();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n == 0 {
            return Spread::default();
        }
        let median = if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        };
        Spread {
            median,
            min: v[0],
            max: v[n - 1],
        }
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
    /// Embree's query flag (`coherent`/`incoherent`); `auto` for native.
    pub query: &'static str,
    pub threads: usize,
    /// Median rate over the samples, and its spread.
    pub mrays_per_s: f64,
    pub spread: Spread,
    /// Every sample, Mrays/s, in the order measured.
    pub samples: Vec<f64>,
    /// Median time of one pass over the set, seconds.
    pub seconds: f64,
    /// Median share of the wavefront sort in `seconds` (wavefront path only).
    pub sort_seconds: f64,
}

#[derive(Debug, Serialize, Default)]
pub struct PerRay {
    pub nodes_per_ray: f64,
    pub tris_per_ray: f64,
    /// Mean active lanes per node visit (packets).
    pub mean_active_lanes: f64,
}

impl PerRay {
    pub(crate) fn of(c: Counters, rays: usize) -> PerRay {
        PerRay {
            nodes_per_ray: c.nodes_per_ray(rays),
            tris_per_ray: c.tris_per_ray(rays),
            mean_active_lanes: c.mean_active_lanes(),
        }
    }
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
pub struct KindReport {
    /// The kind's name (`primary`, ...), or the ray file's path.
    pub kind: String,
    /// The ray file, for a set of `bench --rays`; `null` for a built-in kind.
    pub file: Option<String>,
    /// `nearest` or `occluded`.
    pub query: &'static str,
    pub rays: usize,
    pub rows: Vec<Row>,
    /// Native counters per ray (packets and single paths).
    pub packet_counters: PerRay,
    pub single_counters: PerRay,
    /// Native at its best over Embree at its best, one thread, medians.
    pub target: Option<Target>,
    /// Embree's best coherent-flag packet rate over its best incoherent one (given order,
    /// one thread): near 1 means the hint does not take effect.
    pub embree_coherent_speedup: Option<f64>,
}

#[derive(Debug, Serialize)]
pub struct BuildRow {
    pub backend: &'static str,
    pub flags: &'static str,
    pub threads: usize,
    /// Median build time, and every sample.
    pub seconds: f64,
    pub samples: Vec<f64>,
    /// Native only: the phases of the sample nearest the median (`trace --stats` gives
    /// the same for one build).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub phases: Option<BuildPhases>,
}

#[derive(Debug, Serialize)]
pub struct SceneReport {
    pub scene: String,
    pub triangles: usize,
    pub build: Vec<BuildRow>,
    pub sah_cost: f64,
    /// Embree robust HIGH build time over native's, one thread (≥ 1: native is faster).
    pub build_target: Option<Target>,
    /// The ISA and lane width each backend ran.
    pub isa: Isa,
    pub kinds: Vec<KindReport>,
}

/// The ISA and lane width each backend of a report ran.
#[derive(Clone, Debug, Serialize)]
pub struct Isa {
    /// What the native kernels were compiled for (`-C target-cpu`), and their lanes.
    pub native: &'static str,
    pub native_lanes: usize,
    /// Embree's `max_isa` (`bench --embree-isa`), None: the best this CPU has.
    pub embree_max_isa: Option<&'static str>,
    /// The packet widths Embree's device has kernels for (its
    /// `RTC_DEVICE_PROPERTY_NATIVE_RAY*_SUPPORTED`): `[4, 8, 16]` at AVX-512, `[4, 8]` below;
    /// None without Embree.
    pub embree_native_packets: Option<Vec<u32>>,
}

impl Isa {
    /// One line for the table: `native avx512 (16 lanes); embree max_isa avx2, packet kernels 4/8`.
    pub fn line(&self) -> String {
        let mut s = format!("native {} ({} lanes)", self.native, self.native_lanes);
        if let Some(p) = &self.embree_native_packets {
            let w: Vec<String> = p.iter().map(|w| w.to_string()).collect();
            s += &format!(
                "; embree max_isa {}, packet kernels {}",
                self.embree_max_isa.unwrap_or("(the CPU's best)"),
                w.join("/")
            );
        }
        s
    }
}

/// The fastest one-thread row that `f` accepts (by median).
pub fn fastest(rows: &[Row], f: impl Fn(&Row) -> bool) -> Option<&Row> {
    rows.iter()
        .filter(|r| r.threads == 1 && f(r))
        .max_by(|a, b| a.mrays_per_s.total_cmp(&b.mrays_per_s))
}

/// A row's configuration in a few words.
pub fn describe(r: &Row) -> String {
    if r.backend == "native" {
        format!("native {} {}", r.path, r.order)
    } else {
        format!("embree {} {} {} {}", r.path, r.order, r.flags, r.query)
    }
}

/// Native at its best (any path) over Embree at its best (any call, order, query flag and
/// scene flags), one thread; `required` is the caller's to set.
pub(crate) fn target_for(rows: &[Row]) -> Option<Target> {
    let n = fastest(rows, |r| r.backend == "native")?;
    let e = fastest(rows, |r| r.backend == "embree")?;
    Some(Target {
        native: describe(n),
        embree: describe(e),
        ratio: n.mrays_per_s / e.mrays_per_s,
        required: None,
    })
}

/// Embree's coherent-flag packets over its incoherent ones, both at their best (given order).
pub(crate) fn coherent_speedup(rows: &[Row]) -> Option<f64> {
    let pk = |q: &'static str| {
        fastest(rows, |r| {
            r.backend == "embree"
                && r.path.starts_with("packets")
                && r.order == "given"
                && r.query == q
        })
    };
    Some(pk("coherent")?.mrays_per_s / pk("incoherent")?.mrays_per_s)
}
