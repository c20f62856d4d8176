//! The [`Intersector`](super::Intersector) backends: [`native`] (our BVH and kernels) and,
//! with the `embree` feature, `embree` (Intel Embree 4, the project's only FFI).

#[cfg(feature = "embree")]
pub mod embree;
pub mod native;
