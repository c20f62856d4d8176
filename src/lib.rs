//! packtrace: a data-oriented Whitted ray tracer for bicubic Bézier-patch scenes.
//!
//! Data flow (see `docs/DESIGN.md`): [`scene`] reads a TOML scene into a [`scene::Scene`];
//! [`geometry`] tessellates patches and meshes into one triangle list; [`accel`] stores the
//! triangles as structure-of-arrays under a BVH and traces rays singly or as SIMD packets
//! behind the [`accel::Intersector`] trait; [`render`] generates camera rays, traces them as
//! sorted wavefronts and shades them with the Phong/Whitted model of the seed paper.
//!
//! Layering: `math` is the floor; `accel` knows nothing of shading or scene files;
//! `geometry` knows nothing of the BVH.

pub mod accel;
pub mod bench;
pub mod check;
pub mod cli;
pub mod geometry;
pub mod io;
pub mod math;
pub mod rays;
pub mod render;
pub mod scene;
