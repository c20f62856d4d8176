//! A 4-wide tree over boxes (the direct mode's sub-patches): obvhs' BVH2 with each node's
//! grandchildren pulled up until it has four children, the largest by surface area opened
//! first, the boxes of a node's children in structure-of-arrays lanes for one SIMD slab
//! test of all four ([`crate::accel::traverse::box4`]).

use obvhs::bvh2::Bvh2;

/// One node: four child boxes, lane by lane (`lo[axis][lane]`), and per lane a child node
/// (`count == 0`) or a run of `count` primitives from `index` in the tree's order; bit
/// `lane` of `live` says the lane holds a child.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(16))]
pub struct Node4 {
    pub lo: [[f32; 4]; 3],
    pub hi: [[f32; 4]; 3],
    pub index: [u32; 4],
    pub count: [u32; 4],
    pub live: u32,
}

/// The tree: nodes (root first) and the primitive order leaves index into.
#[derive(Clone, Debug, Default)]
pub struct Box4Tree {
    pub nodes: Vec<Node4>,
    pub order: Vec<u32>,
}

impl Box4Tree {
    /// From a BVH2 (obvhs' node and primitive-index conventions). A BVH2 that is a single
    /// leaf becomes a root with that leaf in lane 0.
    pub fn from_bvh2(b: &Bvh2) -> Box4Tree {
        let mut t = Box4Tree {
            nodes: Vec::new(),
            order: b.primitive_indices.clone(),
        };
        if !b.nodes.is_empty() {
            t.node(b, 0);
        }
        t
    }

    /// Levels below the root (the traversal stack holds three entries a level).
    pub fn depth(&self) -> usize {
        fn d(t: &Box4Tree, n: usize) -> usize {
            let node = &t.nodes[n];
            (0..4)
                .filter(|&k| node.count[k] == 0 && node.live >> k & 1 == 1)
                .map(|k| 1 + d(t, node.index[k] as usize))
                .max()
                .unwrap_or(0)
        }
        if self.nodes.is_empty() {
            0
        } else {
            d(self, 0)
        }
    }

    /// Writes the 4-wide node for BVH2 node `n` (its children, opened until four) and
    /// returns its index.
    fn node(&mut self, b: &Bvh2, n: usize) -> u32 {
        let mut kids: Vec<usize> = if b.nodes[n].prim_count > 0 {
            vec![n]
        } else {
            let f = b.nodes[n].first_index as usize;
            vec![f, f + 1]
        };
        while kids.len() < 4 {
            let open = kids
                .iter()
                .enumerate()
                .filter(|(_, &k)| b.nodes[k].prim_count == 0)
                .max_by(|a, c| area(b, *a.1).total_cmp(&area(b, *c.1)))
                .map(|(i, _)| i);
            let Some(i) = open else { break };
            let f = b.nodes[kids[i]].first_index as usize;
            kids[i] = f;
            kids.push(f + 1);
        }
        let me = self.nodes.len();
        self.nodes.push(Node4 {
            lo: [[0.0; 4]; 3],
            hi: [[0.0; 4]; 3],
            index: [u32::MAX; 4],
            count: [0; 4],
            live: 0,
        });
        for (lane, &k) in kids.iter().enumerate() {
            let c = &b.nodes[k];
            let (index, count) = if c.prim_count > 0 {
                (c.first_index, c.prim_count)
            } else {
                (self.node(b, k), 0)
            };
            let node = &mut self.nodes[me];
            for a in 0..3 {
                node.lo[a][lane] = c.min[a];
                node.hi[a][lane] = c.max[a];
            }
            node.index[lane] = index;
            node.count[lane] = count;
            node.live |= 1 << lane;
        }
        me as u32
    }
}

fn area(b: &Bvh2, n: usize) -> f32 {
    let e = b.nodes[n].max - b.nodes[n].min;
    e.x * e.y + e.y * e.z + e.z * e.x
}
