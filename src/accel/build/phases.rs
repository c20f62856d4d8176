//! Where a build's time goes, phase by phase (`trace --stats`, `bench`'s build rows).

use std::time::Duration;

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
