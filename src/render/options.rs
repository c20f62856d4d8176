//! What a render is asked for (overrides of the scene, execution settings) and what it
//! reports back.

use crate::accel::TraceMode;
use crate::scene::Scene;

/// Flags that override the scene, and execution settings.
#[derive(Clone, Debug)]
pub struct RenderOptions {
    pub width: u32,
    pub height: u32,
    pub spp: u32,
    pub max_depth: u32,
    /// Worker threads (0: all cores).
    pub threads: usize,
    /// Tile side in pixels.
    pub tile: u32,
    pub mode: TraceMode,
    /// Draw a progress bar on stderr (only shown when stderr is a terminal).
    pub progress: bool,
}

impl RenderOptions {
    pub fn from_scene(s: &Scene) -> Self {
        Self {
            width: s.settings.width,
            height: s.settings.height,
            spp: s.settings.spp,
            max_depth: s.settings.max_depth,
            threads: 0,
            tile: 32,
            mode: TraceMode::Packets,
            progress: false,
        }
    }
}

/// Rays traced by kind, and wall time.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct RenderStats {
    pub primary: u64,
    pub shadow: u64,
    pub secondary: u64,
    /// Contributions that were NaN or infinite and were kept out of the framebuffer (a bug
    /// if ever non-zero; the CLI warns).
    pub nonfinite: u64,
    /// Wall time of the render.
    pub seconds: f64,
    /// Time the tiles spent, summed over the threads; the part of it inside the
    /// intersector's calls; and the part in the shading stage (`shade`: surface frames,
    /// local terms, secondary directions). The rest is ray generation, the queues' sealing
    /// and sorting, and the shadow rays' accumulation.
    pub tile_seconds: f64,
    pub trace_seconds: f64,
    pub shade_seconds: f64,
}

impl RenderStats {
    pub fn total(&self) -> u64 {
        self.primary + self.shadow + self.secondary
    }
    pub(crate) fn add(&mut self, o: &RenderStats) {
        self.primary += o.primary;
        self.shadow += o.shadow;
        self.secondary += o.secondary;
        self.nonfinite += o.nonfinite;
        self.tile_seconds += o.tile_seconds;
        self.trace_seconds += o.trace_seconds;
        self.shade_seconds += o.shade_seconds;
    }
}
