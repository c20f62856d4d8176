//! The BVH build: the triangles that can be hit kept, obvhs' tree over them
//! ([`super::obvhs_tree`]), our leaf collapse ([`super::collapse`]), the depth-first layout
//! ([`super::nodes`]) and the triangle blocks ([`super::blocks`]), phase by phase.

use glam::Vec3;
use rayon::prelude::*;
use std::time::{Duration, Instant};

use super::blocks::TriangleSoa;
use super::median::median_build;
use super::nodes::{laid_out, node_of, EMPTY_BOX};
pub use super::nodes::{Node, Nodes, MAX_DEPTH};
use super::obvhs_tree::obvhs_tree;
pub use super::obvhs_tree::MAX_PART;
use super::parts::cut_build;
pub use super::phases::BuildPhases;
use super::phases::Phase;
pub use super::quality::BuildQuality;
use super::source::Triangles;

/// The acceleration structure: nodes, and the triangles in leaf order.
#[derive(Clone, Debug)]
pub struct Bvh {
    pub nodes: Nodes,
    pub tris: TriangleSoa,
    pub depth: usize,
    /// Wall time of the whole [`Bvh::build`].
    pub build_time: Duration,
    /// Where that time went, phase by phase.
    pub phases: BuildPhases,
}

/// Errors of the build.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    #[error("BVH is {0} levels deep, more than the traversal stack holds ({MAX_DEPTH}); the mesh is likely degenerate (many coincident triangles)")]
    TooDeep(usize),
}

/// Whether a triangle of finite f32 vertices has non-zero area, decided exactly: the
/// edge differences are exact in f64 (24-bit significands, so for all but extreme exponent
/// spreads), each cross-product term is a product of two of them (at most 50 bits, exact),
/// and the difference of two doubles is zero only when they are equal.
#[must_use]
pub fn has_area(t: &[Vec3; 3]) -> bool {
    let d = |a: Vec3, b: Vec3| {
        [
            (a.x as f64) - (b.x as f64),
            (a.y as f64) - (b.y as f64),
            (a.z as f64) - (b.z as f64),
        ]
    };
    let (e1, e2) = (d(t[1], t[0]), d(t[2], t[0]));
    let c = [
        e1[1] * e2[2] - e1[2] * e2[1],
        e1[2] * e2[0] - e1[0] * e2[2],
        e1[0] * e2[1] - e1[1] * e2[0],
    ];
    c.iter().any(|&x| x != 0.0)
}

impl Bvh {
    /// Builds over `tris`. Triangles that can never be hit are left out of the tree (their
    /// prim ids are never reported), as Embree leaves them out: those with a non-finite
    /// coordinate, and those of exactly zero area ([`has_area`]), which the sheared f32
    /// test could otherwise "hit" through rounding (a ray along a collinear triangle's line
    /// once hit it at t = 2e-9).
    pub fn build(tris: &[[Vec3; 3]], quality: BuildQuality) -> Result<Bvh, BuildError> {
        Self::build_from(tris, quality)
    }

    /// [`Bvh::build`] over any [`Triangles`], e.g. an indexed mesh read in place.
    pub fn build_from<T: Triangles + ?Sized>(
        tris: &T,
        quality: BuildQuality,
    ) -> Result<Bvh, BuildError> {
        Self::build_in_parts(tris, quality, MAX_PART)
    }

    /// [`Bvh::build`] with obvhs builds of at most `max_part` triangles ([`MAX_PART`]).
    fn build_in_parts<T: Triangles + ?Sized>(
        tris: &T,
        quality: BuildQuality,
        max_part: usize,
    ) -> Result<Bvh, BuildError> {
        let start = Instant::now();
        let mut phases = BuildPhases::start();
        let mut keep: Vec<u32> = (0..tris.len() as u32)
            .into_par_iter()
            .filter(|&i| {
                let t = &tris.tri(i as usize);
                t.iter().all(|p| p.is_finite()) && has_area(t)
            })
            .collect();
        phases.add(Phase::Filter, start.elapsed());
        if keep.is_empty() {
            let (nodes, _, _) = laid_out(&[EMPTY_BOX]).expect("a lone root is one level");
            return Ok(Bvh {
                nodes,
                tris: TriangleSoa::default(),
                depth: 1,
                build_time: start.elapsed(),
                phases,
            });
        }
        let (nodes, mut order) = match quality.collapse_cost() {
            Some(cost) => cut_build(tris, &mut keep, (quality, cost, max_part), &mut phases),
            None => {
                let b = obvhs_tree(tris, &keep, quality, &mut phases);
                let tc = Instant::now();
                let order = b
                    .primitive_indices
                    .iter()
                    .map(|&p| keep[p as usize])
                    .collect();
                let nodes = b.nodes.iter().map(node_of).collect();
                phases.add(Phase::Layout, tc.elapsed());
                (nodes, order)
            }
        };
        let tl = Instant::now();
        let laid = laid_out(&nodes);
        // What the blocks phase does not read is freed before it: the peak of a build is
        // there, with the blocks (1 M triangles: the tree before layout 11 MB, `keep`
        // 4 MB; docs/PERFORMANCE.md, sixteenth session, "Memory at every size").
        drop(nodes);
        let (nodes, leaves, depth) = match laid {
            Ok(laid) => {
                drop(keep);
                laid
            }
            Err(_) => {
                // PLOC chains coincident primitives; a median split bounds the depth by
                // log2 n.
                order = keep;
                let median = median_build(tris, &mut order);
                laid_out(&median).map_err(BuildError::TooDeep)?
            }
        };
        phases.add(Phase::Layout, tl.elapsed());
        let tb = Instant::now();
        let leaves: Vec<&[u32]> = leaves
            .into_iter()
            .map(|(first, count)| &order[first as usize..(first + count) as usize])
            .collect();
        let soa = TriangleSoa::from_leaves(tris, &leaves);
        phases.add(Phase::Blocks, tb.elapsed());
        Ok(Bvh {
            nodes,
            tris: soa,
            depth,
            build_time: start.elapsed(),
            phases,
        })
    }

    /// Sum over nodes of their surface area relative to the root's, weighted as a SAH cost
    /// (1 per inner node visit, 1 per triangle test): a build-quality figure for reports.
    pub fn sah_cost(&self) -> f64 {
        let area = |n: &Node| {
            if n.min[0] > n.max[0] {
                return 0.0; // the pad node, or an empty tree
            }
            let d = Vec3::from(n.max) - Vec3::from(n.min);
            (d.x * d.y + d.y * d.z + d.z * d.x).max(0.0) as f64
        };
        let root = area(&self.nodes[0]).max(f64::MIN_POSITIVE);
        self.nodes
            .iter()
            .map(|n| {
                if n.is_leaf() {
                    area(n) * n.count as f64
                } else {
                    area(n)
                }
            })
            .sum::<f64>()
            / root
    }
}

#[cfg(test)]
#[path = "bvh_tests.rs"]
mod tests;
