//! Triangles in structure-of-arrays layout, in BVH leaf order: one 288-byte block of eight
//! rows per leaf. The ray–triangle test that reads them is `traverse::triangle`.

use crate::math::lanes::{F32s, Vec3s};

use super::source::Triangles;
use glam::Vec3;

/// Triangles per block: one BVH leaf is one block (leaves hold at most this many).
pub const BLOCK: usize = 8;

/// One leaf's triangles in SoA: column `3·vertex + axis` holds that coordinate of the
/// block's eight rows. 288 contiguous bytes, so a leaf test touches 4-5 cache lines instead
/// of one line in each of nine column arrays.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(32))]
pub struct Block(pub [[f32; BLOCK]; 9]);

/// Triangle vertices in blocks of [`BLOCK`] rows, one block per BVH leaf, short leaves padded
/// with all-zero (degenerate) rows that kernels mask out.
///
/// Invariant: `prim[r]` is the caller's index of row `r` (row `r` = block `r / 8`, lane
/// `r % 8`), `-1` on padding rows.
#[derive(Clone, Debug, Default)]
pub struct TriangleSoa {
    pub blocks: Vec<Block>,
    pub prim: Vec<i32>,
    len: usize,
}

impl TriangleSoa {
    /// One block per leaf, in the order given (leaf `k` is block `k`, first row `8k`); each
    /// leaf holds at most [`BLOCK`] indices into `tris`. Blocks are filled in parallel.
    pub fn from_leaves<T: Triangles + ?Sized>(tris: &T, leaves: &[&[u32]]) -> Self {
        use rayon::prelude::*;
        let blocks: Vec<Block> = leaves
            .par_iter()
            .map(|leaf| {
                assert!(
                    leaf.len() <= BLOCK,
                    "a leaf holds at most {BLOCK} triangles"
                );
                let mut b = Block([[0.0; BLOCK]; 9]);
                for (l, &i) in leaf.iter().enumerate() {
                    let t = tris.tri(i as usize);
                    for v in 0..3 {
                        for a in 0..3 {
                            b.0[3 * v + a][l] = t[v][a];
                        }
                    }
                }
                b
            })
            .collect();
        let mut prim = vec![-1; leaves.len() * BLOCK];
        prim.par_chunks_mut(BLOCK)
            .zip(leaves)
            .for_each(|(p, leaf)| {
                for (p, &i) in p.iter_mut().zip(leaf.iter()) {
                    *p = i as i32;
                }
            });
        Self {
            blocks,
            prim,
            len: leaves.iter().map(|l| l.len()).sum(),
        }
    }

    /// Number of real (unpadded) rows.
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The address of the block holding row `first` (for prefetching; never read through).
    #[inline(always)]
    pub fn block_ptr(&self, first: usize) -> *const u8 {
        self.blocks.as_ptr().wrapping_add(first / BLOCK) as *const u8
    }

    /// Column `3·vertex + axis` of the block holding row `first` (a leaf's first row).
    #[inline(always)]
    pub fn column(&self, first: usize, col: usize) -> &[f32; BLOCK] {
        &self.blocks[first / BLOCK].0[col]
    }

    /// The three vertices of row `i`.
    #[inline]
    pub fn row(&self, i: usize) -> [Vec3; 3] {
        let b = &self.blocks[i / BLOCK].0;
        let l = i % BLOCK;
        let g = |v: usize| Vec3::new(b[3 * v][l], b[3 * v + 1][l], b[3 * v + 2][l]);
        [g(0), g(1), g(2)]
    }

    /// Row `i` splatted into every lane.
    #[inline(always)]
    pub fn splat_row(&self, i: usize) -> [Vec3s; 3] {
        let b = &self.blocks[i / BLOCK].0;
        let l = i % BLOCK;
        let g = |v: usize| {
            Vec3s::new(
                F32s::splat(b[3 * v][l]),
                F32s::splat(b[3 * v + 1][l]),
                F32s::splat(b[3 * v + 2][l]),
            )
        };
        [g(0), g(1), g(2)]
    }
}
