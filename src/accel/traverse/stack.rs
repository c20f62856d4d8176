//! The traversal stack of every walk: a fixed-capacity array left uninitialised (zeroing
//! the packet walk's 3 KB or the wide occlusion walk's 8 KB per packet cost a memset each
//! time), and the one home of the walks' `unsafe`.

use crate::accel::build::wide::WIDTH;
use std::mem::MaybeUninit;

/// A stack of at most `N` entries. Invariant: slots `0..len` hold values written by
/// [`Stack::push`] and not yet popped.
pub struct Stack<T: Copy, const N: usize> {
    slots: [MaybeUninit<T>; N],
    len: usize,
}

impl<T: Copy, const N: usize> Stack<T, N> {
    /// A stack holding `first`.
    #[inline(always)]
    pub fn with(first: T) -> Self {
        let mut s = Self::new();
        s.push(first);
        s
    }

    /// An empty stack.
    #[inline(always)]
    pub fn new() -> Self {
        Self {
            slots: [const { MaybeUninit::uninit() }; N],
            len: 0,
        }
    }

    /// Pushes `x`; more than `N` entries is a bug of the walk and panics (the index is
    /// bounds-checked), never an overflow.
    #[inline(always)]
    pub fn push(&mut self, x: T) {
        self.slots[self.len].write(x);
        self.len += 1;
    }

    #[inline(always)]
    pub fn pop(&mut self) -> Option<T> {
        if self.len == 0 {
            return None;
        }
        self.len -= 1;
        // SAFETY: by the invariant, slot `len` (below the old `len`) was written by `push`
        // and not popped since: `len` grows only in `push`, after the write.
        Some(unsafe { self.slots[self.len].assume_init() })
    }

    #[inline(always)]
    pub fn len(&self) -> usize {
        self.len
    }

    #[inline(always)]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Pushes `entry(slot)` for every child in `hits` (at least two slots of a wide node)
    /// but the nearest by entry distance `ts`, in slot order, and returns the nearest's slot:
    /// the walk goes on with it at once, without a round trip through the stack.
    #[inline(always)]
    pub fn push_all_but_nearest(
        &mut self,
        ts: &[f32; WIDTH],
        hits: u32,
        entry: impl Fn(usize) -> T,
    ) -> usize {
        let mut rest = hits;
        let mut near = rest.trailing_zeros() as usize;
        rest &= rest - 1;
        while rest != 0 {
            let s = rest.trailing_zeros() as usize;
            rest &= rest - 1;
            if ts[s] < ts[near] {
                self.push(entry(near));
                near = s;
            } else {
                self.push(entry(s));
            }
        }
        near
    }

    /// [`Stack::push_all_but_nearest`], with the pushed entries ordered by `key` (their
    /// entry distance), the farthest deepest: the walk then pops the remaining children
    /// nearest first, as Embree's single-ray kernels do, and a nearer hit found in one
    /// child culls more of the others. An insertion sort over the one to seven pushed
    /// entries (most nodes push one or two).
    #[inline(always)]
    pub fn push_sorted_all_but_nearest(
        &mut self,
        ts: &[f32; WIDTH],
        hits: u32,
        entry: impl Fn(usize) -> T,
        key: impl Fn(&T) -> f32,
    ) -> usize {
        let base = self.len;
        let near = self.push_all_but_nearest(ts, hits, entry);
        for i in base + 1..self.len {
            // SAFETY: `base <= j - 1 < i < len`: slots `base .. len` were written by the
            // pushes above (the invariant), and the loop only moves values among them.
            unsafe {
                let x = self.slots[i].assume_init();
                let kx = key(&x);
                let mut j = i;
                while j > base && key(&self.slots[j - 1].assume_init()) < kx {
                    self.slots[j] = self.slots[j - 1];
                    j -= 1;
                }
                self.slots[j].write(x);
            }
        }
        near
    }
}

/// The single-ray walk's stack: child, leaf row count (0: an inner node) and entry
/// distance per entry, in three columns, so that the hit children of a wide node go on in
/// one sorted block: eight lanes per column, written with no branch and no loop
/// ([`ChildStack::push_sorted_all_but_nearest`]).
///
/// Invariant: slots `0..len` of every column were written and not popped since; a block
/// writes eight slots from `len` and keeps the ones below the new `len`.
pub struct ChildStack<const N: usize> {
    child: [MaybeUninit<u32>; N],
    count: [MaybeUninit<u32>; N],
    dist: [MaybeUninit<f32>; N],
    len: usize,
}

impl<const N: usize> ChildStack<N> {
    #[inline(always)]
    pub fn new() -> Self {
        Self {
            child: [const { MaybeUninit::uninit() }; N],
            count: [const { MaybeUninit::uninit() }; N],
            dist: [const { MaybeUninit::uninit() }; N],
            len: 0,
        }
    }

    #[inline(always)]
    pub fn len(&self) -> usize {
        self.len
    }

    /// Empties the stack (in place: nothing is moved or written but the length).
    #[inline(always)]
    pub fn clear(&mut self) {
        self.len = 0;
    }

    #[inline(always)]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Pushes one entry; more than `N` entries is a bug of the walk and panics.
    #[inline(always)]
    pub fn push(&mut self, child: u32, count: u32, dist: f32) {
        let i = self.len;
        self.child[i].write(child);
        self.count[i].write(count);
        self.dist[i].write(dist);
        self.len = i + 1;
    }

    /// The top entry: (child, count, entry distance).
    #[inline(always)]
    pub fn pop(&mut self) -> Option<(u32, u32, f32)> {
        if self.len == 0 {
            return None;
        }
        self.len -= 1;
        let i = self.len;
        // SAFETY: by the invariant, slot `i < len` (old) of each column was written and
        // not popped since.
        unsafe {
            Some((
                self.child[i].assume_init(),
                self.count[i].assume_init(),
                self.dist[i].assume_init(),
            ))
        }
    }

    /// For the children in `hits` (at least two slots) of a wide node with children
    /// `child`, row counts `count` and entry distances `ts`: pushes every one but the
    /// nearest, the farthest deepest (the walk then pops them nearest first, as Embree's
    /// single-ray kernels do), and returns the nearest's (child, count): two children by one
    /// comparison, more by one sort of eight keys (`sorted_desc`). Distances within
    /// 8 ulps of each other may come in either order (the sort key drops their 3 low
    /// bits for the slot); the order only steers the walk, the hits do not depend on it.
    /// More than `N - 8` entries before the push is a bug of the walk and panics.
    #[inline(always)]
    pub fn push_sorted_all_but_nearest(
        &mut self,
        child: &[u32; WIDTH],
        count: &[u32; WIDTH],
        ts: &[f32; WIDTH],
        hits: u32,
    ) -> (u32, u32) {
        let rest = hits & (hits - 1);
        if rest & (rest - 1) == 0 {
            // Two children (about half the nodes with several): the nearer goes on at
            // once, the farther is pushed, by one comparison.
            let (a, b) = (
                hits.trailing_zeros() as usize,
                rest.trailing_zeros() as usize,
            );
            let (near, far) = if ts[b] < ts[a] { (b, a) } else { (a, b) };
            self.push(child[far], count[far], ts[far]);
            return (child[near], count[near]);
        }
        let base = self.len;
        assert!(base + WIDTH <= N, "traversal stack overflow");
        let k = hits.count_ones() as usize;
        let (c, n, d) = sorted_desc(child, count, ts, hits);
        // SAFETY: `base + WIDTH <= N` (asserted): the eight slots from `base` are in
        // bounds of each column; writing them keeps slots below `base` as they were.
        unsafe {
            let at = |col: *mut MaybeUninit<u32>| col.add(base) as *mut [u32; WIDTH];
            at(self.child.as_mut_ptr()).write_unaligned(c);
            at(self.count.as_mut_ptr()).write_unaligned(n);
            (self.dist.as_mut_ptr().add(base) as *mut [f32; WIDTH]).write_unaligned(d);
        }
        self.len = base + k - 1;
        // Slots base .. base + k - 1 hold the pushed children, farthest first; the nearest
        // is the next one, written above the new top.
        (c[k - 1], n[k - 1])
    }
}

impl<const N: usize> Default for ChildStack<N> {
    fn default() -> Self {
        Self::new()
    }
}

/// Sort key of a float, monotonic in IEEE order: the sign bit set for non-negative
/// values, every bit flipped for negative ones.
#[inline(always)]
fn order_key(x: f32) -> u32 {
    let b = x.to_bits();
    b ^ (((b as i32) >> 31) as u32 | 0x8000_0000)
}

/// The children of `hits` by entry distance, farthest first, then the others (key 0): the
/// columns permuted by one sort of eight keys `order_key(ts) & !7 | slot`.
#[inline(always)]
fn sorted_desc(
    child: &[u32; WIDTH],
    count: &[u32; WIDTH],
    ts: &[f32; WIDTH],
    hits: u32,
) -> ([u32; WIDTH], [u32; WIDTH], [f32; WIDTH]) {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    {
        sorted_desc_avx2(child, count, ts, hits)
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
    {
        sorted_desc_scalar(child, count, ts, hits)
    }
}

/// [`sorted_desc`] without vector instructions (also the reference of its tests).
#[allow(dead_code)]
#[inline(always)]
fn sorted_desc_scalar(
    child: &[u32; WIDTH],
    count: &[u32; WIDTH],
    ts: &[f32; WIDTH],
    hits: u32,
) -> ([u32; WIDTH], [u32; WIDTH], [f32; WIDTH]) {
    let mut keys = [0u32; WIDTH];
    for (s, k) in keys.iter_mut().enumerate() {
        if hits >> s & 1 == 1 {
            *k = (order_key(ts[s]) & !7) | s as u32;
        }
    }
    keys.sort_unstable_by(|a, b| b.cmp(a));
    let slot = keys.map(|k| (k & 7) as usize);
    (
        slot.map(|s| child[s]),
        slot.map(|s| count[s]),
        slot.map(|s| ts[s]),
    )
}

/// [`sorted_desc`] in AVX2 registers: the keys by a bitonic network of six
/// compare-exchange layers (partner by shuffle, `vpmaxud`/`vpminud`, blend), the columns
/// permuted by the sorted slots (`vpermd`).
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
fn sorted_desc_avx2(
    child: &[u32; WIDTH],
    count: &[u32; WIDTH],
    ts: &[f32; WIDTH],
    hits: u32,
) -> ([u32; WIDTH], [u32; WIDTH], [f32; WIDTH]) {
    use std::arch::x86_64::*;
    // SAFETY: AVX2 is enabled at compile time (the cfg above); the loads and stores are
    // unaligned ones of whole `[_; 8]` arrays.
    unsafe {
        let b = _mm256_loadu_si256(ts.as_ptr() as *const __m256i);
        let flip = _mm256_or_si256(_mm256_srai_epi32::<31>(b), _mm256_set1_epi32(i32::MIN));
        let slots = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let bit = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
        let hit = _mm256_cmpeq_epi32(_mm256_and_si256(_mm256_set1_epi32(hits as i32), bit), bit);
        let key = _mm256_or_si256(
            _mm256_and_si256(_mm256_xor_si256(b, flip), _mm256_set1_epi32(!7)),
            slots,
        );
        let mut v = _mm256_and_si256(key, hit);
        // One compare-exchange layer: `partner` is each lane's partner, `MAX` the lanes
        // that keep the larger key.
        macro_rules! layer {
            ($partner:expr, $max:literal) => {{
                let p = $partner;
                let hi = _mm256_max_epu32(v, p);
                let lo = _mm256_min_epu32(v, p);
                v = _mm256_blend_epi32::<$max>(lo, hi);
            }};
        }
        // Pairs alternately descending and ascending, then 4-blocks alike, then the
        // bitonic merge of all eight, descending.
        layer!(_mm256_shuffle_epi32::<0b10_11_00_01>(v), 0b1001_1001);
        layer!(_mm256_shuffle_epi32::<0b01_00_11_10>(v), 0b1100_0011);
        layer!(_mm256_shuffle_epi32::<0b10_11_00_01>(v), 0b1010_0101);
        layer!(_mm256_permute2x128_si256::<0x01>(v, v), 0b0000_1111);
        layer!(_mm256_shuffle_epi32::<0b01_00_11_10>(v), 0b0011_0011);
        layer!(_mm256_shuffle_epi32::<0b10_11_00_01>(v), 0b0101_0101);
        let order = _mm256_and_si256(v, _mm256_set1_epi32(7));
        let c = _mm256_permutevar8x32_epi32(
            _mm256_loadu_si256(child.as_ptr() as *const __m256i),
            order,
        );
        let n = _mm256_permutevar8x32_epi32(
            _mm256_loadu_si256(count.as_ptr() as *const __m256i),
            order,
        );
        let d = _mm256_permutevar8x32_ps(_mm256_loadu_ps(ts.as_ptr()), order);
        let (mut co, mut no, mut dout) = ([0u32; WIDTH], [0u32; WIDTH], [0f32; WIDTH]);
        _mm256_storeu_si256(co.as_mut_ptr() as *mut __m256i, c);
        _mm256_storeu_si256(no.as_mut_ptr() as *mut __m256i, n);
        _mm256_storeu_ps(dout.as_mut_ptr(), d);
        (co, no, dout)
    }
}

impl<T: Copy, const N: usize> Default for Stack<T, N> {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pops_in_reverse_order_and_then_none() {
        let mut s = Stack::<u32, 4>::with(1);
        s.push(2);
        s.push(3);
        assert_eq!(s.len(), 3);
        assert_eq!(
            (s.pop(), s.pop(), s.pop(), s.pop()),
            (Some(3), Some(2), Some(1), None)
        );
        assert!(s.is_empty());
    }

    #[test]
    #[should_panic]
    fn overflow_panics_instead_of_writing_past_the_end() {
        let mut s = Stack::<u32, 2>::with(1);
        s.push(2);
        s.push(3);
    }

    /// The sorted push leaves the same entries as the unsorted one, ordered farthest
    /// deepest, above what was already on the stack.
    #[test]
    fn sorted_push_pops_the_other_children_nearest_first() {
        let ts = [3.0, -1.0, 7.0, 0.5, 2.0, f32::INFINITY, 0.25, 9.0];
        for hits in [
            0b11u32,
            0b1000_0001,
            0b0100_1001,
            0b1111_1101,
            0xff,
            0b1010_0100,
        ] {
            let mut s = Stack::<usize, 12>::with(100);
            let near = s.push_sorted_all_but_nearest(&ts, hits, |k| k, |&k| ts[k]);
            let mut got = Vec::new();
            while s.len() > 1 {
                got.push(s.pop().unwrap());
            }
            assert_eq!(s.pop(), Some(100));
            let mut want: Vec<usize> = (0..WIDTH).filter(|k| hits >> k & 1 == 1).collect();
            want.sort_by(|&a, &b| ts[a].total_cmp(&ts[b]));
            assert_eq!(near, want[0], "hits {hits:b}");
            assert_eq!(got, want[1..], "hits {hits:b}: pop order");
        }
    }

    /// Every child of `hits` but the nearest is pushed once, the nearest is returned, and
    /// what was below stays.
    #[test]
    fn all_but_the_nearest_child_are_pushed() {
        let ts = [3.0, -1.0, 7.0, 0.5, 2.0, f32::INFINITY, 0.5, 9.0];
        for hits in [0b11u32, 0b1000_0001, 0b0100_1001, 0b1111_1101, 0xff] {
            let mut s = Stack::<usize, 12>::with(100);
            let near = s.push_all_but_nearest(&ts, hits, |k| k);
            let mut got = Vec::new();
            while s.len() > 1 {
                got.push(s.pop().unwrap());
            }
            assert_eq!(s.pop(), Some(100));
            got.push(near);
            got.sort_unstable();
            let want: Vec<usize> = (0..WIDTH).filter(|k| hits >> k & 1 == 1).collect();
            assert_eq!(got, want, "hits {hits:b}");
            let best = want.iter().map(|&k| ts[k]).fold(f32::INFINITY, f32::min);
            assert_eq!(ts[near], best, "hits {hits:b}: nearest {near}");
        }
    }

    /// The vector sort and the scalar one give the same order, farthest first, for every
    /// set of hit slots and distances with ties, zeros and infinities.
    #[test]
    fn sorted_children_come_farthest_first() {
        let child: [u32; WIDTH] = [10, 11, 12, 13, 14, 15, 16, 17];
        let count: [u32; WIDTH] = [0, 3, 0, 8, 1, 0, 2, 0];
        let mut r = crate::math::rng::SplitMix(5);
        for round in 0..2000 {
            let ts: [f32; WIDTH] = std::array::from_fn(|_| match r.next_f32() {
                x if x < 0.1 => 0.0,
                x if x < 0.15 => f32::INFINITY,
                x if x < 0.3 => 2.5,
                x => x * 100.0,
            });
            let hits = (r.next_f32() * 256.0) as u32 & 0xff;
            if hits.count_ones() < 2 {
                continue;
            }
            let (c, n, d) = sorted_desc(&child, &count, &ts, hits);
            assert_eq!(
                (c, n, d),
                sorted_desc_scalar(&child, &count, &ts, hits),
                "round {round}"
            );
            let k = hits.count_ones() as usize;
            for i in 0..k {
                let s = (c[i] - 10) as usize;
                assert!(
                    hits >> s & 1 == 1 && n[i] == count[s] && d[i] == ts[s],
                    "round {round}"
                );
                if i > 0 {
                    assert!(d[i - 1] >= d[i], "round {round}: not farthest first");
                }
            }
            let mut seen: Vec<u32> = c[..k].to_vec();
            seen.sort_unstable();
            seen.dedup();
            assert_eq!(seen.len(), k, "round {round}: a child twice");
        }
    }

    /// The block push leaves the other children on the stack nearest on top, above what
    /// was there, and returns the nearest.
    #[test]
    fn block_push_pops_the_other_children_nearest_first() {
        let child: [u32; WIDTH] = std::array::from_fn(|i| 100 + i as u32);
        let count: [u32; WIDTH] = std::array::from_fn(|i| i as u32);
        let ts = [3.0, 1.0, 7.0, 0.5, 2.0, f32::INFINITY, 0.25, 9.0];
        for hits in [
            0b11u32,
            0b1000_0001,
            0b0100_1001,
            0b1111_1101,
            0xff,
            0b1010_0100,
        ] {
            let mut s = ChildStack::<64>::new();
            let below = s.push_sorted_all_but_nearest(&child, &count, &ts, 0b11);
            assert_eq!(below, (101, 1));
            let near = s.push_sorted_all_but_nearest(&child, &count, &ts, hits);
            let mut want: Vec<usize> = (0..WIDTH).filter(|k| hits >> k & 1 == 1).collect();
            want.sort_by(|&a, &b| ts[a].total_cmp(&ts[b]));
            assert_eq!(
                near,
                (100 + want[0] as u32, want[0] as u32),
                "hits {hits:b}"
            );
            let mut got = Vec::new();
            while s.len() > 1 {
                got.push(s.pop().unwrap().0 - 100);
            }
            let want: Vec<u32> = want[1..].iter().map(|&k| k as u32).collect();
            assert_eq!(got, want, "hits {hits:b}: pop order");
            assert_eq!(s.pop(), Some((100, 0, 3.0)));
            assert!(s.pop().is_none());
        }
    }
}
