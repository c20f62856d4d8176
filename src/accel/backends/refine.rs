//! The native backend's last stage: each hit's t and barycentrics recomputed in f64 from
//! the ray and the triangle (the f32 ones of the leaf tests refined), for packets as they
//! finish and for single rays' hits at the end of a batch.

use crate::accel::traverse::packet::{self, Packet};
use crate::accel::traverse::triangle::{refine_bary8, refine_bary8_lanes};
use crate::accel::{HitsMut, RayBatch};
use crate::math::lanes::{F32s, LANES};
use wide::f64x8;

use super::f64_lanes::{half_f64, narrow, rows_f64, widen};
use super::native::NativeIntersector;
use super::order::Order;

// [`NativeIntersector::refine_packet`] refines packets in groups of eight lanes.
const _: () = assert!(LANES.is_multiple_of(8));

/// Hits refined per two-pass block (a multiple of eight; 20 columns of it fit in 5.2 KB).
const REFINE_BLOCK: usize = 64;

impl NativeIntersector {
    /// The f64 t and barycentrics of a packet's hits, eight lanes per [`refine_bary8_lanes`]
    /// call, straight from the packet's lanes and the hit rows while both are at hand
    /// ([`rows_f64`]: lanes without a hit are computed on some row's triangle and their
    /// result is ignored, as the caller reads only lanes with a hit), narrowed back into
    /// lanes in registers ([`narrow`]).
    #[inline(always)]
    pub(super) fn refine_packet(&self, p: &Packet, h: &packet::PacketHits) -> (F32s, F32s, F32s) {
        let zero = f64x8::splat(0.0);
        let (mut t, mut u, mut v) = ([zero; LANES / 8], [zero; LANES / 8], [zero; LANES / 8]);
        for k in 0..LANES / 8 {
            let g = 8 * k;
            let fallback = (widen(h.t, g), widen(h.u, g), widen(h.v, g));
            let rows: &[i32; 8] = h.row[g..g + 8].try_into().expect("eight lanes");
            (t[k], u[k], v[k]) = if rows.iter().all(|&r| r < 0) {
                fallback
            } else {
                let (oo, dd, pp) = (
                    half_f64(&p.o, g),
                    half_f64(&p.d, g),
                    rows_f64(&self.bvh.tris, rows),
                );
                let range = (widen(p.tnear, g), widen(p.tfar, g));
                refine_bary8_lanes(oo, dd, pp, range, fallback)
            };
        }
        (narrow(t), narrow(u), narrow(v))
    }

    /// Stage after traversal: the f64 t and barycentrics of every hit in `pending` (ray, SoA row),
    /// eight hits per [`refine_bary8`] call. Primary single rays: refining one hit at a
    /// time took 22 % of the kernel.
    ///
    /// Blocks of [`REFINE_BLOCK`] hits go in two passes: their rays and triangles are
    /// first copied into f32 columns, then read back eight lanes at a time. Filling the
    /// f64 lanes straight from scalar stores made every vector load wait on a failed
    /// store-to-load forwarding: 12.5 % of the primary packet kernel sat on one such load.
    pub(super) fn refine(
        &self,
        rays: &RayBatch,
        order: Order,
        pending: &[(u32, u32)],
        hits: &mut HitsMut,
    ) {
        if pending.is_empty() {
            return; // packets refine their own hits (`refine_packet`)
        }
        // Columns o.xyz, d.xyz, p0.xyz, p1.xyz, p2.xyz, the f32 fallback u, v, t and the
        // interval tnear, tfar: zeroed once
        // per call, not per block (a 4 KiB memset per 64 hits was a third of the stage's
        // instructions). Lanes past a block's last hit hold an earlier block's values (or
        // zeros); their results are computed and never read.
        let mut col = [[0.0f32; REFINE_BLOCK]; 20];
        for block in pending.chunks(REFINE_BLOCK) {
            // Pass 1: the block's rays, triangles and fallbacks into the columns.
            for (k, &(i, row)) in block.iter().enumerate() {
                let (i, r) = (i as usize, order.ray_of_slot(i as usize));
                let tri = self.bvh.tris.row(row as usize);
                let ray = [
                    rays.ox[r], rays.oy[r], rays.oz[r], rays.dx[r], rays.dy[r], rays.dz[r],
                ];
                for (c, x) in ray.into_iter().enumerate() {
                    col[c][k] = x;
                }
                for v in 0..3 {
                    for a in 0..3 {
                        col[6 + 3 * v + a][k] = tri[v][a];
                    }
                }
                col[15][k] = hits.u[i];
                col[16][k] = hits.v[i];
                col[17][k] = hits.t[i];
                col[18][k] = rays.tnear[r];
                col[19][k] = rays.tfar[r];
            }
            // Pass 2: eight hits at a time.
            for (g, group) in block.chunks(8).enumerate() {
                let f32s = |c: usize| -> [f32; 8] {
                    col[c][8 * g..8 * g + 8].try_into().expect("eight lanes")
                };
                let lane = |c: usize| f64x8::new(f32s(c).map(f64::from));
                let o = [lane(0), lane(1), lane(2)];
                let d = [lane(3), lane(4), lane(5)];
                let p = [0, 1, 2].map(|v| [lane(6 + 3 * v), lane(7 + 3 * v), lane(8 + 3 * v)]);
                let range = (f32s(18), f32s(19));
                let (t, u, v) = refine_bary8(o, d, p, range, (f32s(17), f32s(15), f32s(16)));
                for (l, &(i, _)) in group.iter().enumerate() {
                    hits.t[i as usize] = t[l];
                    hits.u[i as usize] = u[l];
                    hits.v[i as usize] = v[l];
                }
            }
        }
    }
}
