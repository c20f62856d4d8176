//! Numeric floor of the project: SIMD lanes and the optics formulas of Dolezal's paper.

pub mod lanes;
pub mod optics;
pub mod rng;

pub use glam::Vec3;
