//! Our SAH leaf collapse of obvhs' tree into leaves of whole triangle blocks.

use glam::Vec3A;
use obvhs::aabb::Aabb;
use obvhs::bvh2::Bvh2;
use rayon::prelude::*;

use super::blocks::BLOCK;
use super::nodes::{node_of, Node};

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
pub(crate) fn collapse_leaves(b: &Bvh2, keep: &[u32], cost: f32) -> (Vec<Node>, Vec<u32>) {
    let depth = if rayon::current_num_threads() > 1 {
        CUT_DEPTH
    } else {
        0
    };
    collapse_cut(b, keep, cost, depth)
}

/// Depth at which [`collapse_leaves`] cuts obvhs' tree on more than one thread: up to 256
/// subtrees, about 8 k obvhs nodes each at 1 M triangles, for rayon to balance.
pub(crate) const CUT_DEPTH: u32 = 8;

/// [`collapse_leaves`] with the cut at `depth` (0: one walk of the whole tree).
pub(crate) fn collapse_cut(b: &Bvh2, keep: &[u32], cost: f32, depth: u32) -> (Vec<Node>, Vec<u32>) {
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
    let nodes = parts.iter().map(|p| p.0.len()).sum::<usize>() + 2 * parts.len();
    let mut parts = parts.into_iter();
    let mut out = Vec::with_capacity(nodes);
    out.push(Node::default());
    let mut order = Vec::with_capacity(keep.len());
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
pub(crate) fn cut_roots(b: &Bvh2, depth: u32) -> Vec<u32> {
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
pub(crate) fn collapse_subtree(
    b: &Bvh2,
    keep: &[u32],
    cost: f32,
    root: u32,
    rows: usize,
) -> (Vec<Node>, Vec<u32>) {
    // Slot 0: the root, written last. A collapsed tree of `rows` triangles has at most
    // 2·rows + 1 nodes: sized once, its pages are faulted in once (no doubling copies).
    let mut out = Vec::with_capacity(2 * rows + 2);
    out.push(Node::default());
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
pub(crate) fn join(out: &mut Vec<Node>, mut node: Node, l: Node, r: Node, cost: f32) -> Node {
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
pub(crate) fn append_part(
    out: &mut Vec<Node>,
    order: &mut Vec<u32>,
    nodes: &[Node],
    part: &[u32],
) -> Node {
    let (node_base, row_base) = (out.len() as u32 - 1, order.len() as u32);
    let shift = |mut n: Node| {
        n.first += if n.is_leaf() { row_base } else { node_base };
        n
    };
    order.extend_from_slice(part);
    out.extend(nodes[1..].iter().map(|&n| shift(n)));
    shift(nodes[0])
}
