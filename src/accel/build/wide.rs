//! An 8-wide BVH for single rays, collapsed from the BVH2 (the packet kernels keep the
//! BVH2). Each node holds its eight child boxes as structure-of-arrays, so one ray meets all
//! eight in a handful of `f32x8` operations; hit children are visited nearest first.

use crate::accel::build::bvh::{Bvh, Node};
use wide::f32x8;

/// Children per node.
pub const WIDTH: usize = 8;

/// Eight child boxes in SoA. `count[i] > 0`: child `i` is a leaf of SoA rows
/// `child[i] .. child[i] + count[i]`; `count[i] == 0 && child[i] != EMPTY`: an inner node.
/// Empty slots have `child == EMPTY` and an inverted box (which the slab test does not
/// reject by itself: traversal skips them by `child`).
#[derive(Clone, Copy, Debug)]
#[repr(C, align(64))]
pub struct WideNode {
    pub min: [[f32; WIDTH]; 3],
    pub max: [[f32; WIDTH]; 3],
    pub child: [u32; WIDTH],
    pub count: [u32; WIDTH],
}

pub const EMPTY: u32 = u32::MAX;

/// One of a node's six box planes ([`WideNode::plane`]): the min of an axis or its max.
/// Invariant: the index is below 6 (0-2 the mins, 3-5 the maxes of x, y, z).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Plane(u8);

impl Plane {
    /// The min plane of axis `axis % 3` if `!max`, else its max plane.
    #[inline(always)]
    pub fn new(axis: usize, max: bool) -> Self {
        Plane((axis % 3) as u8 + 3 * max as u8)
    }
}

impl WideNode {
    fn empty() -> Self {
        Self {
            min: [[f32::INFINITY; WIDTH]; 3],
            max: [[f32::NEG_INFINITY; WIDTH]; 3],
            child: [EMPTY; WIDTH],
            count: [0; WIDTH],
        }
    }

    /// Bit set of the slots that hold a child (not [`EMPTY`]).
    #[inline(always)]
    pub fn filled(&self) -> u32 {
        let c = wide::u32x8::new(self.child);
        (!c.simd_eq(wide::u32x8::splat(EMPTY))).to_bitmask()
    }

    /// Plane `k` of the eight boxes ([`Plane`]), with no bounds check.
    #[inline(always)]
    pub fn plane(&self, k: Plane) -> f32x8 {
        // SAFETY: `min` and `max` are adjacent `[[f32; WIDTH]; 3]` fields of a `repr(C)`
        // struct (no padding: `min` starts at offset 0 and both are whole 32-byte rows), so
        // the six rows from `min` are the node's first 192 bytes, and `k.0 < 6` (the
        // invariant of `Plane`).
        f32x8::new(unsafe { *(self.min.as_ptr().add(k.0 as usize)) })
    }

    #[inline(always)]
    pub fn lo(&self, axis: usize) -> f32x8 {
        f32x8::new(self.min[axis])
    }
    #[inline(always)]
    pub fn hi(&self, axis: usize) -> f32x8 {
        f32x8::new(self.max[axis])
    }
}

fn half_area(n: &Node) -> f32 {
    let d = [
        n.max[0] - n.min[0],
        n.max[1] - n.min[1],
        n.max[2] - n.min[2],
    ];
    d[0] * d[1] + d[1] * d[2] + d[2] * d[0]
}

/// Collapses the BVH2 into 8-wide nodes. The root is node 0. A BVH2 that is a single leaf
/// becomes one node with one leaf child.
pub fn collapse(bvh: &Bvh) -> Vec<WideNode> {
    collapse_mapped(bvh).0
}

/// Cost of visiting a wide node and of testing a leaf (one `f32x8` slab test of eight
/// children, one 8-wide triangle test), per unit of surface area.
const C_NODE: f32 = 1.0;
const C_LEAF: f32 = 1.0;

/// The SAH-optimal collapse of Ylitie, Karras and Laine (2017), for our leaves (which stay
/// BVH2 leaves): `best[n][i]` is the least cost of BVH2 node `n`'s subtree held in at most
/// `i` slots of its parent, either as one wide node (`ONE`) or spread over its children's
/// slots (`k`: slots given to the first child). The greedy collapse it replaced (split the
/// largest-area child until eight) left 8 260 of the teapot's 19 723 wide nodes (262 k
/// triangles) with two leaf children.
struct Plan {
    best: Vec<[f32; WIDTH + 1]>,
    split: Vec<[u8; WIDTH + 1]>,
    /// For an inner node as a wide node: slots of the first child among eight.
    inner: Vec<u8>,
}

const ONE: u8 = 0;

impl Plan {
    /// The plan of a built tree: a sweep from the last index down visits children before
    /// parents (the depth-first layout of [`crate::accel::build::bvh::Nodes`]), skipping
    /// node 1, the pad. On the 1 M teapot the sweep took the plan from 22-42 ms to 6-12
    /// ms against an explicit post-order: its stack walk and 2.7 MB list are gone, and a
    /// node reads its children's costs once.
    fn new(nodes: &[Node]) -> Self {
        debug_assert!(depth_first(nodes));
        Self::sweep(nodes, (0..nodes.len()).rev().filter(|&i| i != 1))
    }

    /// The plan from the nodes' costs, children before parents (`order`).
    fn sweep(nodes: &[Node], order: impl Iterator<Item = usize>) -> Self {
        let n = nodes.len();
        let mut p = Plan {
            best: vec![[f32::INFINITY; WIDTH + 1]; n],
            split: vec![[ONE; WIDTH + 1]; n],
            inner: vec![0; n],
        };
        for i in order {
            p.visit(nodes, i);
        }
        p
    }

    /// The costs of node `i` once its children's are known.
    #[inline(always)]
    fn visit(&mut self, nodes: &[Node], i: usize) {
        let node = &nodes[i];
        let area = half_area(node).max(0.0);
        if node.is_leaf() {
            self.best[i] = [area * C_LEAF; WIDTH + 1];
            return;
        }
        let (l, r) = (node.first as usize, node.first as usize + 1);
        let (bl, br) = (self.best[l], self.best[r]);
        // Children spread over at most j slots: the cheapest division of j.
        let spread = |j: usize| -> (f32, u8) {
            let mut m = (f32::INFINITY, 1u8);
            for k in 1..j {
                let c = bl[k] + br[j - k];
                if c < m.0 {
                    m = (c, k as u8);
                }
            }
            m
        };
        let (c8, k8) = spread(WIDTH);
        self.inner[i] = k8;
        let one = area * C_NODE + c8;
        let (best, split) = (&mut self.best[i], &mut self.split[i]);
        best[1] = one;
        for j in 2..WIDTH {
            let (c, k) = spread(j);
            (best[j], split[j]) = if c < one { (c, k) } else { (one, ONE) };
        }
        (best[WIDTH], split[WIDTH]) = if c8 < one { (c8, k8) } else { (one, ONE) };
    }

    /// The BVH2 nodes that fill the slots of node `i`'s subtree held in at most `j` slots:
    /// leaves, and inner nodes that become wide nodes of their own.
    fn slots(&self, nodes: &[Node], i: usize, j: usize, out: &mut Slots) {
        let k = self.split[i][j] as usize;
        if nodes[i].is_leaf() || j == 1 || k == ONE as usize {
            out.0[out.1] = i;
            out.1 += 1;
            return;
        }
        let f = nodes[i].first as usize;
        self.slots(nodes, f, k, out);
        self.slots(nodes, f + 1, j - k, out);
    }

    /// The slots of inner node `i` as a wide node.
    fn children(&self, nodes: &[Node], i: usize) -> Slots {
        let mut out = ([0; WIDTH], 0);
        if nodes[i].is_leaf() {
            out.0[0] = i;
            out.1 = 1;
            return out;
        }
        let (f, k) = (nodes[i].first as usize, self.inner[i] as usize);
        self.slots(nodes, f, k, &mut out);
        self.slots(nodes, f + 1, WIDTH - k, &mut out);
        out
    }
}

/// Whether every inner node's children lie after it (node 1, the pad, aside): the order
/// [`Plan::new`]'s sweep relies on.
fn depth_first(nodes: &[Node]) -> bool {
    let mut i = nodes.iter().enumerate();
    i.all(|(i, nd)| nd.is_leaf() || nd.first as usize > i || i == 1)
}

/// A wide node's children as BVH2 nodes: the first `.1` of `.0`.
type Slots = ([usize; WIDTH], usize);

/// [`collapse`], and for every BVH2 node the wide node that covers exactly its subtree
/// ([`EMPTY`] for the BVH2 nodes folded into a wide node's interior): where a packet may
/// hand its lanes over to the single-ray walk.
pub fn collapse_mapped(bvh: &Bvh) -> (Vec<WideNode>, Vec<u32>) {
    let nodes = &bvh.nodes;
    if bvh.tris.is_empty() {
        // The empty tree: a lone root with an empty box and no children (reading its
        // `first` as a child pair would loop on the root itself).
        let mut wide_of = vec![EMPTY; nodes.len()];
        wide_of[0] = 0;
        return (vec![WideNode::empty()], wide_of);
    }
    let plan = Plan::new(nodes);
    let mut wide_of = vec![EMPTY; nodes.len()];
    wide_of[0] = 0;
    // At most one wide node per inner BVH2 node, sized once (no doubling copies).
    let mut out = Vec::with_capacity(nodes.len() / 2 + 1);
    out.push(WideNode::empty());
    let mut work = vec![(0usize, 0usize)]; // (wide index, bvh2 node)
    while let Some((wi, ni)) = work.pop() {
        let (kids, len) = plan.children(nodes, ni);
        let mut w = WideNode::empty();
        for (s, &k) in kids[..len].iter().enumerate() {
            let c = &nodes[k];
            if c.min[0] > c.max[0] {
                continue; // an empty tree
            }
            for a in 0..3 {
                w.min[a][s] = c.min[a];
                w.max[a][s] = c.max[a];
            }
            if c.is_leaf() {
                w.child[s] = c.first;
                w.count[s] = c.count;
            } else {
                let idx = out.len();
                out.push(WideNode::empty());
                w.child[s] = idx as u32;
                wide_of[k] = idx as u32;
                work.push((idx, k));
            }
        }
        out[wi] = w;
    }
    (out, wide_of)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::accel::build::bvh::BuildQuality;
    use glam::Vec3;

    /// The nodes reachable from the root in preorder (a parent before its children).
    fn preorder(nodes: &[Node]) -> Vec<usize> {
        let mut order = Vec::with_capacity(nodes.len());
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            order.push(i);
            if !nodes[i].is_leaf() {
                stack.push(nodes[i].first as usize);
                stack.push(nodes[i].first as usize + 1);
            }
        }
        order
    }

    /// The sweep down the indices of a depth-first tree plans exactly what the explicit
    /// order does, and such a tree is what a build leaves.
    #[test]
    fn descending_sweep_plans_as_the_explicit_order() {
        let mut r = crate::math::rng::SplitMix(21);
        for n in [1usize, 2, 9, 700, 6000] {
            let tris: Vec<[Vec3; 3]> = (0..n)
                .map(|_| {
                    let c = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 30.0;
                    [c, c + Vec3::X * 0.2, c + Vec3::Z * 0.3]
                })
                .collect();
            let bvh = Bvh::build(&tris, BuildQuality::Fast).unwrap();
            assert!(
                depth_first(&bvh.nodes),
                "n {n}: a build leaves a depth-first tree"
            );
            let a = Plan::new(&bvh.nodes);
            let b = Plan::sweep(&bvh.nodes, preorder(&bvh.nodes).into_iter().rev());
            for i in preorder(&bvh.nodes) {
                assert_eq!(
                    a.best[i].map(f32::to_bits),
                    b.best[i].map(f32::to_bits),
                    "n {n} node {i}"
                );
                assert_eq!(a.split[i], b.split[i], "n {n} node {i}");
                assert_eq!(a.inner[i], b.inner[i], "n {n} node {i}");
            }
        }
    }

    #[test]
    fn collapse_keeps_every_leaf_once() {
        let mut r = crate::math::rng::SplitMix(9);
        let tris: Vec<[Vec3; 3]> = (0..5000)
            .map(|_| {
                let c = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 20.0;
                [c, c + Vec3::X * 0.1, c + Vec3::Y * 0.1]
            })
            .collect();
        let bvh = Bvh::build(&tris, BuildQuality::Medium).unwrap();
        let w = collapse(&bvh);
        let mut rows = vec![0u32; bvh.tris.prim.len()];
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            let n = &w[i];
            for s in 0..WIDTH {
                if n.count[s] > 0 {
                    for r in n.child[s]..n.child[s] + n.count[s] {
                        rows[r as usize] += 1;
                    }
                } else if n.child[s] != EMPTY {
                    stack.push(n.child[s] as usize);
                }
            }
        }
        for (r, &c) in rows.iter().enumerate() {
            assert_eq!(c, (bvh.tris.prim[r] >= 0) as u32, "row {r}");
        }
        assert!(
            w.len() * 4 < bvh.nodes.len(),
            "{} wide nodes for {} binary",
            w.len(),
            bvh.nodes.len()
        );
    }

    /// Rows under a wide node, and rows under a BVH2 node.
    fn wide_rows(w: &[WideNode], i: usize, out: &mut Vec<u32>) {
        for s in 0..WIDTH {
            if w[i].count[s] > 0 {
                out.extend(w[i].child[s]..w[i].child[s] + w[i].count[s]);
            } else if w[i].child[s] != EMPTY {
                wide_rows(w, w[i].child[s] as usize, out);
            }
        }
    }
    fn bvh2_rows(nodes: &[Node], i: usize, out: &mut Vec<u32>) {
        let n = &nodes[i];
        if n.is_leaf() {
            out.extend(n.first..n.first + n.count);
        } else {
            bvh2_rows(nodes, n.first as usize, out);
            bvh2_rows(nodes, n.first as usize + 1, out);
        }
    }

    /// Where `wide_of` names a wide node, it covers exactly that BVH2 node's subtree (the
    /// packet hand-over relies on it), and the SAH-optimal collapse fills the nodes: on this
    /// soup 345 of 1 681 wide nodes hold two children or fewer (the greedy collapse it
    /// replaced: 1 319 of 2 733).
    #[test]
    fn wide_of_covers_the_same_subtree_and_nodes_are_full() {
        let mut r = crate::math::rng::SplitMix(4);
        let tris: Vec<[Vec3; 3]> = (0..20000)
            .map(|_| {
                let c = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 50.0;
                [c, c + Vec3::X * 0.3, c + Vec3::Z * 0.3]
            })
            .collect();
        let bvh = Bvh::build(&tris, BuildQuality::Medium).unwrap();
        let (w, wide_of) = collapse_mapped(&bvh);
        let mut mapped = 0;
        for (k, &wi) in wide_of.iter().enumerate() {
            if wi == EMPTY {
                continue;
            }
            let (mut a, mut b) = (Vec::new(), Vec::new());
            wide_rows(&w, wi as usize, &mut a);
            bvh2_rows(&bvh.nodes, k, &mut b);
            a.sort_unstable();
            b.sort_unstable();
            assert_eq!(a, b, "BVH2 node {k} / wide node {wi}");
            mapped += 1;
        }
        assert_eq!(
            mapped,
            w.len(),
            "every wide node is some BVH2 node's subtree"
        );
        let two = w.iter().filter(|n| n.filled().count_ones() <= 2).count();
        assert!(
            two * 4 < w.len(),
            "{two} of {} wide nodes hold two children",
            w.len()
        );
    }
}
