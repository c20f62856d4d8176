//! Interval bounds of a packet's rays over the 8-wide tree (Boulos et al. 2006's interval
//! culling): the packet's rays are bounded by one interval "ray" per axis, and a wide node
//! meets that bound in one `f32x8` test of its eight children, whatever the number of
//! lanes. Two walks use it:
//! - nearest hits of coherent packets ([`intersect`], Embree's coherent packet path): only
//!   at a leaf are the lanes tested one by one against its box, so the leaf's triangles see
//!   exactly the lanes that reach it;
//! - occlusion ([`crate::accel::traverse::wide_packet::occluded`]): the bound picks the
//!   children that the lanes then meet one by one, so the walk keeps its exact lane masks
//!   and makes fewer box tests.
//!
//! The bound needs every valid lane's reciprocal direction to have the same sign per axis
//! (one octant); [`Frustum::new`] returns `None` otherwise and the packet walks the BVH2.
//! Occlusion packets whose segments end at one point (shadow rays to a point light) are
//! bounded from that end instead ([`Frustum::converging`]): their origins are spread over a
//! surface, their ends are not.
//!
//! Why the bound is conservative. Per axis, let a lane's slab distances be
//! `t = fl(fl(b − o) · r)` for the plane `b`, origin `o ∈ [o₋, o₊]`, reciprocal
//! `r ∈ [r₋, r₊]`. Rounding is monotone, so with `A = fl(b_near − o_near)` (the near plane,
//! the origin bound that makes the difference smallest) every lane's entry distance is at
//! least `fl(A · (A ≥ 0 ? r₋ : r₊))`, and with `B = fl(b_far − o_far)` every exit distance
//! is at most `fl(B · (B ≥ 0 ? r₊ : r₋))`; the same choice holds for either sign of `r`.
//! A lane meets the box iff max(entries) ≤ min(exits) · (1 + 2γ₃), so if the bounds fail
//! that test no lane can pass it: the frustum never culls a box the per-lane test accepts.

use crate::accel::build::blocks::TriangleSoa;
use crate::accel::build::bvh::Bvh;
use crate::accel::build::wide::{WideNode, EMPTY};
#[cfg(test)]
use crate::accel::stats::NoStats;
use crate::accel::stats::Stats;
use crate::accel::traverse::packet::{nearest_leaf, Packet, PacketHits};
use crate::accel::traverse::prefetch::prefetch_children;
use crate::accel::traverse::sheared::ROBUST_SCALE;
use crate::accel::traverse::stack::Stack;
use crate::accel::Coherence;
use crate::math::lanes::{bits, max_in, min_in, F32s};
use wide::f32x8;

/// Interval bound of a packet's rays, per axis, ready for eight child boxes at a time.
pub struct Frustum {
    /// Whether the axis' reciprocal directions are negative (the near plane is `max`).
    neg: [bool; 3],
    /// Origin bound that gives the smallest near-plane difference (`o₊` for positive
    /// directions, `o₋` for negative ones), and the one that gives the largest far-plane one.
    o_near: [f32x8; 3],
    o_far: [f32x8; 3],
    /// Smallest and largest reciprocal direction.
    r_lo: [f32x8; 3],
    r_hi: [f32x8; 3],
    /// Smallest `tnear` of the valid lanes.
    tnear: f32x8,
    /// Which end of the lanes' segments the bound starts from.
    apex: Apex,
}

/// The end of the segments a [`Frustum`] starts from, and so its distance parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Apex {
    /// The rays as given: from their origins, distance `t`.
    Origins,
    /// The rays reversed from their far ends `o + tfar·d` along `−d`, distance
    /// `s = tfar − t` (shadow rays to one point light: their ends meet there).
    Ends,
}

/// Relative size of the margin around a converging bound's apex: `2⁻¹⁴` of the largest
/// coordinate along the segments, over a thousand times the few ulps of rounding it covers
/// (see [`Frustum::converging`]).
const APEX_MARGIN: f32 = 1.0 / 16384.0;

/// Largest spread of a packet's origins, per axis, as a share of the tree's largest
/// extent, for [`Frustum::if_tight`] to bound it: 1/50. And the largest spread of its
/// direction components, as a share of the longest: 0.2. AVX2, one thread, 262 k-triangle
/// teapot, kernel loops in turn (4 pairs): object-only refraction rays 1.15-1.34× faster
/// (median 1.27), mirror rays 1.14-1.43× (1.30); with the floor, mirror rays 1.02× and
/// gens 2-4 1.09×. Twice these bounds (1/20, 0.5) took the floor scene's gens 2-4 to
/// 0.83×, half of them gave 0.92-0.99× of these; every packet bounded, 0.26×.
pub const TIGHT_ORIGINS: f32 = 0.02;
pub const TIGHT_DIRECTIONS: f32 = 0.2;

impl Frustum {
    /// The bound of a packet the caller marks coherent ([`Coherence::Coherent`]: camera
    /// rays, tiles of them); `None` for incoherent batches, whose nearest hits take the BVH2
    /// packet walk unless the packet is tight ([`Frustum::if_tight`]). Rays that start on a
    /// surface may span a cloud of origins that the bound cannot split, and then the frustum
    /// walk visits every leaf near it (docs/PERFORMANCE.md, "Frustum culling").
    #[inline(always)]
    pub fn for_packet(p: &Packet, coh: Coherence) -> Option<Frustum> {
        match coh {
            Coherence::Coherent if Self::narrow(p) => Self::new(p),
            _ => None,
        }
    }

    /// Whether the valid lanes' direction components lie within [`TIGHT_DIRECTIONS`] of
    /// the longest: a coherent batch's packet that straddles the end of one run of pixels
    /// and the start of another (camera rays sorted by octant: 1.5 % of the packets span
    /// half an image row) would make its frustum walk visit half the scene.
    #[inline(always)]
    fn narrow(p: &Packet) -> bool {
        let v = p.valid;
        if v == 0 {
            return false;
        }
        let range = |c: F32s| max_in(c, v) - min_in(c, v);
        let dirs = range(p.d.x).max(range(p.d.y)).max(range(p.d.z));
        let longest = max_in(p.d.x.abs().fast_max(p.d.y.abs()).fast_max(p.d.z.abs()), v);
        dirs <= TIGHT_DIRECTIONS * longest
    }

    /// The bound of a packet the caller calls incoherent, when its lanes are tight enough
    /// for the bound to pay: origins within [`TIGHT_ORIGINS`] of `scale` (the tree's
    /// largest extent) of each other on every axis, direction components within
    /// [`TIGHT_DIRECTIONS`] of the largest, one octant. Mirror and refraction rays off a
    /// curved object, sorted or in pixel order, mostly are; bounces between a floor and
    /// an object, spread by sorting, mostly are not.
    #[inline(always)]
    pub fn if_tight(p: &Packet, scale: f32) -> Option<Frustum> {
        let v = p.valid;
        if v == 0 {
            return None;
        }
        let range = |c: F32s| max_in(c, v) - min_in(c, v);
        let spread = |c: [F32s; 3]| range(c[0]).max(range(c[1])).max(range(c[2]));
        let origins = spread([p.o.x, p.o.y, p.o.z]);
        let dirs = spread([p.d.x, p.d.y, p.d.z]);
        let longest = max_in(p.d.x.abs().fast_max(p.d.y.abs()).fast_max(p.d.z.abs()), v);
        // NaN (a non-finite lane) fails both comparisons.
        if origins <= TIGHT_ORIGINS * scale && dirs <= TIGHT_DIRECTIONS * longest {
            Self::new(p)
        } else {
            None
        }
    }

    /// The bound of the packet's valid lanes, or `None` when they span more than one octant
    /// (or none is valid).
    #[inline(always)]
    pub fn new(p: &Packet) -> Option<Frustum> {
        let o = [p.o.x, p.o.y, p.o.z];
        let r = [p.inv.x, p.inv.y, p.inv.z];
        Self::bound(o, r, p.valid, min_in(p.tnear, p.valid), 0.0, Apex::Origins)
    }

    /// The bound of the packet's segments walked backwards from their far ends, when those
    /// ends meet (within an eighth of the origins' spread: shadow rays to a point light),
    /// all are finite and the lanes share an octant; otherwise `None`. For occlusion only.
    ///
    /// Why it never culls a box a lane's own slab test accepts. Lane i's segment is
    /// `o + t·d`, `t ∈ [tnear, tfar]`; reversed, it is `e − s·d` with `e = o + tfar·d` and
    /// `s = tfar − t ∈ [0, tfar − tnear]`, the same points. The bound is the interval bound
    /// above with origins `fl(e)`, reciprocals `−r` (negation is exact) and
    /// `s ∈ [0, max fl(tfar − tnear)]`. What separates "the lane's test accepts the box"
    /// from "the exact reversed segment from `fl(e)` with reciprocal `−r` meets it" is
    /// rounding, each a few ulps of the largest coordinate `M = max(|o|∞ + tfar·|d|∞)`
    /// along the segments: of `fl(e)`, of `fl(tfar − tnear)`, of the lane's slab distances
    /// (bounded by [`ROBUST_SCALE`]), of `r = fl(1/d)` over the segment, and a triangle
    /// test that reports a hit a few ulps off its triangle. All are covered by widening
    /// the origin interval by `δ = M·2⁻¹⁴` per side: a ray from an origin within δ of
    /// `fl(e)` meets a box iff the ray from `fl(e)` meets the box grown by δ.
    #[inline(always)]
    pub fn converging(p: &Packet) -> Option<Frustum> {
        let valid = p.valid;
        // Rays to infinity (most incoherent sets) leave first.
        if valid == 0 || max_in(p.tfar, valid) == f32::INFINITY {
            return None;
        }
        let e = [
            p.o.x + p.d.x * p.tfar,
            p.o.y + p.d.y * p.tfar,
            p.o.z + p.d.z * p.tfar,
        ];
        let finite = e[0].is_finite() & e[1].is_finite() & e[2].is_finite();
        if bits(finite) & valid != valid {
            return None;
        }
        let extent = |c: [F32s; 3]| {
            (0..3).fold(0.0f32, |m, a| {
                m.max(max_in(c[a], valid) - min_in(c[a], valid))
            })
        };
        let o = [p.o.x, p.o.y, p.o.z];
        // NaN-free: every valid lane is finite here.
        if extent(e) * 8.0 >= extent(o) {
            return None;
        }
        let abs3 = |v: [F32s; 3]| v[0].abs().fast_max(v[1].abs()).fast_max(v[2].abs());
        let reach = abs3(o) + p.tfar * abs3([p.d.x, p.d.y, p.d.z]);
        let delta = max_in(reach, valid) * APEX_MARGIN + f32::MIN_POSITIVE;
        if !delta.is_finite() {
            return None;
        }
        let r = [-p.inv.x, -p.inv.y, -p.inv.z];
        Self::bound(e, r, valid, 0.0, delta, Apex::Ends)
    }

    /// The bound of rays from origins `o` with reciprocals `r` (the `valid` lanes), from
    /// distance `tnear`, the origin interval widened by `delta` on each side.
    #[inline(always)]
    fn bound(
        o: [F32s; 3],
        r: [F32s; 3],
        valid: u32,
        tnear: f32,
        delta: f32,
        apex: Apex,
    ) -> Option<Frustum> {
        if valid == 0 {
            return None;
        }
        let s = f32x8::splat;
        let zero = F32s::splat(0.0);
        let mut f = Frustum {
            neg: [false; 3],
            o_near: [s(0.0); 3],
            o_far: [s(0.0); 3],
            r_lo: [s(0.0); 3],
            r_hi: [s(0.0); 3],
            tnear: s(tnear),
            apex,
        };
        for a in 0..3 {
            let neg = bits(r[a].simd_lt(zero)) & valid;
            if neg != 0 && neg != valid {
                return None;
            }
            let (lo, hi) = (min_in(o[a], valid) - delta, max_in(o[a], valid) + delta);
            f.neg[a] = neg != 0;
            (f.o_near[a], f.o_far[a]) = if f.neg[a] {
                (s(lo), s(hi))
            } else {
                (s(hi), s(lo))
            };
            f.r_lo[a] = s(min_in(r[a], valid));
            f.r_hi[a] = s(max_in(r[a], valid));
        }
        Some(f)
    }

    /// The bound's largest distance: the largest `tfar` of the valid lanes, or for a
    /// reversed bound the largest `tfar − tnear` (lanes blocked to `tfar = −∞` drop out).
    #[inline(always)]
    pub(super) fn far(&self, p: &Packet, tfar: F32s) -> f32 {
        match self.apex {
            Apex::Origins => max_in(tfar, p.valid),
            Apex::Ends => max_in(tfar - p.tnear, p.valid),
        }
    }

    /// Entry-distance bounds of the eight children, and the bit set of the children some
    /// lane may meet before `tfar` (the largest `tfar` of the lanes still active).
    #[inline(always)]
    pub(super) fn slab8(&self, n: &WideNode, tfar: f32) -> (f32x8, u32) {
        let (lo, hi) = ([n.lo(0), n.lo(1), n.lo(2)], [n.hi(0), n.hi(1), n.hi(2)]);
        let (tmin, hits) = self.boxes8(lo, hi, tfar);
        (tmin, hits & n.filled())
    }

    /// The rows of the leaf block at row `first` (its `count` rows) whose boxes some lane
    /// may meet before `tfar`: a row no lane can hit is dropped before the rows are tested
    /// across the lanes. A row's box is the exact min and max of its corners, so the
    /// bound's argument for boxes holds for it as for the leaf's box around them; the rows
    /// it drops are rows the triangle test would miss for every lane, and the answers do
    /// not change.
    #[inline(always)]
    pub(super) fn rows8(&self, tris: &TriangleSoa, first: usize, count: usize, tfar: f32) -> u32 {
        let c = |k: usize| f32x8::new(*tris.column(first, k));
        let lo = |a: usize| c(a).fast_min(c(3 + a)).fast_min(c(6 + a));
        let hi = |a: usize| c(a).fast_max(c(3 + a)).fast_max(c(6 + a));
        let (_, hits) = self.boxes8([lo(0), lo(1), lo(2)], [hi(0), hi(1), hi(2)], tfar);
        hits & ((1u32 << count) - 1)
    }

    /// Entry-distance bounds of eight boxes `lo ..= hi`, and the bit set of those some
    /// lane may meet before `tfar`.
    #[inline(always)]
    fn boxes8(&self, lo: [f32x8; 3], hi: [f32x8; 3], tfar: f32) -> (f32x8, u32) {
        let zero = f32x8::splat(0.0);
        let axis = |a: usize| {
            let (near, far) = if self.neg[a] {
                (hi[a], lo[a])
            } else {
                (lo[a], hi[a])
            };
            let da = near - self.o_near[a];
            let db = far - self.o_far[a];
            let entry = da * da.simd_ge(zero).select(self.r_lo[a], self.r_hi[a]);
            let exit = db * db.simd_ge(zero).select(self.r_hi[a], self.r_lo[a]);
            (entry, exit)
        };
        let (ex, xx) = axis(0);
        let (ey, xy) = axis(1);
        let (ez, xz) = axis(2);
        let tmin = ex.fast_max(ey).fast_max(ez.fast_max(self.tnear));
        let tmax = (xx.fast_min(xy).fast_min(xz) * f32x8::splat(ROBUST_SCALE))
            .fast_min(f32x8::splat(tfar));
        (tmin, tmin.simd_le(tmax).to_bitmask())
    }
}

/// Stack entries: a wide tree of depth D needs at most 7·D + 1 (see the single-ray walk).
const STACK: usize = 1024;

/// Stack slot marker of an inner node (otherwise the slot of a leaf child).
const INNER: u32 = EMPTY;

/// Nearest hits of the packet over the wide tree, bounded by `f` (from this packet).
pub fn intersect<S: Stats>(
    bvh: &Bvh,
    wide: &[WideNode],
    p: &Packet,
    f: &Frustum,
    stats: &mut S,
) -> PacketHits {
    // A reversed bound's distances run from the far ends, which move as hits shorten tfar.
    debug_assert_eq!(
        f.apex,
        Apex::Origins,
        "nearest hits need a bound from the origins"
    );
    let mut h = PacketHits::misses(p);
    let mut tfar = p.tfar;
    walk(
        wide,
        &bvh.tris,
        p,
        f,
        &mut tfar,
        stats,
        |first, count, active, tfar| {
            let rows = f.rows8(&bvh.tris, first, count, f.far(p, *tfar));
            if rows != 0 {
                h.t = *tfar;
                nearest_leaf(bvh, p, (first, rows), active, &mut h);
                *tfar = h.t;
            }
        },
    );
    h
}

/// Frustum walk. The walk holds one current entry (a wide node, or a leaf child of one) in
/// registers: of the children the bound meets, the nearest by entry bound becomes current
/// and the others are pushed; a popped entry behind the largest active `tfar` is skipped. At
/// a leaf, the lanes meet its box one by one; `leaf(first, count, active, &mut tfar)` tests
/// the rows. Lanes shorten their `tfar` as they hit, so the bound's far end is recomputed
/// after each leaf. Every child in the bound (its wide node, or its leaf's block) is
/// prefetched before the walk moves on (docs/PERFORMANCE.md: camera packets 1.08× at 1 M).
#[inline(always)]
fn walk<S: Stats>(
    wide: &[WideNode],
    tris: &TriangleSoa,
    p: &Packet,
    f: &Frustum,
    tfar: &mut F32s,
    stats: &mut S,
    mut leaf: impl FnMut(usize, usize, u32, &mut F32s),
) {
    // (wide node, INNER or the slot of a leaf child of that node, entry bound)
    let mut stack = Stack::<(u32, u32, f32), STACK>::new();
    let mut far = f.far(p, *tfar);
    let (mut e, mut slot) = (0u32, INNER);
    loop {
        let n = &wide[e as usize];
        if slot != INNER {
            // A leaf child: its box lane by lane, then its rows for the lanes inside.
            let s = slot as usize;
            let lo = [n.min[0][s], n.min[1][s], n.min[2][s]];
            let hi = [n.max[0][s], n.max[1][s], n.max[2][s]];
            let (m, _) = p.slab_box(lo, hi, *tfar);
            let active = bits(m) & p.valid;
            stats.node(active.count_ones());
            if active != 0 {
                stats.tris(n.count[s], active.count_ones());
                leaf(n.child[s] as usize, n.count[s] as usize, active, tfar);
                far = f.far(p, *tfar);
            }
        } else {
            // An inner node against the frustum, eight boxes in one test.
            stats.node(p.valid.count_ones());
            let (tmin, hits) = f.slab8(n, far);
            if hits != 0 {
                let ts = tmin.to_array();
                let entry = |s: usize| {
                    if n.count[s] > 0 {
                        (e, s as u32, ts[s])
                    } else {
                        (n.child[s], INNER, ts[s])
                    }
                };
                prefetch_children(wide, tris, n, hits);
                let s = if hits & (hits - 1) == 0 {
                    hits.trailing_zeros() as usize
                } else {
                    stack.push_all_but_nearest(&ts, hits, entry)
                };
                (e, slot, _) = entry(s);
                continue;
            }
        }
        // Next: the top entry that does not lie beyond every lane's nearest hit.
        loop {
            match stack.pop() {
                None => return,
                Some((x, sl, t)) if t <= far => {
                    (e, slot) = (x, sl);
                    break;
                }
                Some(_) => {}
            }
        }
    }
}

#[cfg(test)]
#[path = "frustum_tests.rs"]
pub(crate) mod tests;
