//! Frustum traversal of the 8-wide tree for coherent packets (Embree's coherent packet
//! path; Boulos et al. 2006's interval culling): the packet's rays are bounded by one
//! interval "ray" per axis, and each wide node meets that bound in one `f32x8` test of its
//! eight children, whatever the number of lanes. Only at a leaf are the lanes tested one by
//! one against its box, so the leaf's triangles see exactly the lanes that reach it.
//!
//! The bound needs every valid lane's reciprocal direction to have the same sign per axis
//! (one octant); [`Frustum::new`] returns `None` otherwise and the packet walks the BVH2.
//!
//! Why the bound is conservative. Per axis, let a lane's slab distances be
//! `t = fl(fl(b − o) · r)` for the plane `b`, origin `o ∈ [o₋, o₊]`, reciprocal
//! `r ∈ [r₋, r₊]`. Rounding is monotone, so with `A = fl(b_near − o_near)` (the near plane,
//! the origin bound that makes the difference smallest) every lane's entry distance is at
//! least `fl(A · (A ≥ 0 ? r₋ : r₊))`, and with `B = fl(b_far − o_far)` every exit distance
//! is at most `fl(B · (B ≥ 0 ? r₊ : r₋))`; the same choice holds for either sign of `r`.
//! A lane meets the box iff max(entries) ≤ min(exits) · (1 + 2γ₃), so if the bounds fail
//! that test no lane can pass it: the frustum never culls a box the per-lane test accepts.

use crate::accel::build::bvh::Bvh;
use crate::accel::build::wide::{WideNode, EMPTY};
#[cfg(test)]
use crate::accel::stats::NoStats;
use crate::accel::stats::Stats;
use crate::accel::traverse::packet::{nearest_leaf, occlude_leaf, Packet, PacketHits};
use crate::accel::traverse::single::ROBUST_SCALE;
use crate::accel::traverse::stack::Stack;
use crate::accel::Coherence;
use crate::math::lanes::{bits, mask_from_bits, max_in, min_in, F32s};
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
}

impl Frustum {
    /// The bound of a packet the caller marks coherent ([`Coherence::Coherent`]: camera
    /// rays, tiles of them); `None` for incoherent batches, which take the other walks
    /// (nearest hits the BVH2 packet walk, occlusion the 8-wide packet walk). Rays that
    /// start on a surface span a cloud of origins that the bound cannot split, so every
    /// leaf near it would be visited (docs/PERFORMANCE.md, "Frustum culling").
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
        let valid = p.valid;
        if valid == 0 {
            return None;
        }
        let s = f32x8::splat;
        let zero = F32s::splat(0.0);
        let (o, r) = ([p.o.x, p.o.y, p.o.z], [p.inv.x, p.inv.y, p.inv.z]);
        let mut f = Frustum {
            neg: [false; 3],
            o_near: [s(0.0); 3],
            o_far: [s(0.0); 3],
            r_lo: [s(0.0); 3],
            r_hi: [s(0.0); 3],
            tnear: s(min_in(p.tnear, valid)),
        };
        for a in 0..3 {
            let neg = bits(r[a].simd_lt(zero)) & valid;
            if neg != 0 && neg != valid {
                return None;
            }
            let (lo, hi) = (min_in(o[a], valid), max_in(o[a], valid));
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

    /// Entry-distance bounds of the eight children, and the bit set of the children some
    /// lane may meet before `tfar` (the largest `tfar` of the lanes still active).
    #[inline(always)]
    fn slab8(&self, n: &WideNode, tfar: f32) -> (f32x8, u32) {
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
    let mut h = PacketHits::misses(p);
    let mut tfar = p.tfar;
    walk(
        wide,
        p,
        f,
        &mut tfar,
        stats,
        |first, count, active, tfar| {
            h.t = *tfar;
            nearest_leaf(bvh, p, first, count, active, &mut h);
            *tfar = h.t;
            0
        },
    );
    h
}

/// Occlusion of the packet over the wide tree: bit i set when lane i's segment is blocked.
pub fn occluded<S: Stats>(
    bvh: &Bvh,
    wide: &[WideNode],
    p: &Packet,
    f: &Frustum,
    stats: &mut S,
) -> u32 {
    let mut blocked = 0u32;
    let mut tfar = p.tfar;
    walk(
        wide,
        p,
        f,
        &mut tfar,
        stats,
        |first, count, active, tfar| {
            let hit = occlude_leaf(bvh, p, first, count, active & !blocked);
            // Blocked lanes get an empty interval: they drop out of every later leaf test.
            *tfar = mask_from_bits(hit).select(F32s::splat(f32::NEG_INFINITY), *tfar);
            blocked |= hit;
            blocked
        },
    );
    blocked
}

/// Frustum walk. The walk holds one current entry (a wide node, or a leaf child of one) in
/// registers: of the children the bound meets, the nearest by entry bound becomes current
/// and the others are pushed; a popped entry behind the largest active `tfar` is skipped. At
/// a leaf, the lanes meet its box one by one; `leaf(first, count, active, &mut tfar)` tests
/// the rows and returns the lanes that are finished (occlusion). Lanes shorten their `tfar`
/// as they hit (blocked lanes to −∞), so the bound's far end is recomputed after each leaf.
#[inline(always)]
fn walk<S: Stats>(
    wide: &[WideNode],
    p: &Packet,
    f: &Frustum,
    tfar: &mut F32s,
    stats: &mut S,
    mut leaf: impl FnMut(usize, usize, u32, &mut F32s) -> u32,
) {
    // (wide node, INNER or the slot of a leaf child of that node, entry bound)
    let mut stack = Stack::<(u32, u32, f32), STACK>::new();
    let mut done = 0u32;
    let mut far = max_in(*tfar, p.valid);
    let (mut e, mut slot) = (0u32, INNER);
    loop {
        let n = &wide[e as usize];
        let live = p.valid & !done;
        if slot != INNER {
            // A leaf child: its box lane by lane, then its rows for the lanes inside.
            let s = slot as usize;
            let lo = [n.min[0][s], n.min[1][s], n.min[2][s]];
            let hi = [n.max[0][s], n.max[1][s], n.max[2][s]];
            let (m, _) = p.slab_box(lo, hi, *tfar);
            let active = bits(m) & live;
            stats.node(active.count_ones());
            if active != 0 {
                stats.tris(n.count[s], active.count_ones());
                done |= leaf(n.child[s] as usize, n.count[s] as usize, active, tfar);
                if done & p.valid == p.valid {
                    return;
                }
                far = max_in(*tfar, p.valid);
            }
        } else {
            // An inner node against the frustum, eight boxes in one test.
            stats.node(live.count_ones());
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
                let s = if hits & (hits - 1) == 0 {
                    hits.trailing_zeros() as usize
                } else {
                    stack.push_all_but_nearest(&ts, hits, entry)
                };
                (e, slot, _) = entry(s);
                continue;
            }
        }
        // Next: the top entry that does not lie beyond every live lane's nearest hit.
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
    use crate::accel::traverse::packet;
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
            let mut n = WideNode {
                min: [[f32::INFINITY; WIDTH]; 3],
                max: [[f32::NEG_INFINITY; WIDTH]; 3],
                child: [0; WIDTH],
                count: [1; WIDTH],
            };
            let boxes: Vec<_> = (0..WIDTH).map(|_| random_box(&mut r, &b.get(0))).collect();
            for (s, (lo, hi)) in boxes.iter().enumerate() {
                for a in 0..3 {
                    n.min[a][s] = lo[a];
                    n.max[a][s] = hi[a];
                }
            }
            let (_, bits8) = f.slab8(&n, far);
            for (s, (lo, hi)) in boxes.iter().enumerate() {
                let lanes = bits(p.slab_box(*lo, *hi, tfar).0) & p.valid;
                let kept = bits8 >> s & 1 == 1;
                if lanes != 0 {
                    met += 1;
                    assert!(
                        kept,
                        "packet {k} box {s}: lanes {lanes:b} meet it, bound culls it"
                    );
                } else {
                    missed += 1;
                    culled += (!kept && spread <= 0.01) as usize;
                }
            }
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
                occluded(&bvh, &wide, &p, &f, &mut NoStats),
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
