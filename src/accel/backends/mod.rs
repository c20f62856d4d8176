//! The [`Intersector`](super::Intersector) backends: [`native`] (our BVH and kernels, with
//! [`order`], [`f64_lanes`], the barycentric stage [`refine`] and its counting twin
//! [`counting`]) and, with the `embree` feature, `embree` (Intel Embree 4, the project's
//! only FFI); [`isa`] names the instruction set each one runs.

pub mod counting;
pub mod direct;
#[cfg(feature = "embree")]
pub mod embree;
#[cfg(feature = "embree")]
pub mod embree_layout;
#[cfg(feature = "embree")]
pub mod embree_packets;
pub mod f64_lanes;
pub mod isa;
pub mod native;
pub mod order;
pub mod refine;
