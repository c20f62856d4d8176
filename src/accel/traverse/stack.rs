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
}
