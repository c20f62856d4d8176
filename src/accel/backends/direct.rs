//! The direct backend: rays meet the bicubic patches themselves (`direct = true`,
//! `--direct`), with the triangles of any other objects beside them.
//!
//! Each patch is cut by de Casteljau ([`crate::geometry::subpatch::subdivide`]) until every
//! sub-patch's normal cone is narrow and its box small; a BVH (obvhs' PLOC over the
//! sub-patches' control-point boxes) holds them, and a ray's candidates go to the f64 root
//! finder of [`crate::accel::traverse::patch`], nearest box first. The triangles go to a
//! [`NativeIntersector`] of their own, traced first so that the patch search starts with
//! their nearest t as its bound.
//!
//! Prims: `0 .. P` are the patches in the order given (hit `u, v` are then the patch's
//! parameters), `P + i` is triangle `i` (its barycentrics, as the native backend gives).

use crate::accel::build::bvh::{BuildError, BuildQuality};
use crate::accel::traverse::patch::{nearest_root, RayFrame, Search};
use crate::accel::{
    Coherence, Hit, HitBatch, Intersector, NativeIntersector, Ray, RayBatch, TraceMode,
};
use crate::geometry::subpatch::{hull_box, subdivide, SubPatch, Subdivision};
use crate::geometry::Patch;
use glam::Vec3;
use obvhs::aabb::Aabb;
use obvhs::bvh2::node::Bvh2Node;
use obvhs::ploc::{PlocBuilder, PlocSearchDistance, SortPrecision};

/// Subdivision of the direct mode's sub-patches: normal cones at most 25° wide (half-angle
/// sine 0.42), boxes at most 1/48 of the scene's largest extent, 8 halvings at most.
pub fn subdivision(scene_extent: f64) -> Subdivision {
    Subdivision {
        max_cone_sin: 0.42,
        max_extent: scene_extent / 48.0,
        max_depth: 8,
    }
}

/// Patches under a BVH of their sub-patches, and the other objects' triangles.
pub struct DirectIntersector {
    nodes: Vec<Bvh2Node>,
    /// Leaf slot → sub-patch.
    order: Vec<u32>,
    subs: Vec<SubPatch>,
    patches: usize,
    tris: Option<NativeIntersector>,
    tri_count: usize,
}

/// Most nodes on a traversal stack (a BVH of a few thousand sub-patches is 20–30 deep).
const STACK: usize = 128;

impl DirectIntersector {
    /// Builds over `patches` and the triangles `tris` (may be empty).
    pub fn new(patches: &[Patch], tris: &[[Vec3; 3]]) -> Result<DirectIntersector, BuildError> {
        let extent = patches
            .iter()
            .flat_map(|p| p.p.iter())
            .chain(tris.iter().flatten())
            .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(a, b), p| {
                (a.min(*p), b.max(*p))
            });
        let size = (extent.1 - extent.0).max_element().max(f32::MIN_POSITIVE) as f64;
        let subs = subdivide(patches, &subdivision(size));
        let boxes: Vec<Aabb> = subs.iter().map(|s| outward_box(&s.grid)).collect();
        let (nodes, order) = if boxes.is_empty() {
            (Vec::new(), Vec::new())
        } else {
            let bvh = PlocBuilder::new().build(
                PlocSearchDistance::Medium,
                &boxes,
                (0..boxes.len() as u32).collect(),
                SortPrecision::U64,
                1,
            );
            (bvh.nodes, bvh.primitive_indices)
        };
        let deep = depth(&nodes);
        if deep >= STACK {
            return Err(BuildError::TooDeep(deep));
        }
        let tris_accel = if tris.is_empty() {
            None
        } else {
            Some(NativeIntersector::new(tris, BuildQuality::default())?)
        };
        Ok(DirectIntersector {
            nodes,
            order,
            subs,
            patches: patches.len(),
            tris: tris_accel,
            tri_count: tris.len(),
        })
    }

    /// Patches (prims `0 .. P`).
    pub fn patch_count(&self) -> usize {
        self.patches
    }

    /// Sub-patches under the BVH.
    pub fn sub_patch_count(&self) -> usize {
        self.subs.len()
    }

    /// Bytes of the structure: sub-patches, nodes, and the triangles' tracer.
    pub fn memory_bytes(&self) -> usize {
        self.subs.len() * std::mem::size_of::<SubPatch>()
            + self.nodes.len() * std::mem::size_of::<Bvh2Node>()
            + self.order.len() * 4
            + self
                .tris
                .as_ref()
                .map_or(0, |t| t.memory().iter().map(|m| m.1).sum::<usize>())
    }

    /// The nearest patch root of `ray` in `[tnear, tfar]`, or any one if `any`.
    fn patch_hit(&self, ray: &Ray, tfar: f32, any: bool) -> Option<Hit> {
        if self.nodes.is_empty() || !ray.is_valid() || tfar < ray.tnear {
            return None;
        }
        let frame = RayFrame::new(ray.org, ray.dir);
        let mut s = Search::new(ray.tnear, tfar, any);
        let inv = ray.dir.recip();
        let mut best_sub = u32::MAX;
        let mut stack = [0u32; STACK];
        let mut top = 0;
        let mut node = 0u32;
        loop {
            let n = &self.nodes[node as usize];
            if n.prim_count > 0 {
                for k in 0..n.prim_count {
                    let sub = self.order[(n.first_index + k) as usize];
                    let sp = &self.subs[sub as usize];
                    let before = s.found;
                    let one_sided = sp.cone.one_sided(frame.unit);
                    nearest_root(&frame.grid(&sp.grid), one_sided, &frame, &mut s);
                    if s.found != before {
                        best_sub = sub;
                        if any {
                            break;
                        }
                    }
                }
                if any && s.found.is_some() {
                    break;
                }
            } else {
                let (a, b) = (n.first_index, n.first_index + 1);
                let ta = slab(
                    &self.nodes[a as usize],
                    ray.org,
                    inv,
                    ray.tnear,
                    s.tmax as f32,
                );
                let tb = slab(
                    &self.nodes[b as usize],
                    ray.org,
                    inv,
                    ray.tnear,
                    s.tmax as f32,
                );
                match (ta, tb) {
                    (Some(x), Some(y)) => {
                        let (near, far) = if x <= y { (a, b) } else { (b, a) };
                        if top < STACK {
                            stack[top] = far;
                            top += 1;
                        }
                        node = near;
                        continue;
                    }
                    (Some(_), None) => {
                        node = a;
                        continue;
                    }
                    (None, Some(_)) => {
                        node = b;
                        continue;
                    }
                    (None, None) => {}
                }
            }
            // Pop the next node whose box still meets the open span.
            loop {
                if top == 0 {
                    return self.hit_of(best_sub, &s, tfar);
                }
                top -= 1;
                node = stack[top];
                if slab(
                    &self.nodes[node as usize],
                    ray.org,
                    inv,
                    ray.tnear,
                    s.tmax as f32,
                )
                .is_some()
                {
                    break;
                }
            }
        }
        self.hit_of(best_sub, &s, tfar)
    }

    fn hit_of(&self, sub: u32, s: &Search, tfar: f32) -> Option<Hit> {
        let r = s.found?;
        let sp = &self.subs[sub as usize];
        let [u0, u1, v0, v1] = sp.uv;
        Some(Hit {
            t: (r.z as f32).min(tfar),
            u: (u0 + r.s * (u1 - u0)) as f32,
            v: (v0 + r.t * (v1 - v0)) as f32,
            prim: sp.patch as i32,
        })
    }

    /// The nearer of the triangles' hit and the patches'.
    fn nearest(&self, ray: &Ray) -> Hit {
        let mut h = match &self.tris {
            Some(t) => {
                let mut h = t.intersect1(ray);
                if h.is_hit() {
                    h.prim += self.patches as i32;
                }
                h
            }
            None => Hit::MISS,
        };
        let tfar = if h.is_hit() { h.t } else { ray.tfar };
        if let Some(p) = self.patch_hit(ray, tfar, false) {
            if !h.is_hit() || p.t < h.t {
                h = p;
            }
        }
        h
    }
}

/// Levels of a BVH2 (0 for none): the traversal stack must hold one node a level.
fn depth(nodes: &[Bvh2Node]) -> usize {
    let mut deepest = 0;
    let mut todo = if nodes.is_empty() {
        vec![]
    } else {
        vec![(0u32, 1usize)]
    };
    while let Some((n, d)) = todo.pop() {
        deepest = deepest.max(d);
        let node = &nodes[n as usize];
        if node.prim_count == 0 {
            todo.push((node.first_index, d + 1));
            todo.push((node.first_index + 1, d + 1));
        }
    }
    deepest
}

/// A sub-patch's control-point box in f32, rounded outward.
fn outward_box(g: &crate::geometry::subpatch::Grid) -> Aabb {
    let (lo, hi) = hull_box(g);
    let down = |x: f64| (x as f32).next_down();
    let up = |x: f64| (x as f32).next_up();
    Aabb::new(
        glam::Vec3A::new(down(lo.x), down(lo.y), down(lo.z)),
        glam::Vec3A::new(up(hi.x), up(hi.y), up(hi.z)),
    )
}

/// The entry t of the ray into a node's box within `[tnear, tmax]`, if it meets it: the
/// slab test with the far distance scaled by `1 + 2γ₃` (Ize, "Robust BVH Ray Traversal",
/// JCGT 2013), so rounding never loses a box the ray grazes.
#[inline]
fn slab(n: &Bvh2Node, o: Vec3, inv: Vec3, tnear: f32, tmax: f32) -> Option<f32> {
    let lo = (n.min - o) * inv;
    let hi = (n.max - o) * inv;
    let (a, b) = (lo.min(hi), lo.max(hi));
    let t0 = a.max_element().max(tnear);
    let t1 = b.min_element() * (1.0 + 2.0 * GAMMA3);
    (t0 <= t1.min(tmax)).then_some(t0)
}

/// `γ₃ = 3ε / (1 − 3ε)`, ε = 2⁻²⁴.
const GAMMA3: f32 = 3.0 * (f32::EPSILON * 0.5) / (1.0 - 3.0 * (f32::EPSILON * 0.5));

impl Intersector for DirectIntersector {
    fn name(&self) -> &'static str {
        "direct"
    }
    fn triangle_count(&self) -> usize {
        self.tri_count
    }
    fn intersect1(&self, ray: &Ray) -> Hit {
        self.nearest(ray)
    }
    fn occluded1(&self, ray: &Ray) -> bool {
        if let Some(t) = &self.tris {
            if t.occluded1(ray) {
                return true;
            }
        }
        self.patch_hit(ray, ray.tfar, true).is_some()
    }
    fn intersect(&self, rays: &RayBatch, hits: &mut HitBatch, _: TraceMode, _: Coherence) {
        hits.reset(rays.len());
        for i in 0..rays.len() {
            hits.set(i, self.nearest(&rays.get(i)));
        }
    }
    fn occluded(&self, rays: &RayBatch, out: &mut Vec<bool>, _: TraceMode, _: Coherence) {
        out.clear();
        out.extend((0..rays.len()).map(|i| self.occluded1(&rays.get(i))));
    }
}
