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
use crate::accel::traverse::single::{prefetch_children, ROBUST_SCALE};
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

impl Frustum {
    /// The bound of a packet the caller marks coherent ([`Coherence::Coherent`]: camera
    /// rays, tiles of them); `None` for incoherent batches, whose nearest hits take the BVH2
    /// packet walk. Rays that start on a surface span a cloud of origins that the bound
    /// cannot split, so the frustum walk would visit every leaf near it (docs/PERFORMANCE.md,
    /// "Frustum culling").
    #[inline(always)]
    pub fn for_packet(p: &Packet, coh: Coherence) -> Option<Frustum> {
        match coh {
            Coherence::Coherent => Self::new(p),
            Coherence::Incoherent => None,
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
        let zero = f32x8::splat(0.0);
        let axis = |a: usize| {
            let (near, far) = if self.neg[a] {
                (n.hi(a), n.lo(a))
            } else {
                (n.lo(a), n.hi(a))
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
        (tmin, tmin.simd_le(tmax).to_bitmask() & n.filled())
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
            h.t = *tfar;
            nearest_leaf(bvh, p, first, count, active, &mut h);
            *tfar = h.t;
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
pub(crate) mod tests {
    use super::*;
    use crate::accel::build::bvh::BuildQuality;
    use crate::accel::build::wide::{collapse, WIDTH};
    use crate::accel::traverse::{packet, wide_packet};
    use crate::accel::{Ray, RayBatch};
    use crate::math::lanes::LANES;
    use crate::math::rng::SplitMix;
    use glam::Vec3;

    /// Bit set of the rays `start .. start + LANES` that single-ray occlusion finds blocked.
    pub(crate) fn single_occlusion(
        bvh: &Bvh,
        wide: &[WideNode],
        rays: &RayBatch,
        start: usize,
    ) -> u32 {
        (0..LANES).fold(0, |b, l| {
            let hit = crate::accel::traverse::single::occluded(
                bvh,
                wide,
                &rays.get(start + l),
                &mut NoStats,
            );
            b | (hit as u32) << l
        })
    }

    fn v3(r: &mut SplitMix) -> Vec3 {
        Vec3::new(r.next_f32(), r.next_f32(), r.next_f32())
    }

    /// A packet of rays in one octant: origins within `spread` of a point, directions
    /// jittered around a base direction, random intervals, and a few invalid lanes.
    fn coherent_packet(r: &mut SplitMix, spread: f32) -> RayBatch {
        let o = v3(r) * 8.0 - 4.0;
        let base = (v3(r) - 0.5).normalize();
        let mut b = RayBatch::default();
        for _ in 0..LANES {
            let mut d = base + (v3(r) - 0.5) * 0.1;
            for a in 0..3 {
                // Keep the octant (zero components stay as they are: ±0 both occur).
                if d[a].signum() != base[a].signum() {
                    d[a] = -d[a] * 1e-3;
                }
            }
            let tnear = if r.next_f32() < 0.3 {
                0.0
            } else {
                r.next_f32()
            };
            let tfar = if r.next_f32() < 0.2 {
                f32::INFINITY
            } else {
                tnear + r.next_f32() * 10.0
            };
            b.push(Ray::new(o + (v3(r) - 0.5) * spread, d, tnear, tfar));
        }
        if r.next_f32() < 0.3 {
            b.tnear[3] = f32::NAN;
        }
        b
    }

    /// A box anywhere, or (half the time) near the packet's first ray.
    fn random_box(r: &mut SplitMix, ray: &Ray) -> ([f32; 3], [f32; 3]) {
        let c = if r.next_f32() < 0.5 {
            v3(r) * 10.0 - 5.0
        } else {
            ray.org + ray.dir * (r.next_f32() * 6.0) + (v3(r) - 0.5) * 1.5
        };
        let mut e = v3(r) * if r.next_f32() < 0.5 { 0.2 } else { 3.0 };
        if r.next_f32() < 0.2 {
            e[(r.next_u64() % 3) as usize] = 0.0; // flat boxes: axis-aligned triangles
        }
        ((c - e).to_array(), (c + e).to_array())
    }

    /// Eight boxes as one wide node against the bound and against each lane's own slab test:
    /// asserts that no box a lane meets is culled, and returns (boxes met, boxes no lane
    /// meets, of those the ones the bound culls).
    fn bound_against_lanes(
        f: &Frustum,
        p: &Packet,
        far: f32,
        boxes: &[([f32; 3], [f32; 3])],
        k: usize,
    ) -> (usize, usize, usize) {
        let mut n = WideNode {
            min: [[f32::INFINITY; WIDTH]; 3],
            max: [[f32::NEG_INFINITY; WIDTH]; 3],
            child: [0; WIDTH],
            count: [1; WIDTH],
        };
        for (s, (lo, hi)) in boxes.iter().enumerate() {
            for a in 0..3 {
                n.min[a][s] = lo[a];
                n.max[a][s] = hi[a];
            }
        }
        let (_, bits8) = f.slab8(&n, far);
        let (mut met, mut missed, mut culled) = (0, 0, 0);
        for (s, (lo, hi)) in boxes.iter().enumerate() {
            let lanes = bits(p.slab_box(*lo, *hi, p.tfar).0) & p.valid;
            let kept = bits8 >> s & 1 == 1;
            if lanes != 0 {
                met += 1;
                assert!(
                    kept,
                    "packet {k} box {s}: lanes {lanes:b} meet it, bound culls it"
                );
            } else {
                missed += 1;
                culled += !kept as usize;
            }
        }
        (met, missed, culled)
    }

    /// The invariant the walk rests on: no box that a lane's own slab test accepts is culled
    /// by the packet's bound. And the bound is not vacuous: it culls most boxes that no lane
    /// meets when the packet is tight.
    #[test]
    fn bound_never_culls_a_box_a_lane_meets() {
        let mut r = SplitMix(77);
        let (mut met, mut missed, mut culled) = (0, 0, 0);
        for k in 0..3000 {
            let spread = [0.0, 0.01, 0.5, 4.0][k % 4];
            let b = coherent_packet(&mut r, spread);
            let p = Packet::load(&b, 0, LANES);
            let f = Frustum::new(&p).expect("one octant");
            let tfar = p.tfar;
            let far = max_in(tfar, p.valid);
            let boxes: Vec<_> = (0..WIDTH).map(|_| random_box(&mut r, &b.get(0))).collect();
            let (m, x, c) = bound_against_lanes(&f, &p, far, &boxes, k);
            met += m;
            missed += x;
            culled += if spread <= 0.01 { c } else { 0 };
        }
        assert!(
            met > 2000 && missed > 2000,
            "both cases occur: {met} met, {missed} missed"
        );
        assert!(
            culled * 4 > missed,
            "the bound must cull tight packets: {culled} of {missed}"
        );
    }

    /// A packet of shadow rays: origins within `spread` of a point, each aimed at one light
    /// (unnormalised `light − o` with tfar just short of 1, or unit directions with tfar
    /// just short of the distance), tnear 0 or a small offset, and now and then an invalid
    /// lane.
    fn shadow_packet(r: &mut SplitMix, spread: f32) -> RayBatch {
        let c = v3(r) * 8.0 - 4.0;
        let light = c + (v3(r) - 0.5).normalize() * (1.0 + 8.0 * r.next_f32());
        let unit = r.next_f32() < 0.5;
        let mut b = RayBatch::default();
        for _ in 0..LANES {
            let o = c + (v3(r) - 0.5) * spread;
            let tnear = if r.next_f32() < 0.5 { 0.0 } else { 1e-4 };
            let to = light - o;
            if unit {
                b.push(Ray::new(
                    o,
                    to.normalize(),
                    tnear,
                    to.length() * (1.0 - 1e-4),
                ));
            } else {
                b.push(Ray::new(o, to, tnear, 1.0 - 1e-4));
            }
        }
        if r.next_f32() < 0.2 {
            b.tfar[2] = -1.0;
        }
        b
    }

    /// The converging bound's invariant, as for the bound from the origins: no box a lane's
    /// own slab test accepts is culled, boxes near the light and near the origins included;
    /// and it culls most boxes no lane meets, however far apart the origins.
    #[test]
    fn converging_bound_never_culls_a_box_a_lane_meets() {
        let mut r = SplitMix(78);
        let (mut met, mut missed, mut culled, mut bounded) = (0, 0, 0, 0);
        for k in 0..4000 {
            let spread = [0.01, 0.2, 1.0, 3.0][k % 4];
            let b = shadow_packet(&mut r, spread);
            let p = Packet::load(&b, 0, LANES);
            let Some(f) = Frustum::converging(&p) else {
                continue;
            };
            bounded += 1;
            let tfar = p.tfar;
            let far = f.far(&p, tfar);
            let boxes: Vec<_> = (0..WIDTH)
                .map(|_| {
                    // Around a point of a lane's segment (its ends included), with a corner
                    // on it (where rounding decides), or anywhere.
                    let ray = b.get((r.next_u64() % LANES as u64) as usize);
                    let t = [0.0, 1.0, r.next_f32()][(r.next_u64() % 3) as usize];
                    let c = ray.org + ray.dir * (t * ray.tfar.max(0.0));
                    let e = v3(&mut r) * [1e-6, 0.001, 0.05, 1.0][(r.next_u64() % 4) as usize];
                    match r.next_u64() % 4 {
                        0 => random_box(&mut r, &ray),
                        1 => (c.to_array(), (c + e).to_array()),
                        2 => ((c - e).to_array(), c.to_array()),
                        _ => {
                            let c = c + (v3(&mut r) - 0.5) * 4.0 * e;
                            ((c - e).to_array(), (c + e).to_array())
                        }
                    }
                })
                .collect();
            let (m, x, c) = bound_against_lanes(&f, &p, far, &boxes, k);
            met += m;
            missed += x;
            culled += c;
        }
        assert!(bounded > 2000, "most shadow packets are bounded: {bounded}");
        assert!(
            met > 4000 && missed > 4000,
            "both cases occur: {met} met, {missed} missed"
        );
        assert!(
            culled * 2 > missed,
            "the bound must cull what no lane meets: {culled} of {missed}"
        );
    }

    /// Packets that do not meet at their far ends, or reach infinity, get no converging
    /// bound: camera rays (one origin, spread ends) and infinite shadow rays.
    #[test]
    fn only_segments_that_meet_converge() {
        let mut b = RayBatch::default();
        for l in 0..LANES {
            let d = Vec3::new(0.1 + l as f32 * 0.01, 1.0, 1.0);
            b.push(Ray::new(Vec3::ZERO, d, 0.0, 10.0));
        }
        assert!(Frustum::converging(&Packet::load(&b, 0, LANES)).is_none());
        let mut r = SplitMix(3);
        let s = shadow_packet(&mut r, 0.5);
        assert!(Frustum::converging(&Packet::load(&s, 0, LANES)).is_some());
        let mut inf = s.clone();
        inf.tfar[0] = f32::INFINITY;
        assert!(Frustum::converging(&Packet::load(&inf, 0, LANES)).is_none());
    }

    #[test]
    fn packets_spanning_octants_have_no_bound() {
        let mut b = RayBatch::default();
        for l in 0..LANES {
            let dx = if l == 5 { -0.1 } else { 0.1 };
            b.push(Ray::new(Vec3::ZERO, Vec3::new(dx, 1.0, 1.0), 0.0, 1.0));
        }
        assert!(Frustum::new(&Packet::load(&b, 0, LANES)).is_none());
        // The stray lane invalid: the rest share an octant.
        b.tfar[5] = -1.0;
        assert!(Frustum::new(&Packet::load(&b, 0, LANES)).is_some());
    }

    /// Shadow packets over a soup, to lights inside and beside it: the converging bound's
    /// walk blocks exactly the lanes single rays find blocked.
    #[test]
    fn converging_packets_block_the_lanes_single_rays_block() {
        // Centred on the packets' points (within 4 of the origin).
        let tris: Vec<[Vec3; 3]> = crate::accel::testing::soup(6000, 41, 10.0, 0.6)
            .into_iter()
            .map(|t| t.map(|v| v - 5.0))
            .collect();
        let bvh = Bvh::build(&tris, BuildQuality::Medium).unwrap();
        let wide = collapse(&bvh);
        let mut r = SplitMix(42);
        let (mut blocked, mut free, mut bounded) = (0, 0, 0);
        for k in 0..1500 {
            let b = shadow_packet(&mut r, [0.05, 0.5, 2.0][k % 3]);
            let p = Packet::load(&b, 0, LANES);
            let Some(f) = Frustum::converging(&p) else {
                continue;
            };
            bounded += 1;
            let want = single_occlusion(&bvh, &wide, &b, 0);
            let got = wide_packet::occluded(&bvh, &wide, &p, Some(&f), &mut NoStats);
            assert_eq!(got, want, "packet {k}");
            blocked += want.count_ones();
            free += (p.valid & !want).count_ones();
        }
        assert!(bounded > 1000, "{bounded} packets bounded");
        assert!(
            blocked > 1000 && free > 1000,
            "{blocked} blocked, {free} free"
        );
    }

    /// Camera packets over a soup: the frustum walk finds the nearest hits (t bit-equal,
    /// the same triangle but for ties) of the per-lane BVH2 walk, and the occlusion of
    /// single rays.
    #[test]
    fn frustum_packets_find_the_hits_of_plain_packets() {
        let mut r = SplitMix(5);
        let tris: Vec<[Vec3; 3]> = (0..6000)
            .map(|_| {
                let c = v3(&mut r) * 10.0 - 5.0;
                let mut q = || c + (v3(&mut r) - 0.5) * 0.6;
                [q(), q(), q()]
            })
            .collect();
        let bvh = Bvh::build(&tris, BuildQuality::Medium).unwrap();
        let wide = collapse(&bvh);
        let eye = Vec3::new(0.3, 1.1, -12.0);
        let (w, h) = (160, 48);
        let mut rays = RayBatch::default();
        for y in 0..h {
            for x in 0..w {
                let d = Vec3::new(x as f32 / w as f32 - 0.5, y as f32 / h as f32 - 0.5, 1.0);
                let tfar = if (x + y) % 7 == 0 {
                    12.0
                } else {
                    f32::INFINITY
                };
                rays.push(Ray::new(eye, d, 0.0, tfar));
            }
        }
        let (mut hits, mut blocked, mut bounded) = (0, 0, 0);
        for start in (0..rays.len()).step_by(LANES) {
            let p = Packet::load(&rays, start, LANES);
            let Some(f) = Frustum::new(&p) else { continue };
            bounded += 1;
            let want = packet::intersect(&bvh, &p, &mut NoStats);
            let got = intersect(&bvh, &wide, &p, &f, &mut NoStats);
            for l in 0..LANES {
                let (a, b) = (got.t.as_array()[l], want.t.as_array()[l]);
                assert_eq!(got.row[l] >= 0, want.row[l] >= 0, "ray {}", start + l);
                if want.row[l] >= 0 {
                    assert_eq!(a.to_bits(), b.to_bits(), "ray {}: t", start + l);
                    hits += 1;
                }
            }
            let occ_want = single_occlusion(&bvh, &wide, &rays, start);
            assert_eq!(
                wide_packet::occluded(&bvh, &wide, &p, Some(&f), &mut NoStats),
                occ_want,
                "packet {start}"
            );
            blocked += occ_want.count_ones();
        }
        assert!(
            bounded * LANES > rays.len() / 2,
            "most camera packets are in one octant"
        );
        assert!(
            hits > 1000 && blocked > 1000,
            "{hits} hits, {blocked} blocked"
        );
    }
}
