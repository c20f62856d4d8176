//! Geometry: bicubic Bézier patches, triangle meshes and tessellation. Knows nothing of the
//! BVH: everything here ends as a [`mesh::TriMesh`].

pub mod bezier;
pub mod mesh;
pub mod orient;
pub mod refine;
pub mod shapes;
pub mod subpatch;
pub mod tessellate;

pub use bezier::Patch;
pub use mesh::TriMesh;
