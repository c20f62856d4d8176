//! The fallback build: median splits, whose depth is bounded by log2 n, for inputs that
//! PLOC chains too deep (coincident primitives).

use glam::Vec3;

use super::nodes::Node;
use super::source::Triangles;

/// Top-down build splitting at the centroid median of the widest axis (ties broken by
/// index), leaves of at most 4. Used only when the PLOC tree is too deep.
pub(crate) fn median_build<T: Triangles + ?Sized>(tris: &T, order: &mut [u32]) -> Vec<Node> {
    let mut nodes = vec![Node::default()];
    let mut work = vec![(0usize, 0usize, order.len())];
    while let Some((ni, lo, hi)) = work.pop() {
        let mut mn = Vec3::INFINITY;
        let mut mx = Vec3::NEG_INFINITY;
        let (mut cmn, mut cmx) = (Vec3::INFINITY, Vec3::NEG_INFINITY);
        for &i in &order[lo..hi] {
            let t = &tris.tri(i as usize);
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
            let t = &tris.tri(*i as usize);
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
