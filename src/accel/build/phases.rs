//! Where a build's time and memory go, phase by phase (`trace --stats`, `bench`'s build
//! rows).

use std::time::Duration;

/// A phase of the build, in the order the phases run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    Filter,
    Ploc,
    Reinsertion,
    LeafCollapse,
    Layout,
    Blocks,
    Wide,
}

/// Wall time of each phase of a build, in the order they run; summed over the parts of a
/// build cut into parts ([`MAX_PART`](super::obvhs_tree::MAX_PART)). For the presets without a leaf collapse of ours
/// (`BuildQuality::collapse_cost` is `None`) obvhs runs its whole pipeline inside `ploc`;
/// `reinsertion` and `leaf_collapse` stay zero, and its tree's conversion counts to
/// `layout`. The phases account for all of [`Bvh::build_time`](super::bvh::Bvh::build_time) but the joins of a cut
/// build's parts (a few median nodes) and the moves between phases.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BuildPhases {
    /// Dropping the triangles that can never be hit ([`has_area`](super::bvh::has_area), non-finite vertices).
    pub filter: Duration,
    /// obvhs' PLOC build over the triangles' boxes, and the median cuts of a large input.
    pub ploc: Duration,
    /// obvhs' reinsertion optimiser.
    pub reinsertion: Duration,
    /// Our SAH leaf collapse into leaves of whole blocks (`collapse_leaves`).
    pub leaf_collapse: Duration,
    /// The depth check and the depth-first node order.
    pub layout: Duration,
    /// The triangles copied into SoA blocks in leaf order.
    pub blocks: Duration,
    /// The 8-wide tree of the single-ray kernels, collapsed from the BVH2; filled in by
    /// the native intersector, zero for a bare [`Bvh`](super::bvh::Bvh).
    pub wide: Duration,
    /// The process's peak resident bytes (`getrusage`'s `ru_maxrss`, which never falls)
    /// when the build began, and by the end of each phase, in build order (the highest of
    /// a phase's parts; 0 for a phase that did not run).
    pub peak_start: u64,
    pub peak_after: [u64; 7],
}

/// As an object of seconds per phase, in build order (`{"filter": 0.008, "ploc": …}`).
impl serde::Serialize for BuildPhases {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let phases = self.seconds();
        let mut m = s.serialize_map(Some(phases.len()))?;
        for (k, v) in phases {
            m.serialize_entry(k, &v)?;
        }
        m.end()
    }
}

impl BuildPhases {
    /// The record of a build that begins now: its start's peak resident memory.
    pub fn start() -> Self {
        BuildPhases {
            peak_start: crate::pool::peak_resident_bytes(),
            ..Default::default()
        }
    }

    /// Adds `d` to `phase`'s time and records the peak resident memory at its end.
    pub fn add(&mut self, phase: Phase, d: Duration) {
        let slot = match phase {
            Phase::Filter => &mut self.filter,
            Phase::Ploc => &mut self.ploc,
            Phase::Reinsertion => &mut self.reinsertion,
            Phase::LeafCollapse => &mut self.leaf_collapse,
            Phase::Layout => &mut self.layout,
            Phase::Blocks => &mut self.blocks,
            Phase::Wide => &mut self.wide,
        };
        *slot += d;
        let k = phase as usize;
        self.peak_after[k] = self.peak_after[k].max(crate::pool::peak_resident_bytes());
    }

    /// Folds in the parts of a cut build that ran as one parallel loop of `wall` time:
    /// side by side on several threads, one after another on one. The parts' phase times
    /// are scaled by one factor so that they sum to at most `wall` (each phase keeps its
    /// share of the parts' work), and each phase keeps the highest peak.
    pub fn join(&mut self, parts: &[&BuildPhases], wall: Duration) {
        let work: f64 = parts.iter().map(|p| p.total().as_secs_f64()).sum();
        let f = if work > 0.0 {
            (wall.as_secs_f64() / work).min(1.0)
        } else {
            0.0
        };
        let sum = |get: fn(&BuildPhases) -> Duration| -> Duration {
            parts.iter().map(|p| get(p)).sum::<Duration>().mul_f64(f)
        };
        self.filter += sum(|p| p.filter);
        self.ploc += sum(|p| p.ploc);
        self.reinsertion += sum(|p| p.reinsertion);
        self.leaf_collapse += sum(|p| p.leaf_collapse);
        self.layout += sum(|p| p.layout);
        self.blocks += sum(|p| p.blocks);
        self.wide += sum(|p| p.wide);
        for p in parts {
            for k in 0..7 {
                self.peak_after[k] = self.peak_after[k].max(p.peak_after[k]);
            }
        }
    }

    /// How far each phase raised the process's peak resident memory, in bytes, in build
    /// order: its peak at the end over the highest before it (the start's, or an earlier
    /// phase's). A cut build's phases repeat per part, so a phase is charged the rise of
    /// its highest part. Where the peak of a `trace` is set, and by how much.
    pub fn peak_growth(&self) -> [(&'static str, u64); 7] {
        let names = self.seconds().map(|(k, _)| k);
        let mut before = self.peak_start;
        std::array::from_fn(|i| {
            let after = self.peak_after[i];
            let rise = after.saturating_sub(before);
            before = before.max(after);
            (names[i], rise)
        })
    }

    /// The highest peak resident memory the build reached, in bytes.
    pub fn peak(&self) -> u64 {
        self.peak_after
            .iter()
            .copied()
            .fold(self.peak_start, u64::max)
    }

    /// The memory record as JSON: `{"start_mb": …, "peak_mb": …, "growth_mb": {phase: …}}`
    /// (MB = 10⁶ bytes).
    pub fn memory_json(&self) -> serde_json::Value {
        let mb = |b: u64| b as f64 / 1e6;
        let growth: serde_json::Map<String, serde_json::Value> = self
            .peak_growth()
            .iter()
            .map(|&(k, b)| (k.to_string(), mb(b).into()))
            .collect();
        serde_json::json!({
            "start_mb": mb(self.peak_start),
            "peak_mb": mb(self.peak()),
            "growth_mb": growth,
        })
    }

    /// One line: the peak at the start, each phase's rise of it, the build's peak.
    pub fn memory_line(&self) -> String {
        let parts: Vec<String> = self
            .peak_growth()
            .iter()
            .map(|&(k, b)| format!("{k} +{:.1}", b as f64 / 1e6))
            .collect();
        format!(
            "build memory (peak resident, MB): {:.1} at the start, {}; {:.1} at the end",
            self.peak_start as f64 / 1e6,
            parts.join(", "),
            self.peak() as f64 / 1e6
        )
    }

    /// The phases as (name, seconds), in build order.
    pub fn seconds(&self) -> [(&'static str, f64); 7] {
        [
            ("filter", self.filter),
            ("ploc", self.ploc),
            ("reinsertion", self.reinsertion),
            ("leaf_collapse", self.leaf_collapse),
            ("layout", self.layout),
            ("blocks", self.blocks),
            ("wide", self.wide),
        ]
        .map(|(k, d)| (k, d.as_secs_f64()))
    }

    /// Sum of the phases.
    pub fn total(&self) -> Duration {
        self.filter
            + self.ploc
            + self.reinsertion
            + self.leaf_collapse
            + self.layout
            + self.blocks
            + self.wide
    }

    /// One line for people who profile: each phase's time and share of the sum.
    pub fn line(&self) -> String {
        let total = self.total().as_secs_f64().max(1e-12);
        let parts: Vec<String> = self
            .seconds()
            .iter()
            .map(|(k, s)| format!("{k} {s:.3} s ({:.0} %)", 100.0 * s / total))
            .collect();
        format!("build phases: {}", parts.join(", "))
    }
}
