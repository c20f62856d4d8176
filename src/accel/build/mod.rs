//! BVH construction: obvhs' build into our BVH2 ([`bvh`]: [`obvhs_tree`], [`collapse`],
//! [`nodes`], with [`median`] as the fallback), its leaves as 288-byte triangle blocks
//! ([`blocks`]), and the SAH-optimal 8-wide collapse ([`wide`]); [`quality`] holds the
//! presets and [`phases`] the timings.

pub mod blocks;
pub mod bvh;
pub mod collapse;
pub mod median;
pub mod nodes;
pub mod obvhs_tree;
pub mod phases;
pub mod quality;
pub mod wide;
