//! packtrace: a data-oriented Whitted ray tracer for bicubic Bézier-patch scenes.
//!
//! # The front door
//! Load a [`Scene`], build a [`Tracer`] over it, then trace, test occlusion or render:
//!
//! ```
//! use packtrace::{Backend, Limits, Scene, TraceOptions};
//! let scene = Scene::load("scenes/teapot.toml".as_ref(), &Limits::default())?;
//! let tracer = scene.tracer(Backend::Native)?;
//! // Rays from a RAYS.npy file come in by `packtrace::read_rays`; these are the camera's.
//! let rays = packtrace::rays::make_rays(&scene, packtrace::RayKind::Primary, 0, 1, (32, 24), 1)
//!     .expect("camera rays");
//! let hits = tracer.trace(&rays, &TraceOptions { threads: 1, ..Default::default() });
//! assert_eq!(hits.len(), rays.len());
//! # Ok::<(), packtrace::Error>(())
//! ```
//!
//! Every parallel phase (load, build, trace, render) runs on the pool of
//! [`with_threads`], so a thread count bounds the whole call.
//!
//! # The data flow
//! (see `docs/DESIGN.md`) [`scene`] reads a TOML scene into a [`Scene`]; [`geometry`]
//! tessellates patches and meshes into one triangle list; [`accel`] stores the triangles as
//! structure-of-arrays under a BVH and traces rays singly or as SIMD packets behind the
//! [`accel::Intersector`] trait; [`render`] generates camera rays, traces them as sorted
//! wavefronts and shades them with the Phong/Whitted model of M. Dolezal, "Realistic
//! rendering using ray tracing" (Technical University of Brno).
//!
//! Layering: `math` is the floor; `accel` knows nothing of shading or scene files;
//! `geometry` knows nothing of the BVH; [`cli`] only parses arguments and prints.

pub mod accel;
pub mod bench;
pub mod check;
pub mod cli;
pub mod driver;
pub mod error;
pub mod geometry;
pub mod io;
pub mod math;
pub mod pool;
pub mod rays;
pub mod render;
pub mod scene;
pub mod stream;
pub mod tracer;

pub use error::Error;
pub use pool::with_threads;
pub use rays::RayKind;
pub use render::{RenderOptions, RenderStats};
pub use scene::{Limits, Scene};
pub use stream::{read_rays, trace_file, StreamOptions, StreamReport};
pub use tracer::{Backend, Order, Paths, TraceOptions, TraceReport, Tracer};
