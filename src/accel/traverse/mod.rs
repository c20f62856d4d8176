//! Traversal: single rays over the 8-wide tree ([`single`]), packets over the BVH2
//! ([`packet`]), coherent packets by frustum ([`frustum`]), occlusion packets over the wide
//! tree ([`wide_packet`]), and the one watertight triangle kernel they share ([`triangle`]).

pub mod frustum;
pub mod packet;
pub mod single;
pub mod stack;
pub mod triangle;
pub mod wide_packet;
