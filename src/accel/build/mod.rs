//! BVH construction: obvhs' build into our BVH2 ([`bvh`]), its leaves as 288-byte triangle
//! blocks ([`blocks`]), and the SAH-optimal 8-wide collapse ([`wide`]).

pub mod blocks;
pub mod bvh;
pub mod wide;
