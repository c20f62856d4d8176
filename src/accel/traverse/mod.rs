//! Traversal: single rays over the 8-wide tree ([`single`]), packets over the BVH2
//! ([`packet`]), coherent packets by frustum ([`frustum`]), occlusion packets over the wide
//! tree ([`wide_packet`]), and what they share: the one watertight triangle kernel
//! ([`triangle`]), the sheared one-ray set-up and leaf test ([`sheared`]), the prefetches
//! ([`prefetch`]) and the stacks ([`stack`]).

pub mod box4;
pub mod frustum;
pub mod packet;
pub mod patch;
pub mod prefetch;
pub mod sheared;
pub mod single;
pub mod stack;
pub mod triangle;
pub mod wide_packet;
