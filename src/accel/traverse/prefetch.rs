//! Software prefetches of the walks: a node's children, a leaf's triangle block, raw lines.

use crate::accel::build::blocks::TriangleSoa;
use crate::accel::build::wide::WideNode;

/// Asks for the memory of every child in `hits` (its wide node, or its leaf's triangle
/// block) before the walk reaches it, so the loads of the children pushed behind the
/// nearest overlap with its traversal.
#[inline(always)]
pub(crate) fn prefetch_children(
    wide: &[WideNode],
    tris: &TriangleSoa,
    n: &WideNode,
    mut hits: u32,
) {
    #[cfg(target_arch = "x86_64")]
    while hits != 0 {
        use std::mem::size_of;
        let s = hits.trailing_zeros() as usize;
        hits &= hits - 1;
        // The line counts are constants, so each loop is unrolled (a `step_by` loop over
        // the byte length cost 1.6 % of the gens 2-4 walk's instructions).
        if n.count[s] > 0 {
            prefetch_block(tris, n.child[s] as usize);
        } else {
            let w = wide.as_ptr().wrapping_add(n.child[s] as usize) as *const u8;
            prefetch_lines::<{ size_of::<WideNode>().div_ceil(64) }>(w);
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (wide, tris, n, hits);
}

/// Prefetches the triangle block holding row `first` (a leaf's rows).
#[inline(always)]
pub(crate) fn prefetch_block(tris: &TriangleSoa, first: usize) {
    use crate::accel::build::blocks::Block;
    prefetch_lines::<{ std::mem::size_of::<Block>().div_ceil(64) }>(tris.block_ptr(first));
}

/// Prefetches the `LINES` cache lines from `ptr` (nothing off x86_64).
#[inline(always)]
pub(crate) fn prefetch_lines<const LINES: usize>(ptr: *const u8) {
    #[cfg(not(target_arch = "x86_64"))]
    let _ = ptr;
    #[cfg(target_arch = "x86_64")]
    for k in 0..LINES {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        // SAFETY: a prefetch never faults and reads nothing the program sees; the address
        // is inside (or one line past) a live allocation.
        unsafe { _mm_prefetch::<_MM_HINT_T0>(ptr.wrapping_add(64 * k) as *const i8) };
    }
}
