//! File formats of the ray-file commands: NumPy `.npy` rays, hits and occlusion ([`npy`]).

pub mod npy;
