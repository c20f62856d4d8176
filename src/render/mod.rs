//! Rendering: camera rays, sorted wavefronts, Whitted shading, solid textures, framebuffer.

pub mod camera;
pub mod film;
pub mod frame;
pub mod noise;
pub mod options;
pub mod queues;
pub mod shade;
pub mod sort;
pub mod texture;
pub mod wavefront;

pub use wavefront::{render, RenderOptions, RenderStats};
