//! An 8-wide BVH for single rays, collapsed from the BVH2 (the packet kernels keep the
//! BVH2). Each node holds its eight child boxes as structure-of-arrays, so one ray meets all
//! eight in a handful of `f32x8` operations; hit children are visited nearest first.

use super::bvh::{Bvh, Node};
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

    #[inline(always)]
    pub fn lo(&self, axis: usize) -> f32x8 {
        f32x8::new(self.min[axis])
    }
    #[inline(always)]
    pub fn hi(&self, axis: usize) -> f32x8 {
        f32x8::new(self.max[axis])
    }
}

/// The children of `hits` (bit set over the eight slots) sorted farthest first by their
/// entry distance `ts`, and how many there are: pushed in this order, the nearest child is
/// popped first. Insertion sort: at most eight entries.
#[inline(always)]
pub fn farthest_first(ts: &[f32; WIDTH], mut hits: u32) -> ([(f32, usize); WIDTH], usize) {
    let mut order = [(0f32, 0usize); WIDTH];
    let mut k = 0;
    while hits != 0 {
        let s = hits.trailing_zeros() as usize;
        hits &= hits - 1;
        let mut j = k;
        while j > 0 && order[j - 1].0 < ts[s] {
            order[j] = order[j - 1];
            j -= 1;
        }
        order[j] = (ts[s], s);
        k += 1;
    }
    (order, k)
}

fn half_area(n: &Node) -> f32 {
    let d = [
        n.max[0] - n.min[0],
        n.max[1] - n.min[1],
        n.max[2] - n.min[2],
    ];
    d[0] * d[1] + d[1] * d[2] + d[2] * d[0]
}

/// Collapses the BVH2 into 8-wide nodes: starting from a node's two children, the inner
/// child of largest surface area is replaced by its own two children until there are eight
/// or only leaves remain. The root is node 0. A BVH2 that is a single leaf becomes one
/// node with one leaf child.
pub fn collapse(bvh: &Bvh) -> Vec<WideNode> {
    collapse_mapped(bvh).0
}

/// [`collapse`], and for every BVH2 node the wide node that covers exactly its subtree
/// ([`EMPTY`] for the BVH2 nodes folded into a wide node's interior): where a packet may
/// hand its lanes over to the single-ray walk.
pub fn collapse_mapped(bvh: &Bvh) -> (Vec<WideNode>, Vec<u32>) {
    let nodes = &bvh.nodes;
    let mut wide_of = vec![EMPTY; nodes.len()];
    wide_of[0] = 0;
    let mut out = vec![WideNode::empty()];
    let mut work = vec![(0usize, 0usize)]; // (wide index, bvh2 node)
    while let Some((wi, ni)) = work.pop() {
        let n = &nodes[ni];
        let mut kids: Vec<usize> = if n.is_leaf() {
            vec![ni]
        } else {
            vec![n.first as usize, n.first as usize + 1]
        };
        while kids.len() < WIDTH {
            let best = kids
                .iter()
                .enumerate()
                .filter(|(_, &k)| !nodes[k].is_leaf())
                .max_by(|a, b| half_area(&nodes[*a.1]).total_cmp(&half_area(&nodes[*b.1])));
            let Some((slot, &k)) = best else { break };
            let f = nodes[k].first as usize;
            kids[slot] = f;
            kids.push(f + 1);
        }
        let mut w = WideNode::empty();
        for (s, &k) in kids.iter().enumerate() {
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
    use crate::accel::bvh::BuildQuality;
    use glam::Vec3;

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
}
