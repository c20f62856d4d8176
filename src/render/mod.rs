//! Rendering: camera rays, sorted wavefronts, Whitted shading, solid textures, framebuffer.

pub mod camera;
pub mod film;
pub mod frame;
pub mod noise;
pub mod shade;
pub mod texture;
pub mod wavefront;

pub use wavefront::{render, RenderOptions, RenderStats};
