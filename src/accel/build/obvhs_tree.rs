//! The obvhs adapter: PLOC and reinsertion over the kept triangles, inputs larger than
//! [`MAX_PART`] cut into parts at centroid medians first, obvhs' nodes turned into ours.

use super::source::Triangles;
use glam::{Vec3, Vec3A};
use obvhs::aabb::Aabb;
use obvhs::bvh2::node::Bvh2Node;
use obvhs::bvh2::{builder::build_bvh2_from_tris, reinsertion::ReinsertionOptimizer, Bvh2};
use obvhs::ploc::{PlocBuilder, PlocSearchDistance as Psd};
use obvhs::triangle::Triangle;
use obvhs::BvhBuildParams;
use rayon::prelude::*;
use std::time::{Duration, Instant};
use wide::f32x4;

use super::phases::{BuildPhases, Phase};
use super::quality::BuildQuality;

/// The obvhs tree over the kept triangles: for the presets of [`BuildQuality::collapse_cost`],
/// PLOC over the triangles' boxes and reinsertion, leaves of one triangle, left for
/// [`collapse_leaves`]; otherwise obvhs' whole pipeline (pre-splits, collapse, reinsertion).
/// Primitive indices count into `keep`.
pub(crate) fn obvhs_tree<T: Triangles + ?Sized>(
    tris: &T,
    keep: &[u32],
    quality: BuildQuality,
    phases: &mut BuildPhases,
) -> Bvh2 {
    if quality.collapse_cost().is_none() {
        let start = Instant::now();
        let input: Vec<Triangle> = keep
            .par_iter()
            .map(|&i| {
                let [v0, v1, v2] = tris.tri(i as usize).map(Vec3A::from);
                Triangle { v0, v1, v2 }
            })
            .collect();
        let mut core = Duration::ZERO;
        let b = build_bvh2_from_tris(&input, quality.params(), &mut core);
        phases.add(Phase::Ploc, start.elapsed());
        return b;
    }
    let mut buf = PartBuffers::for_parts(keep.len());
    ploc_tree(tris, keep, quality, phases, &mut buf);
    buf.tree
}

/// What one part's obvhs build allocates, kept for the next part: PLOC's node lists and
/// Morton codes, the tree and the reinsertion optimiser's lists. A cut build faults these
/// pages in once, for its first part, instead of once per part.
pub struct PartBuffers {
    ploc: PlocBuilder,
    pub(crate) tree: Bvh2,
    reinsertion: ReinsertionOptimizer,
}

impl PartBuffers {
    /// Buffers for parts of up to `n` triangles, allocated zeroed (so their pages are
    /// faulted in as PLOC first writes them, not all up front).
    pub(crate) fn for_parts(n: usize) -> Self {
        PartBuffers {
            ploc: PlocBuilder::with_capacity(n),
            tree: Bvh2::zeroed(n),
            reinsertion: ReinsertionOptimizer::default(),
        }
    }
}

/// PLOC over the boxes of `keep`'s triangles, then reinsertion, into `buf.tree` (leaves of
/// one triangle, primitive indices counting into `keep`).
pub(crate) fn ploc_tree<'b, T: Triangles + ?Sized>(
    tris: &T,
    keep: &[u32],
    quality: BuildQuality,
    phases: &mut BuildPhases,
    buf: &'b mut PartBuffers,
) -> &'b Bvh2 {
    let start = Instant::now();
    let p = quality.params();
    ploc(tris, keep, &p, buf);
    phases.add(Phase::Ploc, start.elapsed());
    let tr = Instant::now();
    buf.reinsertion
        .run(&mut buf.tree, p.reinsertion_batch_ratio, None);
    phases.add(Phase::Reinsertion, tr.elapsed());
    &buf.tree
}

/// PLOC over the boxes of `keep`'s triangles into `buf.tree`, as `p` sets it: obvhs'
/// `build_with_bvh`, with the leaves from [`leaves_into`] (the test
/// `direct_leaves_give_obvhs_ploc_tree` holds the two to the same tree at every search
/// distance).
pub(crate) fn ploc<T: Triangles + ?Sized>(
    tris: &T,
    keep: &[u32],
    p: &BvhBuildParams,
    buf: &mut PartBuffers,
) {
    let total = leaves_into(tris, keep, buf);
    if keep.is_empty() {
        return;
    }
    let (ploc, tree) = (&mut buf.ploc, &mut buf.tree);
    let (sort, depth) = (p.sort_precision, p.search_depth_threshold);
    match p.ploc_search_distance {
        Psd::Minimum => ploc.build_ploc_from_leaves::<1, false>(tree, total, sort, depth),
        Psd::VeryLow => ploc.build_ploc_from_leaves::<2, false>(tree, total, sort, depth),
        Psd::Low => ploc.build_ploc_from_leaves::<6, false>(tree, total, sort, depth),
        Psd::Medium => ploc.build_ploc_from_leaves::<14, false>(tree, total, sort, depth),
        Psd::High => ploc.build_ploc_from_leaves::<24, false>(tree, total, sort, depth),
        Psd::VeryHigh => ploc.build_ploc_from_leaves::<32, false>(tree, total, sort, depth),
    }
}

/// PLOC's leaves written straight into its node list, one per triangle of `keep` (its box,
/// primitive index `i` into `keep`), and the tree reset for `keep.len()` primitives: what
/// obvhs' `build_with_bvh` does from a slice of boxes, without the slice (32 bytes a
/// triangle of the part while PLOC runs: 4 MB of a 2¹⁷-triangle part). Returns the boxes'
/// union. The nodes and the union are those obvhs computes (min and max are exact in any
/// order), so the tree is the same.
fn leaves_into<T: Triangles + ?Sized>(tris: &T, keep: &[u32], buf: &mut PartBuffers) -> Aabb {
    buf.tree
        .reset_for_reuse(keep.len(), Some((0..keep.len() as u32).collect()));
    let nodes = &mut buf.ploc.current_nodes;
    nodes.clear();
    nodes.par_extend(keep.par_iter().enumerate().map(|(i, &t)| {
        let aabb = Aabb::from_points(&tris.tri(t as usize).map(Vec3A::from));
        Bvh2Node::new(aabb, 1, i as u32)
    }));
    nodes
        .par_iter()
        .map(|n| *n.aabb())
        .reduce(Aabb::empty, |a, b| a.union(&b))
}

/// Most triangles one obvhs build takes at a time: 2¹⁷. PLOC holds about 150 bytes per
/// triangle while it runs (two node lists, Morton codes, the tree), so a larger
/// input is first cut into parts of at most this many by binned SAH cuts (`split_part`),
/// each part built and collapsed on its own (two at once on two threads), and the parts
/// joined under the cut nodes: at 262 k triangles two parts, at 1 M eight. The working
/// set is then about 24 MB per part being built, not 180 bytes per triangle of the
/// input. `trace --threads 1`, peak resident (docs/PERFORMANCE.md, "Memory"): 262 k
/// triangles 71 → 44 MB, 1 M 222 → 125 MB; SAH cost 41.22 → 41.14 and 44.83 → 45.32.
pub const MAX_PART: usize = 1 << 17;

/// Triangles per task of [`split_part`]'s two passes.
const PASS_CHUNK: usize = 1 << 14;

/// Bins of [`split_part`] per axis.
pub(crate) const BINS: usize = 32;

/// Reorders `keep` into two parts, `..mid` and `mid..`, and returns `mid`: the cheapest
/// cut by the SAH (`Aₗ·Nₗ + Aᵣ·Nᵣ`, boxes of the triangles) among [`BINS`] centroid bins
/// per axis, so that a large triangle (a floor under the teapot) is cut off by itself
/// rather than dragging a half of the mesh into a box its size. Deterministic: ties go to
/// the lower axis and bin; with all centroids in one bin, the index median.
pub(crate) fn split_part<T: Triangles + ?Sized>(
    tris: &T,
    keep: &mut [u32],
    bin_bytes: &mut [[u8; 3]],
    bounds: Option<Bounds>,
) -> (usize, Option<(Bounds, Bounds)>) {
    debug_assert_eq!(keep.len(), bin_bytes.len());
    // Both passes in chunks on the pool's threads: counts, mins and maxes are exact in any
    // order, so the cut does not depend on the thread count.
    let none = || (Vec3::INFINITY, Vec3::NEG_INFINITY);
    let (lo, hi) = bounds.unwrap_or_else(|| {
        keep.par_chunks(PASS_CHUNK)
            .map(|part| {
                part.iter().fold(none(), |(lo, hi), &i| {
                    let c = centroid(tris, i);
                    (lo.min(c), hi.max(c))
                })
            })
            .reduce(none, |a, b| (a.0.min(b.0), a.1.max(b.1)))
    });
    let scale = Vec3::splat(BINS as f32) / (hi - lo).max(Vec3::splat(f32::MIN_POSITIVE));
    // A centroid's bin on each axis: `((c - lo) * scale) as usize`, at most `BINS - 1`,
    // the three axes in one f32x4 (the same IEEE operations lane by lane; `max` first
    // sends a NaN, from an axis whose centroids all coincide, to bin 0 as the cast does).
    let (lo4, scale4) = (
        f32x4::new([lo.x, lo.y, lo.z, 0.0]),
        f32x4::from(scale.extend(0.0).to_array()),
    );
    let last = f32x4::splat((BINS - 1) as f32);
    let bins_of = |c: Vec3| -> [i32; 4] {
        let v = (f32x4::new([c.x, c.y, c.z, 0.0]) - lo4) * scale4;
        v.max(f32x4::ZERO).min(last).trunc_int().to_array()
    };
    // Per axis and bin: triangle count, box and centroid bounds (each triangle read once);
    // each triangle's bins kept in `bin_bytes` for the partition below.
    let empty = || [[Bin::EMPTY; BINS]; 3];
    let bins = keep
        .par_chunks(PASS_CHUNK)
        .zip(bin_bytes.par_chunks_mut(PASS_CHUNK))
        .map(|(part, bytes)| {
            let mut bins = empty();
            for (&i, byte) in part.iter().zip(bytes) {
                let t = &tris.tri(i as usize);
                let c = centroid_of(t);
                let t = t.map(Vec3A::from);
                let (tlo, thi) = (t[0].min(t[1]).min(t[2]), t[0].max(t[1]).max(t[2]));
                let k = bins_of(c);
                for (axis, bins) in bins.iter_mut().enumerate() {
                    let k = k[axis] as usize;
                    byte[axis] = k as u8;
                    bins[k].add(tlo, thi, c.into());
                }
            }
            bins
        })
        .reduce(empty, |mut a, b| {
            for (a, b) in a.iter_mut().flatten().zip(b.iter().flatten()) {
                a.merge(b);
            }
            a
        });
    let area = |lo: Vec3A, hi: Vec3A| {
        let d = (hi - lo).max(Vec3A::ZERO);
        d.x * d.y + d.y * d.z + d.z * d.x
    };
    let mut best = (f32::INFINITY, 0usize, 0usize); // (cost, axis, first bin of the right)
    for (axis, bins) in bins.iter().enumerate() {
        // Right-hand sweep first, then the left one meets it at every cut.
        let mut right = [(0usize, 0.0f32); BINS];
        let (mut n, mut blo, mut bhi) = (0, Vec3A::INFINITY, Vec3A::NEG_INFINITY);
        for k in (1..BINS).rev() {
            (n, blo, bhi) = (n + bins[k].n, blo.min(bins[k].lo), bhi.max(bins[k].hi));
            right[k] = (n, area(blo, bhi));
        }
        let (mut n, mut blo, mut bhi) = (0, Vec3A::INFINITY, Vec3A::NEG_INFINITY);
        for k in 1..BINS {
            (n, blo, bhi) = (
                n + bins[k - 1].n,
                blo.min(bins[k - 1].lo),
                bhi.max(bins[k - 1].hi),
            );
            let (nr, ar) = right[k];
            if n > 0 && nr > 0 {
                let cost = area(blo, bhi) * n as f32 + ar * nr as f32;
                if cost < best.0 {
                    best = (cost, axis, k);
                }
            }
        }
    }
    if best.0.is_finite() {
        let (axis, cut) = (best.1, best.2);
        // Position j still holds its own triangle when the loop reaches it (the swaps
        // touch only positions up to j), so its bin byte is the one written above.
        let mut mid = 0;
        for j in 0..keep.len() {
            if usize::from(bin_bytes[j][axis]) < cut {
                keep.swap(mid, j);
                mid += 1;
            }
        }
        // The halves' centroid bounds: the bins on either side of the cut along its axis.
        let side = |bins: &[Bin]| {
            let none = (Vec3A::INFINITY, Vec3A::NEG_INFINITY);
            let (lo, hi) = bins
                .iter()
                .fold(none, |b, x| (b.0.min(x.clo), b.1.max(x.chi)));
            (Vec3::from(lo), Vec3::from(hi))
        };
        let halves = (side(&bins[axis][..cut]), side(&bins[axis][cut..]));
        return (mid, Some(halves));
    }
    let mid = keep.len() / 2;
    keep.select_nth_unstable(mid);
    (mid, None)
}

/// The centroid of triangle `i`, as [`split_part`] bins it.
fn centroid<T: Triangles + ?Sized>(tris: &T, i: u32) -> Vec3 {
    centroid_of(&tris.tri(i as usize))
}

#[inline(always)]
fn centroid_of(t: &[Vec3; 3]) -> Vec3 {
    (t[0] + t[1] + t[2]) / 3.0
}

/// Lowest and highest centroid of a part.
pub(crate) type Bounds = (Vec3, Vec3);

/// One bin of [`split_part`]: triangles, their box, their centroids' bounds. In SIMD
/// lanes (`Vec3A`: one `minps`/`maxps` a bound; the triangles are finite, so the lanes'
/// min and max are those of `f32`, up to the sign of a zero, which no difference or
/// area below sees): the cuts of 1 M triangles 751 M -> 678 M instructions.
#[derive(Clone, Copy)]
struct Bin {
    n: usize,
    lo: Vec3A,
    hi: Vec3A,
    clo: Vec3A,
    chi: Vec3A,
}

impl Bin {
    const EMPTY: Bin = Bin {
        n: 0,
        lo: Vec3A::INFINITY,
        hi: Vec3A::NEG_INFINITY,
        clo: Vec3A::INFINITY,
        chi: Vec3A::NEG_INFINITY,
    };

    #[inline(always)]
    fn add(&mut self, lo: Vec3A, hi: Vec3A, c: Vec3A) {
        self.n += 1;
        (self.lo, self.hi) = (self.lo.min(lo), self.hi.max(hi));
        (self.clo, self.chi) = (self.clo.min(c), self.chi.max(c));
    }

    fn merge(&mut self, o: &Bin) {
        self.n += o.n;
        (self.lo, self.hi) = (self.lo.min(o.lo), self.hi.max(o.hi));
        (self.clo, self.chi) = (self.clo.min(o.clo), self.chi.max(o.chi));
    }
}
