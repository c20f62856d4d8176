//! BVH construction: obvhs' build into our BVH2 ([`bvh`]: [`parts`] cut and built side
//! by side, each by [`obvhs_tree`] and [`collapse`], laid out by [`nodes`], with
//! [`median`] as the fallback), its leaves as 288-byte triangle blocks
//! ([`blocks`]), and the SAH-optimal 8-wide collapse ([`wide`]); [`quality`] holds the
//! presets, [`phases`] the timings and memory and [`source`] where the triangles are read from;
//! [`box4`] is the 4-wide tree over the direct mode's sub-patch boxes.

pub mod blocks;
pub mod box4;
pub mod bvh;
pub mod collapse;
pub mod median;
pub mod nodes;
pub mod obvhs_tree;
pub mod parts;
pub mod phases;
pub mod quality;
pub mod source;
pub mod wide;
