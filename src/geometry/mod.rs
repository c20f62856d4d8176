//! Geometry: Bézier patches, meshes, tessellation. Knows nothing of the BVH.
