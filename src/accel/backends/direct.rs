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

use crate::accel::build::box4::{Box4Tree, Node4};
use crate::accel::build::bvh::{BuildError, BuildQuality};
use crate::accel::traverse::box4::{stack, walk, Stack, STACK};
use crate::accel::traverse::patch::{hinted_root, nearest_root, one_sided_root, RayFrame, Search};
use crate::accel::{
    Coherence, Hit, HitBatch, Intersector, NativeIntersector, Ray, RayBatch, TraceMode,
};
use crate::geometry::subpatch::{hull_box, subdivide, SubPatch, Subdivision};
use crate::geometry::Patch;
use glam::Vec3;
use obvhs::aabb::Aabb;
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
    /// The 4-wide tree over the sub-patches' boxes (its order: leaf slot → sub-patch).
    tree: Box4Tree,
    subs: Vec<SubPatch>,
    patches: usize,
    tris: Option<NativeIntersector>,
    tri_count: usize,
    /// Centre and largest extent of the sub-patches' boxes.
    centre: glam::DVec3,
    extent: f64,
}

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
        let tree = if boxes.is_empty() {
            Box4Tree::default()
        } else {
            let bvh = PlocBuilder::new().build(
                PlocSearchDistance::Medium,
                &boxes,
                (0..boxes.len() as u32).collect(),
                SortPrecision::U64,
                1,
            );
            Box4Tree::from_bvh2(&bvh)
        };
        let deep = tree.depth();
        if 3 * deep + 4 >= STACK {
            return Err(BuildError::TooDeep(deep));
        }
        let tris_accel = if tris.is_empty() {
            None
        } else {
            Some(NativeIntersector::new(tris, BuildQuality::default())?)
        };
        Ok(DirectIntersector {
            tree,
            subs,
            patches: patches.len(),
            tris: tris_accel,
            tri_count: tris.len(),
            centre: ((extent.0 + extent.1) * 0.5).as_dvec3(),
            extent: size,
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
            + self.tree.nodes.len() * std::mem::size_of::<Node4>()
            + self.tree.order.len() * 4
            + self
                .tris
                .as_ref()
                .map_or(0, |t| t.memory().iter().map(|m| m.1).sum::<usize>())
    }

    /// The nearest patch root of `ray` in `[tnear, tfar]`, or any one if `any`.
    /// `hint`: the sub-patch and local parameters the previous ray of the stream met,
    /// tried first (a root there bounds the walk from the start), and updated.
    fn patch_hit(
        &self,
        ray: &Ray,
        tfar: f32,
        any: bool,
        stack: &mut Stack,
        hint: &mut Option<(u32, f64, f64)>,
    ) -> Option<Hit> {
        if self.tree.nodes.is_empty() || !ray.is_valid() || tfar < ray.tnear {
            return None;
        }
        let frame = RayFrame::new(ray.org, ray.dir);
        let (o64, d64) = (ray.org.as_dvec3(), ray.dir.as_dvec3());
        let mut s = Search::new(ray.tnear, tfar, any);
        let mut best_sub = u32::MAX;
        // The hinted sub-patch's root, found first, bounds the walk: boxes beyond it are
        // culled. The walk still finds that root itself, from its own start, so that the
        // answer's bits do not depend on the ray before; the hinted one stands only if the
        // walk found none (a Newton that settled from one start and not the other).
        let mut hinted = None;
        if let Some((sub, hs, ht)) = *hint {
            let sp = &self.subs[sub as usize];
            if sp.cone.one_sided(frame.unit) {
                if let Some(r) = hinted_root(&sp.lanes, o64, d64, (hs, ht), &s) {
                    if any {
                        s.found = Some(r);
                        return self.hit_of(sub, &s, tfar);
                    }
                    s.tmax = (r.z * (1.0 + 1e-9)).min(tfar as f64);
                    hinted = Some((sub, r));
                }
            }
        }
        // The frame's rounding is relative to the distances from the origin: bounded by the
        // scene's extent plus the origin's distance from it.
        let scale = self.extent + (ray.org.as_dvec3() - self.centre).abs().max_element();
        walk(
            &self.tree,
            stack,
            ray.org,
            ray.dir,
            ray.tnear,
            (s.tmax as f32).next_up().min(tfar),
            |first, count, _| {
                for k in first..first + count {
                    let sub = self.tree.order[k as usize];
                    let sp = &self.subs[sub as usize];
                    // The sub-patch's slab along its normal axis: thin, it culls most of what
                    // its box lets through.
                    match sp.slab_span(o64, d64) {
                        Some((a, b)) if b >= s.tnear && a <= s.tmax => {}
                        _ => continue,
                    }
                    if !frame.may_meet(&sp.lanes, scale) {
                        continue;
                    }
                    let before = s.found;
                    let one_sided = sp.cone.one_sided(frame.unit);
                    if !(one_sided && one_sided_root(&sp.grid, &sp.lanes, o64, d64, &mut s)) {
                        nearest_root(&frame.grid(&sp.grid), one_sided, &frame, &mut s);
                    }
                    if s.found != before {
                        best_sub = sub;
                        if any {
                            return None;
                        }
                    }
                }
                // Rounded up, so that a box entered exactly at the nearest root is still walked.
                Some((s.tmax as f32).next_up().min(tfar))
            },
        );
        if let (None, Some((sub, r))) = (s.found, hinted) {
            s.found = Some(r);
            best_sub = sub;
        }
        if let Some(r) = s.found {
            *hint = Some((best_sub, r.s, r.t));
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
    fn nearest(&self, ray: &Ray, stack: &mut Stack, hint: &mut Option<(u32, f64, f64)>) -> Hit {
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
        if let Some(p) = self.patch_hit(ray, tfar, false, stack, hint) {
            if !h.is_hit() || p.t < h.t {
                h = p;
            }
        }
        h
    }
}

impl DirectIntersector {
    fn occludes(&self, ray: &Ray, stack: &mut Stack, hint: &mut Option<(u32, f64, f64)>) -> bool {
        if let Some(t) = &self.tris {
            if t.occluded1(ray) {
                return true;
            }
        }
        self.patch_hit(ray, ray.tfar, true, stack, hint).is_some()
    }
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

impl Intersector for DirectIntersector {
    fn name(&self) -> &'static str {
        "direct"
    }
    fn triangle_count(&self) -> usize {
        self.tri_count
    }
    fn intersect1(&self, ray: &Ray) -> Hit {
        self.nearest(ray, &mut stack(), &mut None)
    }
    fn occluded1(&self, ray: &Ray) -> bool {
        self.occludes(ray, &mut stack(), &mut None)
    }
    /// Ray by ray. Nearest hits take no hint: the walk meets the near sub-patch first
    /// anyway, and the hinted Newton's cost was not won back (camera rays 3.32 → 2.62
    /// Mrays/s with it).
    fn intersect(&self, rays: &RayBatch, hits: &mut HitBatch, _: TraceMode, _: Coherence) {
        hits.reset(rays.len());
        let mut st = stack();
        for i in 0..rays.len() {
            hits.set(i, self.nearest(&rays.get(i), &mut st, &mut None));
        }
    }
    /// Ray by ray, each trying first the sub-patch the previous occluded ray met (shadow
    /// rays of neighbouring pixels cross the same one): a root there ends the search
    /// (shadow rays 1.81 → 2.50 Mrays/s).
    fn occluded(&self, rays: &RayBatch, out: &mut Vec<bool>, _: TraceMode, _: Coherence) {
        let (mut st, mut hint) = (stack(), None);
        out.clear();
        out.extend((0..rays.len()).map(|i| self.occludes(&rays.get(i), &mut st, &mut hint)));
    }
}
