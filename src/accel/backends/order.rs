//! The order a batch is traced in: as given, or through a permutation (a sorted queue),
//! and the packet loads and answer stores each order takes.

use crate::accel::traverse::packet::Packet;
use crate::accel::RayBatch;
use crate::math::lanes::LANES;

/// The order in which a batch is traced: as given, through a permutation, or the rays
/// from an offset on as given (one chunk of a caller's batch, read in place, whose
/// answers go to slots counted from the chunk's start).
#[derive(Clone, Copy)]
pub(crate) enum Order<'a> {
    Given,
    By(&'a [u32]),
    From(usize),
}

impl Order<'_> {
    /// The batch index of the `j`-th ray traced.
    #[inline(always)]
    pub(crate) fn ray(self, j: usize) -> usize {
        match self {
            Order::Given => j,
            Order::By(o) => o[j] as usize,
            Order::From(b) => b + j,
        }
    }
    /// The answer slot of the `j`-th ray traced.
    #[inline(always)]
    pub(crate) fn slot(self, j: usize) -> usize {
        match self {
            Order::Given => j,
            Order::By(o) => o[j] as usize,
            Order::From(_) => j,
        }
    }
    /// The batch index of the ray whose answer goes to slot `i`.
    #[inline(always)]
    pub(crate) fn ray_of_slot(self, i: usize) -> usize {
        match self {
            Order::Given | Order::By(_) => i,
            Order::From(b) => b + i,
        }
    }
    /// Whether the slots of the rays traced `start .. start + n` are those same numbers.
    #[inline(always)]
    pub(crate) fn slots_in_order(self) -> bool {
        !matches!(self, Order::By(_))
    }
    /// Bit `l` of `bits` into the slot of traced ray `start + l`, for `l < n`. In the given
    /// order the packet's slots are one slice: one bounds check, not one a lane.
    #[inline(always)]
    pub(crate) fn store_bits(self, out: &mut [bool], start: usize, n: usize, bits: u32) {
        match self {
            Order::Given | Order::From(_) => {
                for (l, o) in out[start..start + n].iter_mut().enumerate() {
                    *o = bits >> l & 1 == 1;
                }
            }
            Order::By(o) => {
                for (l, &i) in o[start..start + n].iter().enumerate() {
                    out[i as usize] = bits >> l & 1 == 1;
                }
            }
        }
    }
    /// The packet of the traced rays `start .. start + n`.
    #[inline(always)]
    pub(crate) fn packet(self, rays: &RayBatch, start: usize, n: usize) -> Packet {
        match self {
            Order::Given => Packet::load(rays, start, n),
            Order::From(b) => Packet::load(rays, b + start, n),
            Order::By(o) => {
                let idx = &o[start..start + n];
                // A sorted coherent queue keeps long runs of consecutive rays (the sort is
                // stable): those load as contiguous columns instead of lane by lane.
                if n == LANES && is_run(idx) {
                    Packet::load(rays, idx[0] as usize, n)
                } else {
                    Packet::gather(rays, idx)
                }
            }
        }
    }
}

/// Whether at least half the packets of `order` are runs of consecutive rays. If not, the
/// rays are copied into the order first: gathering sixteen scattered lanes per packet from a
/// queue that does not fit in L2 waits on memory far longer than one streaming copy.
pub(crate) fn mostly_runs(order: &[u32]) -> bool {
    let packets = order.chunks_exact(LANES);
    let total = packets.len();
    2 * packets.filter(|p| is_run(p)).count() >= total
}

/// Whether `idx` (LANES entries) is `first, first + 1, ...`.
#[inline(always)]
pub(crate) fn is_run(idx: &[u32]) -> bool {
    let first = idx[0];
    idx.iter()
        .enumerate()
        .all(|(l, &i)| i == first.wrapping_add(l as u32))
}
