//! File formats of the ray-file commands: NumPy `.npy` rays, hits and occlusion ([`npy`]),
//! and how every output reaches its path whole ([`output`]).

pub mod npy;
pub mod output;
