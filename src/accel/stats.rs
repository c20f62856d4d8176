//! Traversal counters (nodes visited, triangles tested, active lanes), compiled to nothing
//! unless the tracer is instantiated with counting on: the counting traversal is a separate
//! monomorphised copy, so the normal path pays no branch and no store.

/// Counter sink; [`NoStats`] is the zero-cost one.
pub trait Stats: Default {
    fn node(&mut self, _active_lanes: u32) {}
    fn tris(&mut self, _n: u32, _active_lanes: u32) {}
    /// A packet started its walk.
    fn packet(&mut self) {}
    /// A packet handed lanes over to the single-ray walk (once per packet at most).
    fn switched(&mut self) {}
}

/// Counting switched off: every call inlines to nothing.
#[derive(Default)]
pub struct NoStats;
impl Stats for NoStats {}

/// Counts per traversal step.
#[derive(Default, Clone, Copy, Debug, serde::Serialize)]
pub struct Counters {
    /// Node visits (box tests of a node against a ray or a packet).
    pub nodes: u64,
    /// Triangle tests (one triangle against one ray or one packet).
    pub tris: u64,
    /// Sum of active lanes over node visits (divide by `nodes` for mean packet occupancy).
    pub active_lanes: u64,
    /// Packets traced.
    pub packets: u64,
    /// Packets that handed lanes over to the single-ray walk.
    pub switched: u64,
}
impl Stats for Counters {
    #[inline(always)]
    fn node(&mut self, active: u32) {
        self.nodes += 1;
        self.active_lanes += active as u64;
    }
    #[inline(always)]
    fn tris(&mut self, n: u32, _active: u32) {
        self.tris += n as u64;
    }
    #[inline(always)]
    fn packet(&mut self) {
        self.packets += 1;
    }
    #[inline(always)]
    fn switched(&mut self) {
        self.switched += 1;
    }
}

impl Counters {
    /// Node visits per ray over `rays` rays.
    pub fn nodes_per_ray(&self, rays: usize) -> f64 {
        self.nodes as f64 / rays.max(1) as f64
    }
    /// Triangle tests per ray over `rays` rays.
    pub fn tris_per_ray(&self, rays: usize) -> f64 {
        self.tris as f64 / rays.max(1) as f64
    }
    /// Mean active lanes per node visit (0 without visits).
    pub fn mean_active_lanes(&self) -> f64 {
        if self.nodes > 0 {
            self.active_lanes as f64 / self.nodes as f64
        } else {
            0.0
        }
    }
    /// Share of the packets that handed a lane over to the single-ray walk.
    pub fn switched_share(&self) -> f64 {
        self.switched as f64 / self.packets.max(1) as f64
    }

    pub fn add(&mut self, o: &Counters) {
        self.nodes += o.nodes;
        self.tris += o.tris;
        self.active_lanes += o.active_lanes;
        self.packets += o.packets;
        self.switched += o.switched;
    }
}
