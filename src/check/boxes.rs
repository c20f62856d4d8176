//! The exact referee's own bounding-box tree: median splits on the longest axis of the
//! centroids' box, leaves of up to four triangles, and a conservative f64 query that
//! returns every triangle any ray near the given one can meet. It shares no code or data
//! with the kernels' BVH, so the referee judges them independently.

use crate::accel::Ray;
use glam::Vec3;

/// Leaf size of the tree.
const LEAF: usize = 4;

/// A node of the tree: a box and either two children or a run of prims.
#[derive(Clone, Copy, Debug)]
struct Node {
    lo: [f32; 3],
    hi: [f32; 3],
    /// Children `left, left + 1` when `count == 0`; else prims `first..first + count`.
    first: u32,
    count: u32,
}

/// The tree over a triangle list (prim ids index that list).
pub struct BoxTree {
    nodes: Vec<Node>,
    prims: Vec<u32>,
}

impl BoxTree {
    /// Builds over `tris`, leaving out triangles with a non-finite vertex (never hit).
    pub fn new(tris: &[[Vec3; 3]]) -> BoxTree {
        let mut t = BoxTree {
            nodes: Vec::new(),
            prims: (0..tris.len() as u32)
                .filter(|&i| tris[i as usize].iter().all(|p| p.is_finite()))
                .collect(),
        };
        let n = t.prims.len();
        let root = t.leaf(tris, 0, n);
        t.nodes.push(root);
        if n > 0 {
            t.split(tris, 0);
        }
        t
    }

    fn leaf(&self, tris: &[[Vec3; 3]], first: usize, count: usize) -> Node {
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for &p in &self.prims[first..first + count] {
            for v in &tris[p as usize] {
                for k in 0..3 {
                    lo[k] = lo[k].min(v[k]);
                    hi[k] = hi[k].max(v[k]);
                }
            }
        }
        Node {
            lo,
            hi,
            first: first as u32,
            count: count as u32,
        }
    }

    /// Splits node `i` and its descendants (an explicit stack: no recursion depth limit).
    fn split(&mut self, tris: &[[Vec3; 3]], root: usize) {
        let mut todo = vec![root];
        while let Some(i) = todo.pop() {
            let Node { first, count, .. } = self.nodes[i];
            let (first, count) = (first as usize, count as usize);
            if count <= LEAF {
                continue;
            }
            let c = |p: u32| {
                let t = &tris[p as usize];
                (t[0] + t[1] + t[2]) / 3.0
            };
            let (mut lo, mut hi) = (Vec3::INFINITY, Vec3::NEG_INFINITY);
            for &p in &self.prims[first..first + count] {
                lo = lo.min(c(p));
                hi = hi.max(c(p));
            }
            let axis = (hi - lo).max_position();
            let mid = count / 2;
            let cen = |p: &u32| {
                let t = &tris[*p as usize];
                (t[0][axis] + t[1][axis] + t[2][axis]) / 3.0
            };
            self.prims[first..first + count]
                .select_nth_unstable_by(mid, |a, b| cen(a).total_cmp(&cen(b)));
            let left = self.nodes.len();
            let (l, r) = (
                self.leaf(tris, first, mid),
                self.leaf(tris, first + mid, count - mid),
            );
            self.nodes.push(l);
            self.nodes.push(r);
            self.nodes[i].first = left as u32;
            self.nodes[i].count = 0;
            todo.push(left);
            todo.push(left + 1);
        }
    }

    /// Every triangle whose box, padded by `2⁻¹⁶` of its largest coordinate (far more than
    /// any perturbation the referee tries), the ray's segment crosses, by an f64
    /// slab test widened likewise: a superset of the triangles any nearby ray can meet.
    pub fn candidates(&self, r: &Ray, out: &mut Vec<usize>) {
        out.clear();
        if self.prims.is_empty() {
            return;
        }
        let o = r.org.as_dvec3().to_array();
        let d = r.dir.as_dvec3().to_array();
        let (t0, t1) = (r.tnear as f64 * (1.0 - 1e-6), r.tfar as f64 * (1.0 + 1e-6));
        let hits = |n: &Node| {
            let mut lo = t0;
            let mut hi = t1;
            for k in 0..3 {
                let m = (n.lo[k].abs().max(n.hi[k].abs()) as f64).max(o[k].abs());
                let pad = m * (1.0 / 65536.0) + f64::MIN_POSITIVE;
                let (a, b) = (n.lo[k] as f64 - pad, n.hi[k] as f64 + pad);
                if d[k] == 0.0 {
                    if o[k] < a || o[k] > b {
                        return false;
                    }
                    continue;
                }
                let (mut ta, mut tb) = ((a - o[k]) / d[k], (b - o[k]) / d[k]);
                if ta > tb {
                    std::mem::swap(&mut ta, &mut tb);
                }
                lo = lo.max(ta * (1.0 - 1e-9) - 1e-300);
                hi = hi.min(tb * (1.0 + 1e-9) + 1e-300);
                if lo > hi {
                    return false;
                }
            }
            true
        };
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            let n = &self.nodes[i];
            if !hits(n) {
                continue;
            }
            if n.count == 0 {
                stack.push(n.first as usize);
                stack.push(n.first as usize + 1);
            } else {
                let s = n.first as usize;
                out.extend(
                    self.prims[s..s + n.count as usize]
                        .iter()
                        .map(|&p| p as usize),
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::exact::{self, Inside};
    use std::cmp::Ordering;

    /// Every triangle a ray meets exactly (closed, t ≥ 0) is among its candidates.
    #[test]
    fn candidates_hold_every_triangle_the_ray_meets() {
        let mut s = crate::math::rng::SplitMix(5);
        let mut f = || s.next_f32();
        let tris: Vec<[Vec3; 3]> = (0..500)
            .map(|_| {
                let c = Vec3::new(f(), f(), f()) * 10.0;
                [
                    c,
                    c + Vec3::new(f(), f(), 0.0),
                    c + Vec3::new(0.0, f(), f()),
                ]
            })
            .collect();
        let tree = BoxTree::new(&tris);
        let (mut c, mut met) = (Vec::new(), 0);
        for _ in 0..300 {
            let o = Vec3::new(f(), f(), f()) * 12.0 - 1.0;
            let d = Vec3::new(f(), f(), f()) - 0.5;
            let ray = Ray::new(o, d, 0.0, f32::INFINITY);
            tree.candidates(&ray, &mut c);
            for (k, t) in tris.iter().enumerate() {
                let h = exact::test(o, d, t);
                let ahead =
                    h.t.as_ref()
                        .is_some_and(|t| t.cmp_f32(0.0) != Ordering::Less);
                if h.inside != Inside::Outside && ahead {
                    met += 1;
                    assert!(c.contains(&k), "ray {ray:?} meets {k}, not a candidate");
                }
            }
        }
        assert!(met > 50, "{met} meetings: the test must see some");
    }
}
