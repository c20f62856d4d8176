//! The BVH2's node layout: 32-byte nodes, sibling pairs in one 64-byte line, laid out
//! depth first by `laid_out`, the one constructor of [`Nodes`].

use super::blocks::BLOCK;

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
pub(crate) struct NodePair([Node; 2]);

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
pub(crate) const EMPTY_BOX: Node = Node {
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

/// A laid-out tree, its leaves' former `(first, count)` and its depth ([`laid_out`]).
pub(crate) type LaidOut = (Nodes, Vec<(u32, u32)>, usize);

/// The tree re-laid in depth-first order (left subtree first) straight into pair-aligned
/// storage ([`Nodes`]: the root, the pad, then each sibling pair in the order the walk
/// meets it, so a subtree's nodes lie together in memory and every inner node's pair lies
/// after it), each leaf given its block's first row in the same left-first preorder; with
/// each leaf's former `(first, count)` and the tree's depth (the root is level 1). One walk
/// instead of four (depth, layout, leaf numbering, pair alignment): 1 M teapot, the layout
/// phase 10-16 ms → 5-9 ms (four rounds). `Err(depth)` past [`MAX_DEPTH`] levels, where
/// the walk stops.
pub(crate) fn laid_out(nodes: &[Node]) -> Result<LaidOut, usize> {
    let mut pairs = Vec::with_capacity(nodes.len() / 2 + 1);
    pairs.push(NodePair([nodes[0], EMPTY_BOX]));
    let mut leaves = Vec::with_capacity(nodes.len() / 2 + 1);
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

pub(crate) fn node_of(n: &obvhs::bvh2::node::Bvh2Node) -> Node {
    Node {
        min: n.aabb().min.to_array(),
        max: n.aabb().max.to_array(),
        first: n.first_index,
        count: n.prim_count,
    }
}
