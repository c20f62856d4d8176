//! The native backend's counting instantiation behind the trait (`render --stats`).

use super::native::NativeIntersector;
use crate::accel::stats::Counters;
use crate::accel::{check_order, Coherence, Hit, HitBatch, Intersector, Ray, RayBatch, TraceMode};

/// The native backend with its counting instantiation: every batch traced through it adds
/// its traversal counters (nodes, triangle tests, active lanes) to a shared total, one lock
/// per batch. For `render --stats`, which renders a second, counted time: the timed path
/// pays nothing.
pub struct Counting<'a> {
    pub native: &'a NativeIntersector,
    pub counters: std::sync::Mutex<Counters>,
    /// Rays traced through the batch calls.
    pub rays: std::sync::atomic::AtomicU64,
}

impl<'a> Counting<'a> {
    pub fn new(native: &'a NativeIntersector) -> Self {
        Self {
            native,
            counters: std::sync::Mutex::new(Counters::default()),
            rays: std::sync::atomic::AtomicU64::new(0),
        }
    }
    fn add(&self, c: &Counters, rays: usize) {
        if let Ok(mut t) = self.counters.lock() {
            t.add(c);
        }
        self.rays
            .fetch_add(rays as u64, std::sync::atomic::Ordering::Relaxed);
    }
}

impl Intersector for Counting<'_> {
    fn name(&self) -> &'static str {
        "native"
    }
    fn triangle_count(&self) -> usize {
        self.native.triangle_count()
    }
    fn intersect1(&self, ray: &Ray) -> Hit {
        self.native.intersect1(ray)
    }
    fn occluded1(&self, ray: &Ray) -> bool {
        self.native.occluded1(ray)
    }
    fn intersect(&self, rays: &RayBatch, hits: &mut HitBatch, mode: TraceMode, coh: Coherence) {
        let mut c = Counters::default();
        self.native.intersect_with(rays, hits, mode, coh, &mut c);
        self.add(&c, rays.len());
    }
    fn occluded(&self, rays: &RayBatch, out: &mut Vec<bool>, mode: TraceMode, coh: Coherence) {
        let mut c = Counters::default();
        self.native.occluded_with(rays, out, mode, coh, &mut c);
        self.add(&c, rays.len());
    }
    fn intersect_ordered(
        &self,
        rays: &RayBatch,
        order: &[u32],
        hits: &mut HitBatch,
        mode: TraceMode,
        coh: Coherence,
    ) {
        check_order(rays, order);
        let mut c = Counters::default();
        self.native
            .intersect_ordered_with(rays, order, hits, mode, coh, &mut c);
        self.add(&c, rays.len());
    }
    fn occluded_ordered(
        &self,
        rays: &RayBatch,
        order: &[u32],
        out: &mut Vec<bool>,
        mode: TraceMode,
        coh: Coherence,
    ) {
        check_order(rays, order);
        let mut c = Counters::default();
        self.native
            .occluded_ordered_with(rays, order, out, mode, coh, &mut c);
        self.add(&c, rays.len());
    }
}
