//! BVH construction with `obvhs` (PLOC + reinsertion) and conversion into our node layout.

use glam::{Vec3, Vec3A};
use obvhs::{bvh2::builder::build_bvh2_from_tris, triangle::Triangle, BvhBuildParams};
use rayon::prelude::*;
use std::time::{Duration, Instant};

use crate::accel::build::blocks::{TriangleSoa, BLOCK};

/// Deepest tree the fixed-size traversal stacks accept.
pub const MAX_DEPTH: usize = 250;

/// A BVH2 node, 32 bytes. Inner nodes (`count == 0`) have their two children at `first` and
/// `first + 1`; leaves cover SoA rows `first .. first + count`.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(32))]
pub struct Node {
    pub min: [f32; 3],
    pub first: u32,
    pub max: [f32; 3],
    pub count: u32,
}

impl Node {
    #[inline(always)]
    pub fn is_leaf(&self) -> bool {
        self.count > 0
    }
}

/// Two sibling nodes: one 64-byte cache line.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(64))]
struct NodePair([Node; 2]);

/// The BVH2 nodes in 64-byte-aligned storage, read as a `[Node]` slice.
///
/// Invariant: node 0 is the root and node 1 an unused pad, so that every sibling pair
/// `(first, first + 1)` starts at an even index and shares one cache line. (obvhs puts
/// pairs at odd indices: every child-box fetch of a walk then touched two lines.)
#[derive(Clone, Debug, Default)]
pub struct Nodes {
    pairs: Vec<NodePair>,
    len: usize,
}

impl Nodes {
    /// Stores a tree whose root is node 0 and whose sibling pairs start at odd indices
    /// (obvhs' layout, and [`median_build`]'s): a pad goes in after the root, and every
    /// inner node's `first` moves up by one.
    fn pair_aligned(mut nodes: Vec<Node>) -> Nodes {
        // A lone root (a leaf, or the empty tree's empty box) has no children to move.
        if nodes.len() > 1 {
            for n in nodes.iter_mut().filter(|n| !n.is_leaf()) {
                debug_assert!(n.first % 2 == 1, "sibling pairs start at odd indices");
                n.first += 1;
            }
        }
        let pad = Node {
            min: [f32::INFINITY; 3],
            max: [f32::NEG_INFINITY; 3],
            first: 0,
            count: 0,
        };
        nodes.insert(1.min(nodes.len()), pad);
        let len = nodes.len();
        let pairs = nodes
            .chunks(2)
            .map(|c| NodePair([c[0], c.get(1).copied().unwrap_or_default()]))
            .collect();
        Nodes { pairs, len }
    }
}

impl std::ops::Deref for Nodes {
    type Target = [Node];
    fn deref(&self) -> &[Node] {
        // SAFETY: NodePair is repr(C) over [Node; 2] and 64 bytes (two 32-byte nodes, no
        // padding), so the buffer of `pairs` holds 2·pairs.len() consecutive, initialised
        // Nodes, and len <= 2·pairs.len() by construction.
        unsafe { std::slice::from_raw_parts(self.pairs.as_ptr() as *const Node, self.len) }
    }
}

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
    fn params(self) -> BvhBuildParams {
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
}

/// The acceleration structure: nodes, and the triangles in leaf order.
#[derive(Clone, Debug)]
pub struct Bvh {
    pub nodes: Nodes,
    pub tris: TriangleSoa,
    pub depth: usize,
    /// Wall time of the obvhs build proper.
    pub build_time: Duration,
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
        let start = Instant::now();
        let keep: Vec<u32> = (0..tris.len() as u32)
            .into_par_iter()
            .filter(|&i| {
                let t = &tris[i as usize];
                t.iter().all(|p| p.is_finite()) && has_area(t)
            })
            .collect();
        if keep.is_empty() {
            return Ok(Bvh {
                nodes: Nodes::pair_aligned(vec![Node {
                    min: [f32::INFINITY; 3],
                    max: [f32::NEG_INFINITY; 3],
                    first: 0,
                    count: 0,
                }]),
                tris: TriangleSoa::default(),
                depth: 1,
                build_time: start.elapsed(),
            });
        }
        let input: Vec<Triangle> = keep
            .par_iter()
            .map(|&i| {
                let t = &tris[i as usize];
                Triangle {
                    v0: Vec3A::from(t[0]),
                    v1: Vec3A::from(t[1]),
                    v2: Vec3A::from(t[2]),
                }
            })
            .collect();
        let mut core = Duration::ZERO;
        let b = build_bvh2_from_tris(&input, quality.params(), &mut core);
        let mut order: Vec<u32> = b
            .primitive_indices
            .iter()
            .map(|&p| keep[p as usize])
            .collect();
        let mut nodes: Vec<Node> = b
            .nodes
            .iter()
            .map(|n| Node {
                min: n.aabb.min.to_array(),
                max: n.aabb.max.to_array(),
                first: n.first_index,
                count: n.prim_count,
            })
            .collect();
        let mut depth = tree_depth(&nodes);
        if depth > MAX_DEPTH {
            // PLOC chains coincident primitives; a median split bounds the depth by log2 n.
            order = keep.clone();
            nodes = median_build(tris, &mut order);
            depth = tree_depth(&nodes);
            if depth > MAX_DEPTH {
                return Err(BuildError::TooDeep(depth));
            }
        }
        let mut nodes = depth_first(&nodes);
        // One block per leaf, leaves renumbered to their block's first row, in depth-first
        // order so that a subtree's leaves lie together in memory.
        let mut leaves = Vec::new();
        let (mut stack, lone_root) = (vec![0usize], nodes.len() == 1);
        while let Some(i) = stack.pop() {
            let n = &mut nodes[i];
            if n.is_leaf() {
                leaves.push(&order[n.first as usize..(n.first + n.count) as usize]);
                n.first = ((leaves.len() - 1) * BLOCK) as u32;
            } else if !lone_root {
                stack.push(n.first as usize + 1);
                stack.push(n.first as usize);
            }
        }
        let soa = TriangleSoa::from_leaves(tris, &leaves);
        let nodes = Nodes::pair_aligned(nodes);
        Ok(Bvh {
            nodes,
            tris: soa,
            depth,
            build_time: start.elapsed(),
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

/// The tree re-laid in depth-first order (left subtree first), sibling pairs kept together
/// from index 1 on: a subtree's nodes lie together in memory. Leaves keep their `first`.
fn depth_first(nodes: &[Node]) -> Vec<Node> {
    let mut out = Vec::with_capacity(nodes.len());
    out.push(nodes[0]);
    let mut stack = vec![(0usize, 0usize)]; // (old index, new index)
    while let Some((o, n)) = stack.pop() {
        if nodes[o].is_leaf() || nodes.len() == 1 {
            continue;
        }
        let (f, nf) = (nodes[o].first as usize, out.len());
        out.extend_from_slice(&nodes[f..f + 2]);
        out[n].first = nf as u32;
        stack.push((f + 1, nf + 1));
        stack.push((f, nf));
    }
    out
}

/// Top-down build splitting at the centroid median of the widest axis (ties broken by
/// index), leaves of at most 4. Used only when the PLOC tree is too deep.
fn median_build(tris: &[[Vec3; 3]], order: &mut [u32]) -> Vec<Node> {
    let mut nodes = vec![Node::default()];
    let mut work = vec![(0usize, 0usize, order.len())];
    while let Some((ni, lo, hi)) = work.pop() {
        let mut mn = Vec3::INFINITY;
        let mut mx = Vec3::NEG_INFINITY;
        let (mut cmn, mut cmx) = (Vec3::INFINITY, Vec3::NEG_INFINITY);
        for &i in &order[lo..hi] {
            let t = &tris[i as usize];
            for p in t {
                mn = mn.min(*p);
                mx = mx.max(*p);
            }
            let c = (t[0] + t[1] + t[2]) / 3.0;
            cmn = cmn.min(c);
            cmx = cmx.max(c);
        }
        if hi - lo <= 4 {
            nodes[ni] = Node {
                min: mn.to_array(),
                max: mx.to_array(),
                first: lo as u32,
                count: (hi - lo) as u32,
            };
            continue;
        }
        let axis = (cmx - cmn).max_position();
        let key = |i: &u32| {
            let t = &tris[*i as usize];
            (t[0][axis] + t[1][axis] + t[2][axis], *i)
        };
        order[lo..hi].sort_by(|a, b| {
            key(a)
                .partial_cmp(&key(b))
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        let mid = (lo + hi) / 2;
        let first = nodes.len();
        nodes.push(Node::default());
        nodes.push(Node::default());
        nodes[ni] = Node {
            min: mn.to_array(),
            max: mx.to_array(),
            first: first as u32,
            count: 0,
        };
        work.push((first, lo, mid));
        work.push((first + 1, mid, hi));
    }
    nodes
}

fn tree_depth(nodes: &[Node]) -> usize {
    let mut max = 0;
    let mut stack = vec![(0usize, 1usize)];
    while let Some((i, d)) = stack.pop() {
        max = max.max(d);
        let n = &nodes[i];
        if !n.is_leaf() && d <= MAX_DEPTH {
            stack.push((n.first as usize, d + 1));
            stack.push((n.first as usize + 1, d + 1));
        }
    }
    max
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_area_triangles_are_told_exactly_and_left_out() {
        let v = Vec3::new;
        // Collinear (exactly: dyadic steps), a repeated vertex, a point: zero area. A sliver
        // one ulp off its line: area.
        let a = v(3.0, -1.0, 7.0);
        let d = v(0.375, 1.25, -2.5);
        let zero = [[a, a + d, a + d * 4.0], [a, a, v(1.0, 2.0, 3.0)], [a, a, a]];
        for t in &zero {
            assert!(!has_area(t), "{t:?}");
        }
        let off = v(
            f32::from_bits((a.x + d.x * 4.0).to_bits() + 1),
            (a + d * 4.0).y,
            (a + d * 4.0).z,
        );
        assert!(has_area(&[a, a + d, off]));
        assert!(has_area(&[
            v(0.0, 0.0, 0.0),
            v(1.0, 0.0, 0.0),
            v(0.0, 1.0, 0.0)
        ]));
        let mut tris = zero.to_vec();
        tris.push([v(0.0, 0.0, 0.0), v(1.0, 0.0, 0.0), v(0.0, 1.0, 0.0)]);
        let b = Bvh::build(&tris, BuildQuality::default()).unwrap();
        assert_eq!(
            b.tris.len(),
            1,
            "only the triangle with area is in the tree"
        );
        assert_eq!(b.tris.prim[0], 3, "and it keeps its input index");
    }

    fn soup(n: usize) -> Vec<[Vec3; 3]> {
        let mut r = crate::math::rng::SplitMix(3);
        (0..n)
            .map(|_| {
                let c = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 10.0;
                let mut p = || c + Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 0.3;
                [p(), p(), p()]
            })
            .collect()
    }

    #[test]
    fn nodes_and_blocks_lie_in_depth_first_order() {
        let tris = soup(3000);
        let bvh = Bvh::build(&tris, BuildQuality::default()).unwrap();
        // Left-first preorder: each sibling pair sits right after the previous one, and the
        // leaves take blocks 0, 1, 2, ... in the same order.
        let (mut pairs, mut leaves) = (Vec::new(), Vec::new());
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            let n = bvh.nodes[i];
            if n.is_leaf() {
                leaves.push(n.first as usize);
            } else {
                pairs.push(n.first as usize);
                stack.push(n.first as usize + 1);
                stack.push(n.first as usize);
            }
        }
        assert!(pairs.len() > 100);
        assert!(pairs.iter().enumerate().all(|(k, &f)| f == 2 + 2 * k));
        assert!(leaves.iter().enumerate().all(|(k, &f)| f == k * BLOCK));
    }

    #[test]
    fn every_triangle_is_in_exactly_one_leaf_inside_its_box() {
        let tris = soup(3000);
        let bvh = Bvh::build(&tris, BuildQuality::Medium).unwrap();
        let mut seen = vec![0u32; tris.len()];
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            let n = bvh.nodes[i];
            if n.is_leaf() {
                for r in n.first..n.first + n.count {
                    let id = bvh.tris.prim[r as usize] as usize;
                    seen[id] += 1;
                    for p in tris[id] {
                        for a in 0..3 {
                            assert!(n.min[a] <= p[a] && p[a] <= n.max[a]);
                        }
                    }
                }
            } else {
                stack.push(n.first as usize);
                stack.push(n.first as usize + 1);
            }
        }
        assert!(seen.iter().all(|&c| c == 1));
        let sah = bvh.sah_cost();
        assert!(sah.is_finite() && sah >= 1.0, "SAH cost {sah}");
        assert!(bvh.depth < 64, "depth {}", bvh.depth);
    }

    #[test]
    fn sibling_pairs_share_a_cache_line() {
        for tris in [soup(3000), soup(1)] {
            let bvh = Bvh::build(&tris, BuildQuality::Medium).unwrap();
            assert_eq!(bvh.nodes.as_ptr() as usize % 64, 0);
            assert!(!bvh.nodes[0].is_leaf() || bvh.nodes.len() <= 2);
            for n in bvh.nodes.iter().filter(|n| !n.is_leaf() && n.first != 0) {
                assert_eq!(n.first % 2, 0, "pair at an odd index");
            }
        }
    }

    /// The parallel PLOC build gives the same tree whatever the thread count, so renders
    /// are bit-identical on any machine.
    #[test]
    fn build_is_deterministic_across_thread_counts() {
        let tris = soup(20_000);
        let build = |t: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
                .install(|| Bvh::build(&tris, BuildQuality::Medium).unwrap())
        };
        let (a, b, c) = (build(1), build(2), build(2));
        for o in [&b, &c] {
            assert_eq!(a.tris.prim, o.tris.prim);
            assert_eq!(a.nodes.len(), o.nodes.len());
            assert!(a
                .nodes
                .iter()
                .zip(o.nodes.iter())
                .all(|(x, y)| x.min == y.min
                    && x.max == y.max
                    && x.first == y.first
                    && x.count == y.count));
        }
    }

    #[test]
    fn non_finite_and_degenerate_triangles_do_not_break_the_build() {
        let mut tris = soup(100);
        tris.push([Vec3::splat(f32::NAN), Vec3::ZERO, Vec3::ONE]);
        tris.push([Vec3::ONE; 3]);
        tris.extend(std::iter::repeat_n([Vec3::ZERO, Vec3::X, Vec3::Y], 500));
        let bvh = Bvh::build(&tris, BuildQuality::Medium).unwrap();
        // The NaN triangle and the point are left out; the 500 coincident copies stay.
        assert_eq!(bvh.tris.len(), tris.len() - 2);
        assert!(!bvh.tris.prim.contains(&100) && !bvh.tris.prim.contains(&101));
    }
}
