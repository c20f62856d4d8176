//! Embree's packet calls of one width K, for K = 8 (its native width with AVX2) and
//! K = 16 (with AVX-512): loading K rays, `rtcIntersectK` and `rtcOccludedK`, one body
//! for both widths.

use super::embree::EmbreeIntersector;
use super::embree_layout::*;
use crate::accel::{Hit, HitBatch, RayBatch};
use embree4_sys as sys;

/// A batch's packet struct with room after it. A lib test of the 16-wide calls on this
/// AVX2 machine (`packet_calls_work_at_any_stack_depth`) once died of a read fault inside a
/// shared library at the first byte of a page of its thread's heap (once in about 60 runs;
/// the kernel log's fault address, page-aligned, 215 MB below the stack): a vector read
/// past the end of a heap block. Our structs are the one heap memory those calls read, so
/// each is allocated with [`ROOM`] bytes to spare, which Embree may read and never writes
/// (the write test, `embree_writes_nothing_past_our_rayhit_structs`, stands).
#[repr(C)]
struct Padded<T> {
    v: T,
    _room: [u8; ROOM],
}

/// Bytes after a packet struct: four 64-byte vectors.
const ROOM: usize = 256;

/// The packet calls of one width K: loading K rays, `rtcIntersectK` and `rtcOccludedK`.
/// One body for both widths (8: Embree's native width with AVX2, 16: with AVX-512).
macro_rules! packet_calls {
    ($k:literal, $Ray:ty, $RayHit:ident, $SysRayHit:ty, $Valid:ident, $rtc_intersect:path,
     $rtc_occluded:path, $load:ident, $intersect:ident, $occluded:ident,
     $intersect_all:ident, $occluded_all:ident) => {
        impl EmbreeIntersector {
            /// Every ray of `rays` in packets of K. One packet struct per batch (a heap
            /// allocation per packet cost Embree up to a third of its shadow-packet rate
            /// under glibc malloc).
            pub(crate) fn $intersect_all(
                &self,
                rays: &RayBatch,
                hits: &mut HitBatch,
                args: &mut sys::RTCIntersectArguments,
            ) {
                // SAFETY: all-zero is a valid ray-hit bit pattern (plain floats and ints,
                // and the padding bytes); Box honours the type's alignment.
                let mut rh: Box<Padded<$RayHit>> = Box::new(unsafe { std::mem::zeroed() });
                for start in (0..rays.len()).step_by($k) {
                    self.$intersect(rays, start, hits, &mut rh.v, args);
                }
            }

            /// Occlusion of every ray of `rays` in packets of K, one packet struct per batch.
            pub(crate) fn $occluded_all(
                &self,
                rays: &RayBatch,
                out: &mut [bool],
                args: &mut sys::RTCOccludedArguments,
            ) {
                // SAFETY: all-zero is a valid ray (plain floats and ints, and the padding
                // bytes); Box honours the type's alignment.
                let mut r: Box<Padded<$Ray>> = Box::new(unsafe { std::mem::zeroed() });
                for start in (0..rays.len()).step_by($k) {
                    self.$occluded(rays, start, out, &mut r.v, args);
                }
            }

            /// Loads up to K rays from `start` into `rk`, the step both packet calls share:
            /// returns how many rays were taken and Embree's valid mask (-1 for a ray the tracers
            /// accept, 0 for an invalid one, which Embree must not touch, and for missing lanes).
            pub(crate) fn $load(rays: &RayBatch, start: usize, rk: &mut $Ray) -> (usize, $Valid) {
                let n = (rays.len() - start).min($k);
                let mut valid = $Valid([0; $k]);
                for l in 0..n {
                    let r = rays.get(start + l);
                    if !r.is_valid() {
                        continue;
                    }
                    valid.0[l] = -1;
                    rk.org_x[l] = r.org.x;
                    rk.org_y[l] = r.org.y;
                    rk.org_z[l] = r.org.z;
                    rk.dir_x[l] = r.dir.x;
                    rk.dir_y[l] = r.dir.y;
                    rk.dir_z[l] = r.dir.z;
                    rk.tnear[l] = r.tnear;
                    rk.tfar[l] = r.tfar;
                    rk.mask[l] = u32::MAX;
                }
                (n, valid)
            }

            /// Packet of up to K rays from `start`. `rh` is reused across the packets of a batch:
            /// every field Embree reads is rewritten for the valid lanes, and the others are masked.
            pub(crate) fn $intersect(
                &self,
                rays: &RayBatch,
                start: usize,
                hits: &mut HitBatch,
                rh: &mut $RayHit,
                args: &mut sys::RTCIntersectArguments,
            ) {
                let (n, valid) = Self::$load(rays, start, &mut rh.ray);
                for l in 0..n {
                    if valid.0[l] != 0 {
                        rh.hit.geom_id[l] = INVALID_ID;
                    }
                }
                // SAFETY: valid has K entries and the packet's alignment ($Valid); rh has the
                // ≥4.3 ray-hit layout of K lanes and its alignment (Box honours the type's).
                unsafe {
                    $rtc_intersect(
                        valid.0.as_ptr(),
                        self.scene,
                        rh as *mut $RayHit as *mut $SysRayHit,
                        args,
                    )
                };
                for l in 0..n {
                    if valid.0[l] != 0 && rh.hit.geom_id[l] != INVALID_ID {
                        hits.set(
                            start + l,
                            Hit {
                                t: rh.ray.tfar[l],
                                u: rh.hit.u[l],
                                v: rh.hit.v[l],
                                prim: rh.hit.prim_id[l] as i32,
                            },
                        );
                    }
                }
            }

            /// Occlusion of up to K rays from `start`; `rk` is reused as in the intersect call.
            pub(crate) fn $occluded(
                &self,
                rays: &RayBatch,
                start: usize,
                out: &mut [bool],
                rk: &mut $Ray,
                args: &mut sys::RTCOccludedArguments,
            ) {
                let (n, valid) = Self::$load(rays, start, rk);

                // SAFETY: the RTCRay8/16 layouts did not change in 4.3 and are aligned to their
                // size; valid has K entries and that alignment ($Valid).
                unsafe { $rtc_occluded(valid.0.as_ptr(), self.scene, rk, args) };
                for l in 0..n {
                    out[start + l] = valid.0[l] != 0 && rk.tfar[l] == f32::NEG_INFINITY;
                }
            }
        }
    };
}

packet_calls!(
    16,
    sys::RTCRay16,
    RtcRayHit16,
    sys::RTCRayHit16,
    Valid16,
    sys::rtcIntersect16,
    sys::rtcOccluded16,
    load16,
    intersect16,
    occluded16,
    intersect_all16,
    occluded_all16
);
packet_calls!(
    8,
    sys::RTCRay8,
    RtcRayHit8,
    sys::RTCRayHit8,
    Valid8,
    sys::rtcIntersect8,
    sys::rtcOccluded8,
    load8,
    intersect8,
    occluded8,
    intersect_all8,
    occluded_all8
);
