//! The ray-hit structs Embree's calls take, as Embree ≥ 4.3 lays them out.
//!
//! Layout trap: `embree4-sys` carries Embree 4.2 headers, but Embree ≥ 4.3 as shipped (with
//! instance arrays) has one more hit field, `instPrimID`, and writes it on every hit. The
//! 4.2 `RTCRayHit` (80 bytes) and `RTCRayHit16` (1280 bytes) are therefore too small; the
//! structs here carry the field (96 and 1344 bytes), and
//! [`EmbreeIntersector::new`](super::embree::EmbreeIntersector::new) refuses a library
//! whose version it does not know.

use embree4_sys as sys;

/// `RTCHit` of Embree ≥ 4.3 with one instance level and instance arrays.
#[repr(C, align(16))]
#[derive(Clone, Copy, Debug)]
pub struct RtcHit {
    pub ng: [f32; 3],
    pub u: f32,
    pub v: f32,
    pub prim_id: u32,
    pub geom_id: u32,
    pub inst_id: [u32; 1],
    pub inst_prim_id: [u32; 1],
}

/// `RTCRayHit` of Embree ≥ 4.3: 96 bytes.
#[repr(C, align(16))]
#[derive(Clone, Copy, Debug)]
pub struct RtcRayHit {
    pub ray: sys::RTCRay,
    pub hit: RtcHit,
}

/// `RTCHit16` of Embree ≥ 4.3.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct RtcHit16 {
    pub ng_x: [f32; 16],
    pub ng_y: [f32; 16],
    pub ng_z: [f32; 16],
    pub u: [f32; 16],
    pub v: [f32; 16],
    pub prim_id: [u32; 16],
    pub geom_id: [u32; 16],
    pub inst_id: [[u32; 16]; 1],
    pub inst_prim_id: [[u32; 16]; 1],
}

/// `RTCRayHit16` of Embree ≥ 4.3: 1344 bytes, 64-byte aligned.
#[repr(C, align(64))]
#[derive(Clone, Copy, Debug)]
pub struct RtcRayHit16 {
    pub ray: sys::RTCRay16,
    pub hit: RtcHit16,
}

/// The valid mask of a 16-wide call. Embree reads it with one aligned 64-byte vector load,
/// so it must be 64-byte aligned like the ray packet: a plain `[i32; 16]` on the stack is
/// 4-byte aligned, and whether it happened to be 64-byte aligned depended on the stack
/// depth, which made `bench` crash with a general protection fault inside Embree in some
/// runs and not others (dmesg: `general protection fault ... in libembree4`).
#[repr(C, align(64))]
#[derive(Clone, Copy, Debug)]
pub struct Valid16(pub [i32; 16]);

/// `RTCHit8` of Embree ≥ 4.3 (the 16-wide layout at 8 lanes).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct RtcHit8 {
    pub ng_x: [f32; 8],
    pub ng_y: [f32; 8],
    pub ng_z: [f32; 8],
    pub u: [f32; 8],
    pub v: [f32; 8],
    pub prim_id: [u32; 8],
    pub geom_id: [u32; 8],
    pub inst_id: [[u32; 8]; 1],
    pub inst_prim_id: [[u32; 8]; 1],
}

/// `RTCRayHit8` of Embree ≥ 4.3: 672 bytes, 32-byte aligned.
#[repr(C, align(32))]
#[derive(Clone, Copy, Debug)]
pub struct RtcRayHit8 {
    pub ray: sys::RTCRay8,
    pub hit: RtcHit8,
}

/// The valid mask of an 8-wide call, aligned like the ray packet (see [`Valid16`]).
#[repr(C, align(32))]
#[derive(Clone, Copy, Debug)]
pub struct Valid8(pub [i32; 8]);

const _: () = assert!(std::mem::align_of::<Valid16>() == 64);
const _: () = assert!(std::mem::align_of::<Valid8>() == 32);
const _: () = assert!(std::mem::size_of::<RtcRayHit8>() == 672);
const _: () = assert!(std::mem::size_of::<RtcRayHit>() == 96);
const _: () = assert!(std::mem::size_of::<RtcRayHit16>() == 1344);

/// `RTC_INVALID_GEOMETRY_ID`, `((unsigned int)-1)`: a cast macro that bindgen cannot
/// translate, so it is the one Embree constant spelled here. We write it into geomID
/// before each call, as Embree requires, and read it back on a miss.
pub(crate) const INVALID_ID: u32 = u32::MAX;
