//! A cut build: the input cut into parts of at most [`MAX_PART`](super::obvhs_tree::MAX_PART)
//! triangles by binned SAH cuts (`split_part`), the parts built side by side (one obvhs build and leaf collapse
//! each, on the pool's threads, every thread reusing one set of [`PartBuffers`]), and the
//! parts joined under the cut nodes in the depth-first layout of one tree.
//!
//! Invariant: the tree is the same for any thread count. The cuts are made first, one after
//! another, each from its part's triangles alone; a part's tree depends on its triangles
//! alone; and the parts are laid out in the order of the cuts, the left subtree first.

use super::collapse::{append_part, collapse_leaves};
use super::nodes::Node;
use super::obvhs_tree::{ploc_tree, split_part, Bounds, PartBuffers};
use super::phases::{BuildPhases, Phase};
use super::quality::BuildQuality;
use super::source::Triangles;
use glam::Vec3;
use rayon::prelude::*;
use std::ops::Range;
use std::sync::Mutex;
use std::time::Instant;

/// The cuts of an input: a part (its range of `keep`), or a cut into two.
enum Cut {
    Part(Range<usize>),
    Split(Box<Cut>, Box<Cut>),
}

/// A built part: its collapsed nodes (root at 0, pairs from 1), its triangles in leaf
/// order, its phases.
type Built = (Vec<Node>, Vec<u32>, BuildPhases);

/// The tree over `keep` (permuted in place: part by part) for a preset with a leaf
/// collapse (`preset`: the quality, its [`BuildQuality::collapse_cost`] and the part
/// size): its nodes, the root at 0 and whole sibling pairs from 1, and its
/// triangles in leaf order, as [`collapse_leaves`] lays them out.
pub(crate) fn cut_build<T: Triangles + ?Sized>(
    tris: &T,
    keep: &mut [u32],
    preset: (BuildQuality, f32, usize),
    phases: &mut BuildPhases,
) -> (Vec<Node>, Vec<u32>) {
    let (quality, cost, max_part) = preset;
    let ts = Instant::now();
    let cuts = cut(tris, keep, 0, max_part);
    phases.add(Phase::Ploc, ts.elapsed());
    let mut ranges = Vec::new();
    parts_of(&cuts, &mut ranges);
    let keep = &*keep;
    // Buffers taken for a part and given back after it: no lock is held while a part is
    // built, so a thread that steals another part inside PLOC's own parallel loops takes
    // a second set rather than waiting for its first.
    let spare: Mutex<Vec<PartBuffers>> = Mutex::new(Vec::new());
    let largest = ranges.iter().map(|r| r.len()).max().unwrap_or(0);
    let tj = Instant::now();
    let built: Vec<Built> = ranges
        .par_iter()
        .map(|r| {
            let taken = spare.lock().unwrap_or_else(|e| e.into_inner()).pop();
            let mut buf = taken.unwrap_or_else(|| PartBuffers::for_parts(largest));
            let mut ph = BuildPhases::start();
            let part = &keep[r.clone()];
            let tree = ploc_tree(tris, part, quality, &mut ph, &mut buf);
            let tc = Instant::now();
            let (nodes, order) = collapse_leaves(tree, part, cost);
            ph.add(Phase::LeafCollapse, tc.elapsed());
            spare.lock().unwrap_or_else(|e| e.into_inner()).push(buf);
            (nodes, order, ph)
        })
        .collect();
    drop(spare);
    let parts: Vec<&BuildPhases> = built.iter().map(|b| &b.2).collect();
    phases.join(&parts, tj.elapsed());
    // Every part's nodes and a pair per cut, sized once (no doubling copies).
    let nodes = built.iter().map(|b| b.0.len()).sum::<usize>() + 2 * built.len();
    let mut out = Vec::with_capacity(nodes);
    out.push(Node::default());
    let mut order = Vec::with_capacity(keep.len());
    let mut parts = built.into_iter();
    out[0] = lay_out(&cuts, &mut parts, (&mut out, &mut order));
    (out, order)
}

/// Cuts `keep` (the rows `base ..` of the whole) until every part has at most `max_part`
/// triangles, in depth-first order: a cut, then its left half's cuts, then its right's.
fn cut<T: Triangles + ?Sized>(tris: &T, keep: &mut [u32], base: usize, max_part: usize) -> Cut {
    if keep.len() <= max_part {
        return Cut::Part(base..base + keep.len());
    }
    let mut bin_bytes = vec![[0u8; 3]; keep.len()];
    cut_with(tris, (keep, &mut bin_bytes), None, base, max_part)
}

/// [`cut`] of a part whose centroid bounds are known (from its parent's bins) or not;
/// `bin_bytes` is [`split_part`]'s scratch, as long as `keep`.
fn cut_with<T: Triangles + ?Sized>(
    tris: &T,
    (keep, bin_bytes): (&mut [u32], &mut [[u8; 3]]),
    bounds: Option<Bounds>,
    base: usize,
    max_part: usize,
) -> Cut {
    if keep.len() <= max_part {
        return Cut::Part(base..base + keep.len());
    }
    let (mid, halves) = split_part(tris, keep, bin_bytes, bounds);
    let (left, right) = keep.split_at_mut(mid);
    let (bl, br) = bin_bytes.split_at_mut(mid);
    let (hl, hr) = halves.map_or((None, None), |(l, r)| (Some(l), Some(r)));
    // The two halves are cut side by side: each cut reads its own half alone.
    let (l, r) = rayon::join(
        || cut_with(tris, (left, bl), hl, base, max_part),
        || cut_with(tris, (right, br), hr, base + mid, max_part),
    );
    Cut::Split(Box::new(l), Box::new(r))
}

/// The parts' ranges, left to right.
fn parts_of(c: &Cut, out: &mut Vec<Range<usize>>) {
    match c {
        Cut::Part(r) => out.push(r.clone()),
        Cut::Split(l, r) => {
            parts_of(l, out);
            parts_of(r, out);
        }
    }
}

/// Lays the built parts out under the cuts (each part's nodes appended as it comes, so a
/// part's memory goes as it is copied): a cut's pair first, then its left subtree, then
/// its right. Returns the root of `c`.
fn lay_out(
    c: &Cut,
    parts: &mut impl Iterator<Item = Built>,
    (out, order): (&mut Vec<Node>, &mut Vec<u32>),
) -> Node {
    match c {
        Cut::Part(_) => {
            let (nodes, part, _) = parts.next().expect("one built part per range");
            append_part(out, order, &nodes, &part)
        }
        Cut::Split(l, r) => {
            let pair = out.len();
            out.extend([Node::default(); 2]);
            let l = lay_out(l, parts, (&mut *out, &mut *order));
            let r = lay_out(r, parts, (&mut *out, &mut *order));
            (out[pair], out[pair + 1]) = (l, r);
            Node {
                min: Vec3::from(l.min).min(Vec3::from(r.min)).to_array(),
                max: Vec3::from(l.max).max(Vec3::from(r.max)).to_array(),
                first: pair as u32,
                count: 0,
            }
        }
    }
}
