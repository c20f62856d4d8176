//! Acceleration: triangles in structure-of-arrays layout under a BVH, and the
//! [`Intersector`] trait that the renderer and the ray-file commands trace through.
//!
//! This layer knows nothing of shading or scene files: it sees positions and rays only.
//! Hits follow Embree's conventions: the nearest hit with `tnear <= t <= tfar`, barycentrics
//! `(u, v)` with hit point `(1-u-v) p0 + u p1 + v p2`, prim = index of the input triangle.

//!
//! - [`build`]: the obvhs build into our BVH2, the triangle blocks, the 8-wide collapse;
//! - [`traverse`]: the walks (single ray, packet, frustum, wide packet) and the one
//!   watertight triangle kernel they share;
//! - [`backends`]: the [`Intersector`]s, native and (feature `embree`) Embree 4.

pub mod backends;
pub mod build;
pub mod stats;
#[cfg(test)]
pub mod testing;
pub mod traverse;

use glam::Vec3;

pub use backends::native::NativeIntersector;
pub use build::blocks::TriangleSoa;

/// One ray: origin, direction (need not be unit length; t is in units of it) and interval.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    pub org: Vec3,
    pub dir: Vec3,
    pub tnear: f32,
    pub tfar: f32,
}

impl Ray {
    pub fn new(org: Vec3, dir: Vec3, tnear: f32, tfar: f32) -> Self {
        Self {
            org,
            dir,
            tnear,
            tfar,
        }
    }

    /// A ray the tracers accept: finite origin and direction, a non-zero direction and
    /// `0 <= tnear <= tfar` (tfar may be +inf). Any other ray is a miss, as in Embree.
    #[inline]
    pub fn is_valid(&self) -> bool {
        self.org.is_finite()
            && self.dir.is_finite()
            && self.dir != Vec3::ZERO
            && self.tnear >= 0.0
            && self.tnear <= self.tfar
            && !self.tfar.is_nan()
    }
}

/// The record of one traced ray. A miss is `t = +inf, u = v = 0, prim = -1`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    pub t: f32,
    pub u: f32,
    pub v: f32,
    pub prim: i32,
}

impl Hit {
    pub const MISS: Hit = Hit {
        t: f32::INFINITY,
        u: 0.0,
        v: 0.0,
        prim: -1,
    };
    #[inline]
    pub fn is_hit(&self) -> bool {
        self.prim >= 0
    }
}

/// Rays in structure-of-arrays layout, the unit that queues hand to an [`Intersector`].
#[derive(Clone, Debug, Default)]
pub struct RayBatch {
    pub ox: Vec<f32>,
    pub oy: Vec<f32>,
    pub oz: Vec<f32>,
    pub dx: Vec<f32>,
    pub dy: Vec<f32>,
    pub dz: Vec<f32>,
    pub tnear: Vec<f32>,
    pub tfar: Vec<f32>,
}

impl RayBatch {
    pub fn with_capacity(n: usize) -> Self {
        let v = || Vec::with_capacity(n);
        Self {
            ox: v(),
            oy: v(),
            oz: v(),
            dx: v(),
            dy: v(),
            dz: v(),
            tnear: v(),
            tfar: v(),
        }
    }
    pub fn len(&self) -> usize {
        self.ox.len()
    }
    pub fn is_empty(&self) -> bool {
        self.ox.is_empty()
    }
    pub fn clear(&mut self) {
        for v in self.columns_mut() {
            v.clear();
        }
    }
    pub fn push(&mut self, r: Ray) {
        self.ox.push(r.org.x);
        self.oy.push(r.org.y);
        self.oz.push(r.org.z);
        self.dx.push(r.dir.x);
        self.dy.push(r.dir.y);
        self.dz.push(r.dir.z);
        self.tnear.push(r.tnear);
        self.tfar.push(r.tfar);
    }
    #[inline(always)]
    pub fn get(&self, i: usize) -> Ray {
        Ray {
            org: Vec3::new(self.ox[i], self.oy[i], self.oz[i]),
            dir: Vec3::new(self.dx[i], self.dy[i], self.dz[i]),
            tnear: self.tnear[i],
            tfar: self.tfar[i],
        }
    }
    /// The eight columns in file order: ox oy oz dx dy dz tnear tfar.
    pub(crate) fn columns_mut(&mut self) -> [&mut Vec<f32>; 8] {
        [
            &mut self.ox,
            &mut self.oy,
            &mut self.oz,
            &mut self.dx,
            &mut self.dy,
            &mut self.dz,
            &mut self.tnear,
            &mut self.tfar,
        ]
    }
    /// Appends every ray of `other`.
    pub fn append(&mut self, other: &RayBatch) {
        for (c, o) in self.columns_mut().into_iter().zip(other.columns()) {
            c.extend_from_slice(o);
        }
    }
    pub(crate) fn columns(&self) -> [&Vec<f32>; 8] {
        [
            &self.ox,
            &self.oy,
            &self.oz,
            &self.dx,
            &self.dy,
            &self.dz,
            &self.tnear,
            &self.tfar,
        ]
    }
    /// A copy of the rays `start .. end`.
    pub fn range(&self, start: usize, end: usize) -> RayBatch {
        self.map_columns(|c| c[start..end].to_vec())
    }
    /// The rays `start .. end` copied into `dst`, whose columns keep their capacity: a
    /// buffer reused chunk after chunk allocates (and faults in) nothing new.
    pub fn copy_range_into(&self, start: usize, end: usize, dst: &mut RayBatch) {
        let pairs = [
            (&self.ox, &mut dst.ox),
            (&self.oy, &mut dst.oy),
            (&self.oz, &mut dst.oz),
            (&self.dx, &mut dst.dx),
            (&self.dy, &mut dst.dy),
            (&self.dz, &mut dst.dz),
            (&self.tnear, &mut dst.tnear),
            (&self.tfar, &mut dst.tfar),
        ];
        for (src, d) in pairs {
            d.clear();
            d.extend_from_slice(&src[start..end]);
        }
    }
    /// The rays in the order `perm` gives (`out[i] = self[perm[i]]`).
    pub fn permuted(&self, perm: &[u32]) -> RayBatch {
        self.map_columns(|c| perm.iter().map(|&p| c[p as usize]).collect())
    }
    /// The batch whose every column is `f` of this batch's column.
    fn map_columns(&self, f: impl Fn(&[f32]) -> Vec<f32>) -> RayBatch {
        RayBatch {
            ox: f(&self.ox),
            oy: f(&self.oy),
            oz: f(&self.oz),
            dx: f(&self.dx),
            dy: f(&self.dy),
            dz: f(&self.dz),
            tnear: f(&self.tnear),
            tfar: f(&self.tfar),
        }
    }
    pub fn from_rays(rays: &[Ray]) -> Self {
        let mut b = Self::with_capacity(rays.len());
        b.extend_from_rays(rays);
        b
    }
    /// Appends `rays`, one pass per column: a column grows once, where [`RayBatch::push`]
    /// checks eight capacities per ray.
    pub fn extend_from_rays(&mut self, rays: &[Ray]) {
        self.ox.extend(rays.iter().map(|r| r.org.x));
        self.oy.extend(rays.iter().map(|r| r.org.y));
        self.oz.extend(rays.iter().map(|r| r.org.z));
        self.dx.extend(rays.iter().map(|r| r.dir.x));
        self.dy.extend(rays.iter().map(|r| r.dir.y));
        self.dz.extend(rays.iter().map(|r| r.dir.z));
        self.tnear.extend(rays.iter().map(|r| r.tnear));
        self.tfar.extend(rays.iter().map(|r| r.tfar));
    }
}

/// Hits in structure-of-arrays layout, parallel to a [`RayBatch`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct HitBatch {
    pub t: Vec<f32>,
    pub u: Vec<f32>,
    pub v: Vec<f32>,
    pub prim: Vec<i32>,
}

impl HitBatch {
    /// `n` misses.
    pub fn misses(n: usize) -> Self {
        Self {
            t: vec![f32::INFINITY; n],
            u: vec![0.0; n],
            v: vec![0.0; n],
            prim: vec![-1; n],
        }
    }
    pub fn len(&self) -> usize {
        self.t.len()
    }
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
    /// Resizes to `n` misses, keeping the allocation.
    pub fn reset(&mut self, n: usize) {
        self.t.clear();
        self.t.resize(n, f32::INFINITY);
        self.u.clear();
        self.u.resize(n, 0.0);
        self.v.clear();
        self.v.resize(n, 0.0);
        self.prim.clear();
        self.prim.resize(n, -1);
    }
    #[inline]
    pub fn get(&self, i: usize) -> Hit {
        Hit {
            t: self.t[i],
            u: self.u[i],
            v: self.v[i],
            prim: self.prim[i],
        }
    }
    #[inline]
    pub fn set(&mut self, i: usize, h: Hit) {
        self.as_mut().set(i, h)
    }
}

/// Hit columns to write into, borrowed: a whole [`HitBatch`] ([`HitBatch::as_mut`]) or
/// the slots of one chunk of a caller's output. Invariant: the four columns have one length.
pub struct HitsMut<'a> {
    pub t: &'a mut [f32],
    pub u: &'a mut [f32],
    pub v: &'a mut [f32],
    pub prim: &'a mut [i32],
}

impl HitsMut<'_> {
    /// Every slot a miss (t = ∞, u = v = 0, prim = −1).
    pub fn reset(&mut self) {
        self.t.fill(f32::INFINITY);
        self.u.fill(0.0);
        self.v.fill(0.0);
        self.prim.fill(-1);
    }
    #[inline]
    pub fn set(&mut self, i: usize, h: Hit) {
        self.t[i] = h.t;
        self.u[i] = h.u;
        self.v[i] = h.v;
        self.prim[i] = h.prim;
    }
    pub fn len(&self) -> usize {
        self.t.len()
    }
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
}

impl HitBatch {
    /// The columns, borrowed.
    pub fn as_mut(&mut self) -> HitsMut<'_> {
        HitsMut {
            t: &mut self.t,
            u: &mut self.u,
            v: &mut self.v,
            prim: &mut self.prim,
        }
    }
}

/// How a batch is traced: as SIMD packets of [`crate::math::lanes::LANES`] rays, or ray by
/// ray (the single-ray kernel). Both give the same hits up to ties.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum TraceMode {
    #[default]
    Packets,
    Single,
}

/// Hint about the batch's coherence: the native packets take the frustum walk on coherent
/// batches, and Embree gets `RTC_RAY_QUERY_FLAG_COHERENT`. Results never depend on it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Coherence {
    Coherent,
    #[default]
    Incoherent,
}

impl Coherence {
    /// Packets sampled by [`Coherence::detect`]: 16, spread over the batch. The decision is
    /// timed with every queue, and each sample touches a cold line in each of the batch's
    /// columns: with 64 the detection took 3.4 % of a camera-ray kernel loop's samples
    /// (AVX-512 machine, perf), and 16 made camera packets 1.03× (teapot 262 k, median of 8
    /// pairs) and 1.05× (recursive scene) faster. Camera queues are coherent in every
    /// packet, surface queues in none, so 14 of 16 decides them as 56 of 64 did.
    const SAMPLES: usize = 16;

    /// Decides a batch's coherence from its rays, as a caller that knows nothing of them
    /// (`trace` on a ray file) must: coherent when at least 7 of 8 sampled packets of
    /// [`LANES`](crate::math::lanes::LANES) consecutive rays share one origin (to 2^-16 of
    /// its magnitude, so a pinhole camera's tiles and rows pass) and one direction octant.
    /// Rays that start on a surface (shadow, reflection) have spread origins and are not:
    /// the frustum bound of such a packet is loose (see `frustum::Frustum::for_packet`).
    #[must_use]
    pub fn detect(rays: &RayBatch) -> Coherence {
        Self::detect_in(rays, 0..rays.len())
    }

    /// [`Coherence::detect`] of the rays `range` of the batch, read in place (the same
    /// decision as on a copy of them).
    #[must_use]
    pub fn detect_in(rays: &RayBatch, range: std::ops::Range<usize>) -> Coherence {
        let lanes = crate::math::lanes::LANES;
        let packets = range.len() / lanes;
        if packets == 0 {
            return Coherence::Incoherent;
        }
        let step = (packets / Self::SAMPLES).max(1);
        let (mut seen, mut coherent) = (0usize, 0usize);
        for p in (0..packets).step_by(step).take(Self::SAMPLES) {
            seen += 1;
            coherent += Self::packet_is_coherent(rays, range.start + p * lanes, lanes) as usize;
        }
        if coherent * 8 >= seen * 7 {
            Coherence::Coherent
        } else {
            Coherence::Incoherent
        }
    }

    /// One shared origin and one direction octant among rays `start .. start + n`.
    fn packet_is_coherent(rays: &RayBatch, start: usize, n: usize) -> bool {
        let r0 = rays.get(start);
        let tol = r0.org.abs().max_element().max(1.0) * (1.0 / 65536.0);
        let octant = |d: Vec3| (d.x < 0.0, d.y < 0.0, d.z < 0.0);
        (start..start + n).all(|i| {
            let r = rays.get(i);
            r.is_valid()
                && (r.org - r0.org).abs().max_element() <= tol
                && octant(r.dir) == octant(r0.dir)
        })
    }
}

/// A ray tracer over a fixed triangle set: nearest hit and occlusion, for single rays and
/// for batches. Dispatch is per batch, never per ray: callers hold `&dyn Intersector` and
/// hand it whole queues.
pub trait Intersector: Sync {
    /// Backend name, as the CLI spells it.
    fn name(&self) -> &'static str;
    /// The native backend itself, for the drivers' in-place paths
    /// ([`NativeIntersector::intersect_range`]); `None` for any other backend.
    fn as_native(&self) -> Option<&NativeIntersector> {
        None
    }
    /// Number of triangles.
    fn triangle_count(&self) -> usize;
    /// Nearest hit of one ray.
    #[must_use]
    fn intersect1(&self, ray: &Ray) -> Hit;
    /// Whether anything lies in `[tnear, tfar]` along the ray.
    #[must_use]
    fn occluded1(&self, ray: &Ray) -> bool;
    /// Nearest hits of a batch (hits is resized to the batch).
    fn intersect(&self, rays: &RayBatch, hits: &mut HitBatch, mode: TraceMode, coh: Coherence);
    /// Occlusion of a batch (out is resized to the batch).
    fn occluded(&self, rays: &RayBatch, out: &mut Vec<bool>, mode: TraceMode, coh: Coherence);
    /// Nearest hits, traced in the order `order` (a permutation of `0..rays.len()`, e.g. a
    /// sort for coherence); `hits[i]` is ray `i`'s hit whatever the order. The default
    /// copies the rays into that order, traces them and puts the hits back.
    fn intersect_ordered(
        &self,
        rays: &RayBatch,
        order: &[u32],
        hits: &mut HitBatch,
        mode: TraceMode,
        coh: Coherence,
    ) {
        check_order(rays, order);
        let mut sorted = HitBatch::default();
        self.intersect(&rays.permuted(order), &mut sorted, mode, coh);
        unpermute_hits(order, &sorted, hits);
    }
    /// Occlusion traced in the order `order`; `out[i]` is ray `i`'s answer.
    fn occluded_ordered(
        &self,
        rays: &RayBatch,
        order: &[u32],
        out: &mut Vec<bool>,
        mode: TraceMode,
        coh: Coherence,
    ) {
        check_order(rays, order);
        let mut sorted = Vec::new();
        self.occluded(&rays.permuted(order), &mut sorted, mode, coh);
        unpermute(order, &sorted, out);
    }
}

/// Hits traced in the order `order` put back in ray order: `hits[order[j]] = sorted[j]`.
pub fn unpermute_hits(order: &[u32], sorted: &HitBatch, hits: &mut HitBatch) {
    hits.reset(order.len());
    for (j, &i) in order.iter().enumerate() {
        hits.set(i as usize, sorted.get(j));
    }
}

/// Answers traced in the order `order` put back in ray order: `out[order[j]] = sorted[j]`.
pub fn unpermute<T: Copy + Default>(order: &[u32], sorted: &[T], out: &mut Vec<T>) {
    out.clear();
    out.resize(order.len(), T::default());
    for (j, &i) in order.iter().enumerate() {
        out[i as usize] = sorted[j];
    }
}

/// An order must name every ray of its batch (it is not checked to be a permutation: a
/// repeated index only traces that ray twice).
#[inline]
pub(crate) fn check_order(rays: &RayBatch, order: &[u32]) {
    assert_eq!(
        order.len(),
        rays.len(),
        "an order names every ray of its batch"
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::lanes::LANES;

    fn batch(f: impl Fn(usize) -> Ray, n: usize) -> RayBatch {
        RayBatch::from_rays(&(0..n).map(f).collect::<Vec<_>>())
    }

    #[test]
    fn camera_rays_are_coherent_and_surface_rays_are_not() {
        let n = 64 * LANES;
        // A pinhole camera far from the origin: one origin, one octant per row segment.
        let cam = Vec3::new(100.0, 50.0, -300.0);
        let pin = batch(
            |i| {
                Ray::new(
                    cam,
                    Vec3::new(0.1 + i as f32 * 1e-4, 0.2, 1.0),
                    0.0,
                    f32::INFINITY,
                )
            },
            n,
        );
        assert_eq!(Coherence::detect(&pin), Coherence::Coherent);
        // Origins spread over a surface, as shadow and reflection rays start.
        let surf = batch(
            |i| Ray::new(Vec3::new(i as f32 * 0.01, 0.0, 0.0), Vec3::Y, 0.0, 1.0),
            n,
        );
        assert_eq!(Coherence::detect(&surf), Coherence::Incoherent);
        // One origin but directions over all octants.
        let star = batch(
            |i| {
                let s = |b: usize| if i >> b & 1 == 1 { -1.0 } else { 1.0 };
                Ray::new(cam, Vec3::new(s(0), s(1), s(2)), 0.0, 1.0)
            },
            n,
        );
        assert_eq!(Coherence::detect(&star), Coherence::Incoherent);
        // Fewer rays than a packet: nothing to gain, incoherent.
        assert_eq!(
            Coherence::detect(&pin.range(0, LANES - 1)),
            Coherence::Incoherent
        );
    }
}
