//! obvhs' build presets, as this crate tunes them.

use obvhs::BvhBuildParams;

/// Build quality presets of obvhs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize)]
pub enum BuildQuality {
    /// obvhs' fast preset, the default: it builds faster than the medium one and traces as
    /// fast (docs/PERFORMANCE.md, "Build presets").
    #[default]
    Fast,
    Medium,
    High,
}

impl BuildQuality {
    pub(crate) fn params(self) -> BvhBuildParams {
        match self {
            // obvhs' fast preset, leaves merged as if a node visit cost 6 triangle tests
            // (the preset says 3): a leaf is one 8-row block, tested in one `f32x8` test by
            // a single ray, so fuller leaves cost single rays nothing (docs/PERFORMANCE.md,
            // "Leaf size").
            BuildQuality::Fast => BvhBuildParams {
                collapse_traversal_cost: 6.0,
                ..BvhBuildParams::fast_build()
            },
            // obvhs' medium preset with lighter reinsertion (0.05 → 0.02 of the nodes) and
            // none after the leaf collapse: a faster build, the same traversal counters.
            BuildQuality::Medium => BvhBuildParams {
                reinsertion_batch_ratio: 0.02,
                post_collapse_reinsertion_batch_ratio_multiplier: 0.0,
                ..BvhBuildParams::medium_build()
            },
            BuildQuality::High => BvhBuildParams::slow_build(),
        }
    }

    /// The leaf-merge cost of [`collapse_leaves`], for the presets whose obvhs pipeline ends
    /// with the leaf collapse (no reinsertion after it); `None`: obvhs builds it all.
    pub(crate) fn collapse_cost(self) -> Option<f32> {
        let p = self.params();
        (!p.pre_split && p.post_collapse_reinsertion_batch_ratio_multiplier == 0.0)
            .then_some(p.collapse_traversal_cost)
    }
}
