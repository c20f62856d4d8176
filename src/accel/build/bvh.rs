//! BVH construction with `obvhs` (PLOC + reinsertion) and conversion into our node layout.

use glam::{Vec3, Vec3A};
use obvhs::aabb::Aabb;
use obvhs::bvh2::{builder::build_bvh2_from_tris, reinsertion::ReinsertionOptimizer, Bvh2};
use obvhs::{ploc::PlocBuilder, triangle::Triangle, BvhBuildParams};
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
/// `(first, first + 1)` starts at an even index and shares one cache line (obvhs puts
/// pairs at odd indices: every child-box fetch of a walk then touched two lines); and the
/// layout is depth first, every inner node's pair after it, so a sweep down the indices
/// meets children before parents. `laid_out` is the one constructor.
#[derive(Clone, Debug, Default)]
pub struct Nodes {
    pairs: Vec<NodePair>,
    len: usize,
}

/// An inverted box that no ray meets and no node points to: the pad after the root, and
/// the root of the empty tree.
const EMPTY_BOX: Node = Node {
    min: [f32::INFINITY; 3],
    max: [f32::NEG_INFINITY; 3],
    first: 0,
    count: 0,
};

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

    /// The leaf-merge cost of [`collapse_leaves`], for the presets whose obvhs pipeline ends
    /// with the leaf collapse (no reinsertion after it); `None`: obvhs builds it all.
    fn collapse_cost(self) -> Option<f32> {
        let p = self.params();
        (!p.pre_split && p.post_collapse_reinsertion_batch_ratio_multiplier == 0.0)
            .then_some(p.collapse_traversal_cost)
    }
}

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

/// Wall time of each phase of a build, in the order they run; summed over the parts of a
/// build cut into parts ([`MAX_PART`]). For the presets without a leaf collapse of ours
/// (`BuildQuality::collapse_cost` is `None`) obvhs runs its whole pipeline inside `ploc`;
/// `reinsertion` and `leaf_collapse` stay zero, and its tree's conversion counts to
/// `layout`. The phases account for all of [`Bvh::build_time`] but the joins of a cut
/// build's parts (a few median nodes) and the moves between phases.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BuildPhases {
    /// Dropping the triangles that can never be hit ([`has_area`], non-finite vertices).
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
    /// the native intersector, zero for a bare [`Bvh`].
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
        Self::build_in_parts(tris, quality, MAX_PART)
    }

    /// [`Bvh::build`] with obvhs builds of at most `max_part` triangles ([`MAX_PART`]).
    fn build_in_parts(
        tris: &[[Vec3; 3]],
        quality: BuildQuality,
        max_part: usize,
    ) -> Result<Bvh, BuildError> {
        let start = Instant::now();
        let mut phases = BuildPhases::default();
        let mut keep: Vec<u32> = (0..tris.len() as u32)
            .into_par_iter()
            .filter(|&i| {
                let t = &tris[i as usize];
                t.iter().all(|p| p.is_finite()) && has_area(t)
            })
            .collect();
        phases.filter = start.elapsed();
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
            Some(cost) => {
                let (mut nodes, mut order) =
                    (vec![Node::default()], Vec::with_capacity(keep.len()));
                nodes[0] = part_tree(
                    tris,
                    &mut keep,
                    (quality, cost, max_part),
                    (&mut nodes, &mut order),
                    &mut phases,
                );
                (nodes, order)
            }
            None => {
                let b = obvhs_tree(tris, &keep, quality, &mut phases);
                let tc = Instant::now();
                let order = b
                    .primitive_indices
                    .iter()
                    .map(|&p| keep[p as usize])
                    .collect();
                let nodes = b.nodes.iter().map(node_of).collect();
                phases.layout += tc.elapsed();
                (nodes, order)
            }
        };
        let tl = Instant::now();
        let (nodes, leaves, depth) = match laid_out(&nodes) {
            Ok(laid) => laid,
            Err(_) => {
                // PLOC chains coincident primitives; a median split bounds the depth by
                // log2 n.
                order = keep.clone();
                let median = median_build(tris, &mut order);
                laid_out(&median).map_err(BuildError::TooDeep)?
            }
        };
        phases.layout += tl.elapsed();
        let tb = Instant::now();
        let leaves: Vec<&[u32]> = leaves
            .iter()
            .map(|&(first, count)| &order[first as usize..(first + count) as usize])
            .collect();
        let soa = TriangleSoa::from_leaves(tris, &leaves);
        phases.blocks = tb.elapsed();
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

/// The obvhs tree over the kept triangles: for the presets of [`BuildQuality::collapse_cost`],
/// PLOC over the triangles' boxes and reinsertion, leaves of one triangle, left for
/// [`collapse_leaves`]; otherwise obvhs' whole pipeline (pre-splits, collapse, reinsertion).
/// Primitive indices count into `keep`.
fn obvhs_tree(
    tris: &[[Vec3; 3]],
    keep: &[u32],
    quality: BuildQuality,
    phases: &mut BuildPhases,
) -> Bvh2 {
    let start = Instant::now();
    let p = quality.params();
    let corner = |i: u32| tris[i as usize].map(Vec3A::from);
    if quality.collapse_cost().is_none() {
        let input: Vec<Triangle> = keep
            .par_iter()
            .map(|&i| {
                let [v0, v1, v2] = corner(i);
                Triangle { v0, v1, v2 }
            })
            .collect();
        let mut core = Duration::ZERO;
        let b = build_bvh2_from_tris(&input, p, &mut core);
        phases.ploc += start.elapsed();
        return b;
    }
    // Boxes, not triangles: PLOC reads nothing else, and they take 32 bytes, not 48.
    let boxes: Vec<Aabb> = keep
        .par_iter()
        .map(|&i| Aabb::from_points(&corner(i)))
        .collect();
    let mut b = PlocBuilder::with_capacity(boxes.len()).build(
        p.ploc_search_distance,
        &boxes,
        (0..boxes.len() as u32).collect(),
        p.sort_precision,
        p.search_depth_threshold,
    );
    drop(boxes);
    phases.ploc += start.elapsed();
    let tr = Instant::now();
    ReinsertionOptimizer::default().run(&mut b, p.reinsertion_batch_ratio, None);
    phases.reinsertion += tr.elapsed();
    b
}

fn node_of(n: &obvhs::bvh2::node::Bvh2Node) -> Node {
    Node {
        min: n.aabb().min.to_array(),
        max: n.aabb().max.to_array(),
        first: n.first_index,
        count: n.prim_count,
    }
}

/// Most triangles one obvhs build takes at a time. PLOC holds about 180 bytes per
/// triangle while it runs (boxes, two node lists, Morton codes, the tree), so a larger
/// input is first cut into parts of at most this many at centroid medians, each part built
/// and collapsed on its own, and the parts joined under median nodes: at 4.2 M triangles
/// four parts of 1.05 M. Inputs up to this size (the 1 M-triangle build among them) are one
/// part, the tree obvhs alone would give.
pub const MAX_PART: usize = 1 << 21;

/// The tree over `keep` (permuted in place) for a preset with a leaf collapse (`preset`:
/// the quality, its [`BuildQuality::collapse_cost`] and the part size, [`MAX_PART`]):
/// its root is returned, every other node appended to `out` (which holds the root slot
/// 0 and whole sibling pairs) and its triangles to `order`, as [`collapse_leaves`] lays
/// them out.
fn part_tree(
    tris: &[[Vec3; 3]],
    keep: &mut [u32],
    preset: (BuildQuality, f32, usize),
    (out, order): (&mut Vec<Node>, &mut Vec<u32>),
    phases: &mut BuildPhases,
) -> Node {
    let (quality, cost, max_part) = preset;
    if keep.len() <= max_part {
        let tree = obvhs_tree(tris, keep, quality, phases);
        let tc = Instant::now();
        let (nodes, part) = collapse_leaves(&tree, keep, cost);
        drop(tree);
        phases.leaf_collapse += tc.elapsed();
        return append_part(out, order, &nodes, &part);
    }
    let ts = Instant::now();
    let mid = split_part(tris, keep);
    phases.ploc += ts.elapsed();
    let (left, right) = keep.split_at_mut(mid);
    let pair = out.len();
    out.extend([Node::default(); 2]);
    let l = part_tree(tris, left, preset, (&mut *out, &mut *order), phases);
    let r = part_tree(tris, right, preset, (&mut *out, &mut *order), phases);
    (out[pair], out[pair + 1]) = (l, r);
    Node {
        min: Vec3::from(l.min).min(Vec3::from(r.min)).to_array(),
        max: Vec3::from(l.max).max(Vec3::from(r.max)).to_array(),
        first: pair as u32,
        count: 0,
    }
}

/// Bins of [`split_part`] per axis.
const BINS: usize = 32;

/// Reorders `keep` into two parts, `..mid` and `mid..`, and returns `mid`: the cheapest
/// cut by the SAH (`Aₗ·Nₗ + Aᵣ·Nᵣ`, boxes of the triangles) among [`BINS`] centroid bins
/// per axis, so that a large triangle (a floor under the teapot) is cut off by itself
/// rather than dragging a half of the mesh into a box its size. Deterministic: ties go to
/// the lower axis and bin; with all centroids in one bin, the index median.
fn split_part(tris: &[[Vec3; 3]], keep: &mut [u32]) -> usize {
    let centroid = |i: u32| (tris[i as usize][0] + tris[i as usize][1] + tris[i as usize][2]) / 3.0;
    let (lo, hi) = keep
        .iter()
        .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), &i| {
            let c = centroid(i);
            (lo.min(c), hi.max(c))
        });
    let scale = Vec3::splat(BINS as f32) / (hi - lo).max(Vec3::splat(f32::MIN_POSITIVE));
    let bin = |i: u32, axis: usize| {
        (((centroid(i)[axis] - lo[axis]) * scale[axis]) as usize).min(BINS - 1)
    };
    // Per axis and bin: triangle count and box.
    let mut bins = [[(0usize, Vec3::INFINITY, Vec3::NEG_INFINITY); BINS]; 3];
    for &i in keep.iter() {
        let t = &tris[i as usize];
        let (tlo, thi) = (t[0].min(t[1]).min(t[2]), t[0].max(t[1]).max(t[2]));
        for (axis, bins) in bins.iter_mut().enumerate() {
            let b = &mut bins[bin(i, axis)];
            *b = (b.0 + 1, b.1.min(tlo), b.2.max(thi));
        }
    }
    let area = |lo: Vec3, hi: Vec3| {
        let d = (hi - lo).max(Vec3::ZERO);
        d.x * d.y + d.y * d.z + d.z * d.x
    };
    let mut best = (f32::INFINITY, 0usize, 0usize); // (cost, axis, first bin of the right)
    for (axis, bins) in bins.iter().enumerate() {
        // Right-hand sweep first, then the left one meets it at every cut.
        let mut right = [(0usize, 0.0f32); BINS];
        let (mut n, mut blo, mut bhi) = (0, Vec3::INFINITY, Vec3::NEG_INFINITY);
        for k in (1..BINS).rev() {
            (n, blo, bhi) = (n + bins[k].0, blo.min(bins[k].1), bhi.max(bins[k].2));
            right[k] = (n, area(blo, bhi));
        }
        let (mut n, mut blo, mut bhi) = (0, Vec3::INFINITY, Vec3::NEG_INFINITY);
        for k in 1..BINS {
            (n, blo, bhi) = (
                n + bins[k - 1].0,
                blo.min(bins[k - 1].1),
                bhi.max(bins[k - 1].2),
            );
            let (nr, ar) = right[k];
            if n > 0 && nr > 0 {
                let cost = area(blo, bhi) * n as f32 + ar * nr as f32;
                if cost < best.0 {
                    best = (cost, axis, k);
                }
            }
        }
    }
    if best.0.is_finite() {
        let (axis, cut) = (best.1, best.2);
        let mut mid = 0;
        for j in 0..keep.len() {
            if bin(keep[j], axis) < cut {
                keep.swap(mid, j);
                mid += 1;
            }
        }
        return mid;
    }
    let mid = keep.len() / 2;
    keep.select_nth_unstable(mid);
    mid
}

/// Leaves of up to [`BLOCK`] triangles merged bottom-up by the SAH, in depth-first walks
/// over obvhs' tree: the rule of obvhs' leaf collapser (after Meister's `bvh`), without its
/// parent links, atomics, prefix sums and second copy of the tree (200 ms of a 1 M-triangle
/// build on one thread). A node whose children are both leaves becomes one leaf of their
/// `n = nₗ + nᵣ ≤ 8` triangles when `A·(n − c) ≤ Aₗ·nₗ + Aᵣ·nᵣ` (A: obvhs' half area, c:
/// the preset's traversal cost), so the tree is the one obvhs would give.
///
/// A walk meets obvhs' leaves left to right and appends their triangles (indices into
/// `tris`, through `keep`) to the returned order, so every subtree's triangles are one
/// range of it and a merged leaf is the union of its children's ranges. Returns the nodes
/// as obvhs lays them out (root 0, sibling pairs from index 1, children before parents;
/// a leaf's `first` counts into the order) and the order.
///
/// With more than one thread the tree is cut at depth [`CUT_DEPTH`]: the subtrees below
/// the cut are walked apart, spread over the threads, then joined by a walk of the nodes
/// above the cut. The result is the one walk's, node for node
/// (`collapse_cut_gives_the_one_walk_tree`), so the tree does not depend on the threads.
/// On two threads the cut took the collapse of the 1 M-triangle teapot from 0.062-0.085 s
/// to 0.042-0.058 s (four runs each); on one it cost 3-5 ms of copies, so one thread walks
/// the whole tree at once.
fn collapse_leaves(b: &Bvh2, keep: &[u32], cost: f32) -> (Vec<Node>, Vec<u32>) {
    let depth = if rayon::current_num_threads() > 1 {
        CUT_DEPTH
    } else {
        0
    };
    collapse_cut(b, keep, cost, depth)
}

/// Depth at which [`collapse_leaves`] cuts obvhs' tree on more than one thread: up to 256
/// subtrees, about 8 k obvhs nodes each at 1 M triangles, for rayon to balance.
const CUT_DEPTH: u32 = 8;

/// [`collapse_leaves`] with the cut at `depth` (0: one walk of the whole tree).
fn collapse_cut(b: &Bvh2, keep: &[u32], cost: f32, depth: u32) -> (Vec<Node>, Vec<u32>) {
    let roots = cut_roots(b, depth);
    if let [root] = roots[..] {
        return collapse_subtree(b, keep, cost, root, keep.len());
    }
    let parts: Vec<(Vec<Node>, Vec<u32>)> = roots
        .par_iter()
        .map(|&root| collapse_subtree(b, keep, cost, root, 0))
        .collect();
    // The walk above the cut, which meets the cut's subtrees in the order `cut_roots`
    // listed them and appends each one's nodes and triangles whole.
    let mut parts = parts.into_iter();
    let (mut out, mut order) = (vec![Node::default()], Vec::with_capacity(keep.len()));
    let mut done: Vec<Node> = Vec::new();
    let mut stack = vec![(0u32, false, 0u32)];
    while let Some((i, children_done, d)) = stack.pop() {
        let o = &b.nodes[i as usize];
        if d == depth || o.is_leaf() {
            let (nodes, part) = parts.next().expect("one part per root of the cut");
            done.push(append_part(&mut out, &mut order, &nodes, &part));
        } else if !children_done {
            stack.push((i, true, d));
            stack.push((o.first_index + 1, false, d + 1));
            stack.push((o.first_index, false, d + 1));
        } else {
            let (r, l) = (done.pop().unwrap(), done.pop().unwrap());
            done.push(join(&mut out, node_of(o), l, r, cost));
        }
    }
    debug_assert!(parts.next().is_none());
    out[0] = done.pop().unwrap();
    (out, order)
}

/// The roots of the subtrees below a cut of `b` at `depth`, left to right: the nodes at
/// that depth and the leaves above it.
fn cut_roots(b: &Bvh2, depth: u32) -> Vec<u32> {
    let (mut roots, mut walk) = (Vec::new(), vec![(0u32, 0u32)]);
    while let Some((i, d)) = walk.pop() {
        let o = &b.nodes[i as usize];
        if d == depth || o.is_leaf() {
            roots.push(i);
        } else {
            walk.push((o.first_index + 1, d + 1));
            walk.push((o.first_index, d + 1));
        }
    }
    roots
}

/// The collapse of the subtree under `root` in one depth-first walk: its nodes and order
/// as [`collapse_leaves`] returns them for a whole tree (`rows`: the order's capacity).
fn collapse_subtree(
    b: &Bvh2,
    keep: &[u32],
    cost: f32,
    root: u32,
    rows: usize,
) -> (Vec<Node>, Vec<u32>) {
    let mut out = vec![Node::default()]; // slot 0: the root, written last
    let mut order = Vec::with_capacity(rows);
    // Finished subtrees, each as its root node (a leaf, or an inner node whose pair is in
    // `out`); (obvhs node, children done) still to walk.
    let mut done: Vec<Node> = Vec::new();
    let mut walk = vec![(root, false)];
    while let Some((i, children_done)) = walk.pop() {
        let o = &b.nodes[i as usize];
        let mut node = node_of(o);
        if o.is_leaf() {
            let prims = &b.primitive_indices[o.first_index as usize..][..o.prim_count as usize];
            node.first = order.len() as u32;
            order.extend(prims.iter().map(|&p| keep[p as usize]));
            done.push(node);
        } else if !children_done {
            walk.push((i, true));
            walk.push((o.first_index + 1, false));
            walk.push((o.first_index, false));
        } else {
            let (r, l) = (done.pop().unwrap(), done.pop().unwrap());
            done.push(join(&mut out, node, l, r, cost));
        }
    }
    out[0] = done.pop().unwrap();
    (out, order)
}

/// The inner node `node` over its finished children `l` and `r`: one leaf of both when
/// both are leaves and the SAH rule of [`collapse_leaves`] merges them, else `node` with
/// the pair appended to `out`.
#[inline(always)]
fn join(out: &mut Vec<Node>, mut node: Node, l: Node, r: Node, cost: f32) -> Node {
    let half_area = |n: &Node| {
        Aabb {
            min: Vec3A::from(n.min),
            max: Vec3A::from(n.max),
        }
        .half_area()
    };
    let n = l.count + r.count;
    let merge = l.is_leaf()
        && r.is_leaf()
        && n <= BLOCK as u32
        && half_area(&node) * (n as f32 - cost)
            <= half_area(&l) * l.count as f32 + half_area(&r) * r.count as f32;
    if merge {
        (node.first, node.count) = (l.first, n);
    } else {
        node.first = out.len() as u32;
        out.extend([l, r]);
    }
    node
}

/// Appends a collapsed subtree (`nodes` with its root at 0 and pairs from 1, its leaves
/// counting into `part`) to `out` and `order`, and returns its root: the pairs go to
/// `out.len()` on, the rows after `order`'s, and every `first` moves with them.
fn append_part(out: &mut Vec<Node>, order: &mut Vec<u32>, nodes: &[Node], part: &[u32]) -> Node {
    let (node_base, row_base) = (out.len() as u32 - 1, order.len() as u32);
    let shift = |mut n: Node| {
        n.first += if n.is_leaf() { row_base } else { node_base };
        n
    };
    order.extend_from_slice(part);
    out.extend(nodes[1..].iter().map(|&n| shift(n)));
    shift(nodes[0])
}

/// A laid-out tree, its leaves' former `(first, count)` and its depth ([`laid_out`]).
type LaidOut = (Nodes, Vec<(u32, u32)>, usize);

/// The tree re-laid in depth-first order (left subtree first) straight into pair-aligned
/// storage ([`Nodes`]: the root, the pad, then each sibling pair in the order the walk
/// meets it, so a subtree's nodes lie together in memory and every inner node's pair lies
/// after it), each leaf given its block's first row in the same left-first preorder; with
/// each leaf's former `(first, count)` and the tree's depth (the root is level 1). One walk
/// instead of four (depth, layout, leaf numbering, pair alignment): 1 M teapot, the layout
/// phase 10-16 ms → 5-9 ms (four rounds). `Err(depth)` past [`MAX_DEPTH`] levels, where
/// the walk stops.
fn laid_out(nodes: &[Node]) -> Result<LaidOut, usize> {
    let mut pairs = Vec::with_capacity(nodes.len() / 2 + 1);
    pairs.push(NodePair([nodes[0], EMPTY_BOX]));
    let mut leaves = Vec::new();
    let mut depth = 0;
    // A lone root (a leaf, or the empty tree's empty box) has no child pair to follow.
    let lone_root = nodes.len() == 1;
    let mut stack = vec![(0usize, 0usize, 1usize)]; // (old index, new index, level)
    while let Some((o, n, d)) = stack.pop() {
        if d > MAX_DEPTH {
            return Err(d);
        }
        depth = depth.max(d);
        let node = &nodes[o];
        let first = if node.is_leaf() {
            leaves.push((node.first, node.count));
            ((leaves.len() - 1) * BLOCK) as u32
        } else if !lone_root {
            let (f, nf) = (node.first as usize, 2 * pairs.len());
            pairs.push(NodePair([nodes[f], nodes[f + 1]]));
            stack.push((f + 1, nf + 1, d + 1));
            stack.push((f, nf, d + 1));
            nf as u32
        } else {
            continue;
        };
        pairs[n / 2].0[n % 2].first = first;
    }
    let len = 2 * pairs.len();
    Ok((Nodes { pairs, len }, leaves, depth))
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

    /// The phases are disjoint stretches of the build, so they sum to at most its wall
    /// time; each preset's pipeline fills the phases it runs and leaves the others zero.
    #[test]
    fn build_phases_partition_the_build_time() {
        let tris = soup(20_000);
        for quality in [BuildQuality::Fast, BuildQuality::Medium, BuildQuality::High] {
            let b = Bvh::build(&tris, quality).unwrap();
            let p = b.phases;
            assert!(
                p.total() <= b.build_time,
                "{quality:?}: {p:?} > {:?}",
                b.build_time
            );
            assert!(
                p.ploc > Duration::ZERO && p.blocks > Duration::ZERO,
                "{p:?}"
            );
            assert_eq!(p.wide, Duration::ZERO, "a bare Bvh has no wide tree");
            let ours = quality.collapse_cost().is_some();
            assert_eq!(p.leaf_collapse > Duration::ZERO, ours, "{quality:?}: {p:?}");
            assert_eq!(p.reinsertion > Duration::ZERO, ours, "{quality:?}: {p:?}");
        }
        // A build cut into parts sums its parts' phases.
        let cut = Bvh::build_in_parts(&tris, BuildQuality::Fast, 4096).unwrap();
        assert!(cut.phases.total() <= cut.build_time, "{:?}", cut.phases);
        let names: Vec<&str> = cut.phases.seconds().iter().map(|(k, _)| *k).collect();
        assert_eq!(
            names,
            [
                "filter",
                "ploc",
                "reinsertion",
                "leaf_collapse",
                "layout",
                "blocks",
                "wide"
            ]
        );
        assert!(cut.phases.line().starts_with("build phases: filter "));
    }

    /// Our one-pass leaf collapse gives the tree obvhs' own collapser gives: the same
    /// leaves (as sets of triangles) and the same number of inner nodes.
    #[test]
    fn leaf_collapse_matches_obvhs() {
        let tris = soup(20_000);
        let keep: Vec<u32> = (0..tris.len() as u32).collect();
        for quality in [BuildQuality::Fast, BuildQuality::Medium] {
            let cost = quality.collapse_cost().unwrap();
            let (ours, order) = collapse_leaves(
                &obvhs_tree(&tris, &keep, quality, &mut BuildPhases::default()),
                &keep,
                cost,
            );
            let input: Vec<Triangle> = tris
                .iter()
                .map(|t| {
                    let [v0, v1, v2] = t.map(Vec3A::from);
                    Triangle { v0, v1, v2 }
                })
                .collect();
            let mut core = Duration::ZERO;
            let theirs = build_bvh2_from_tris(&input, quality.params(), &mut core);
            let leaves = |nodes: Vec<(u32, u32)>, idx: &dyn Fn(u32) -> u32| {
                let mut l: Vec<Vec<u32>> = nodes
                    .iter()
                    .map(|&(f, c)| {
                        let mut v: Vec<u32> = (f..f + c).map(idx).collect();
                        v.sort_unstable();
                        v
                    })
                    .collect();
                l.sort_unstable();
                l
            };
            let ours_l: Vec<(u32, u32)> = ours
                .iter()
                .filter(|n| n.is_leaf())
                .map(|n| (n.first, n.count))
                .collect();
            let theirs_l: Vec<(u32, u32)> = theirs
                .nodes
                .iter()
                .filter(|n| n.is_leaf())
                .map(|n| (n.first_index, n.prim_count))
                .collect();
            assert!(ours_l.len() > 2000, "{} leaves", ours_l.len());
            assert_eq!(ours.len(), theirs.nodes.len(), "{quality:?}");
            assert_eq!(
                leaves(ours_l, &|r| order[r as usize]),
                leaves(theirs_l, &|r| theirs.primitive_indices[r as usize]),
                "{quality:?}"
            );
        }
    }

    /// The cut collapse gives the tree of one walk over the whole tree, node for node and
    /// row for row, wherever the cut lies (at the root, through leaves, below the tree).
    #[test]
    fn collapse_cut_gives_the_one_walk_tree() {
        let tris = soup(20_000);
        let keep: Vec<u32> = (0..tris.len() as u32).rev().collect();
        let cost = BuildQuality::Fast.collapse_cost().unwrap();
        let tree = obvhs_tree(
            &tris,
            &keep,
            BuildQuality::Fast,
            &mut BuildPhases::default(),
        );
        let flat = |(nodes, order): (Vec<Node>, Vec<u32>)| {
            let n: Vec<_> = nodes
                .iter()
                .map(|n| (n.min, n.max, n.first, n.count))
                .collect();
            (n, order)
        };
        let one = flat(collapse_cut(&tree, &keep, cost, 0));
        assert!(one.0.len() > 2000 && one.1.len() == keep.len());
        for depth in [1, 3, CUT_DEPTH, 12, 64] {
            assert!(cut_roots(&tree, depth).len() > 1);
            assert!(
                one == flat(collapse_cut(&tree, &keep, cost, depth)),
                "cut at {depth}"
            );
        }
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

    /// A build cut into parts is a valid tree over every triangle, and finds exactly the
    /// nearest t of the one-part build on every ray (the nearest t of a ray over a set of
    /// triangles does not depend on the tree), with a floor-sized triangle among them.
    #[test]
    fn a_build_in_parts_finds_the_hits_of_one_part() {
        let mut tris = soup(6000);
        tris.push([
            Vec3::new(-50.0, -1.0, -50.0),
            Vec3::new(60.0, -1.0, -50.0),
            Vec3::new(0.0, -1.0, 60.0),
        ]);
        let whole = Bvh::build_in_parts(&tris, BuildQuality::Fast, usize::MAX).unwrap();
        let parts = Bvh::build_in_parts(&tris, BuildQuality::Fast, 700).unwrap();
        let mut seen = vec![0u32; tris.len()];
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            let n = parts.nodes[i];
            let inside = |c: &Node| (0..3).all(|a| n.min[a] <= c.min[a] && c.max[a] <= n.max[a]);
            if n.is_leaf() {
                for r in n.first..n.first + n.count {
                    let id = parts.tris.prim[r as usize] as usize;
                    seen[id] += 1;
                }
            } else {
                for c in [n.first as usize, n.first as usize + 1] {
                    assert!(inside(&parts.nodes[c]), "node {c} outside its parent {i}");
                    stack.push(c);
                }
            }
        }
        assert!(seen.iter().all(|&c| c == 1));
        assert!(
            parts.depth > whole.depth.min(4),
            "depths {} {}",
            parts.depth,
            whole.depth
        );
        let (a, b) = (
            crate::accel::NativeIntersector::from_bvh(whole, tris.len()),
            crate::accel::NativeIntersector::from_bvh(parts, tris.len()),
        );
        let mut r = crate::math::rng::SplitMix(9);
        let mut hits = 0;
        for _ in 0..4000 {
            let o = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 30.0 - Vec3::splat(10.0);
            let d = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - Vec3::splat(0.5);
            let ray = crate::accel::Ray::new(o, d, 0.0, f32::INFINITY);
            use crate::accel::Intersector;
            let (x, y) = (a.intersect1(&ray), b.intersect1(&ray));
            assert_eq!(x.t.to_bits(), y.t.to_bits(), "{ray:?}");
            hits += (x.prim >= 0) as usize;
        }
        assert!(hits > 1000, "{hits} hits");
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

    /// `laid_out` of a tree whose sibling pairs are shuffled in memory gives back the
    /// build's own layout node for node, its leaves numbered as the build numbered them;
    /// past `MAX_DEPTH` levels it stops with the depth.
    #[test]
    fn laid_out_restores_the_depth_first_layout_of_any_pair_order() {
        let bvh = Bvh::build(&soup(3000), BuildQuality::Fast).unwrap();
        let flat: Vec<Node> = bvh.nodes.to_vec();
        // Pairs from index 2 on, moved to a pseudo-random order (the pad stays at 1).
        let pairs = (flat.len() - 2) / 2;
        let mut perm: Vec<usize> = (0..pairs).collect();
        let mut r = crate::math::rng::SplitMix(77);
        for i in (1..pairs).rev() {
            perm.swap(i, (r.next_f32() * (i + 1) as f32) as usize % (i + 1));
        }
        let at = |old: u32| (2 + 2 * perm[(old as usize - 2) / 2]) as u32 + (old % 2);
        let mut shuffled = flat.clone();
        for (old, n) in flat.iter().enumerate().skip(2) {
            shuffled[at(old as u32) as usize] = *n;
        }
        for n in shuffled.iter_mut().filter(|n| !n.is_leaf()) {
            if n.first >= 2 {
                n.first = at(n.first);
            }
        }
        assert_ne!(
            shuffled.iter().map(|n| n.first).collect::<Vec<_>>(),
            flat.iter().map(|n| n.first).collect::<Vec<_>>()
        );
        let (nodes, leaves, depth) = laid_out(&shuffled).unwrap();
        assert_eq!(depth, bvh.depth);
        assert_eq!(nodes.len(), flat.len());
        let key = |n: &Node| {
            (
                n.min.map(f32::to_bits),
                n.max.map(f32::to_bits),
                n.first,
                n.count,
            )
        };
        for (i, (a, b)) in nodes.iter().zip(&flat).enumerate().filter(|&(i, _)| i != 1) {
            assert_eq!(key(a), key(b), "node {i}");
        }
        for (k, &(first, count)) in leaves.iter().enumerate() {
            assert_eq!(first as usize, k * BLOCK, "leaf {k}");
            assert!((1..=BLOCK as u32).contains(&count));
        }
        // A chain one level deeper than the walks allow.
        let chain: Vec<Node> = (0..2 * MAX_DEPTH + 1)
            .map(|i| Node {
                min: [0.0; 3],
                max: [1.0; 3],
                first: if i % 2 == 0 && i + 2 < 2 * MAX_DEPTH + 1 {
                    i as u32 + 1
                } else {
                    0
                },
                count: if i % 2 == 0 && i + 2 < 2 * MAX_DEPTH + 1 {
                    0
                } else {
                    1
                },
            })
            .collect();
        assert_eq!(laid_out(&chain).err(), Some(MAX_DEPTH + 1));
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
