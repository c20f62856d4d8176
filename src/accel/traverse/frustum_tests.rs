//! Tests of `accel/traverse/frustum.rs`.
use super::*;
use crate::accel::build::bvh::BuildQuality;
use crate::accel::build::wide::{collapse, WIDTH};
use crate::accel::traverse::{packet, wide_packet};
use crate::accel::{Ray, RayBatch};
use crate::math::lanes::LANES;
use crate::math::rng::SplitMix;
use glam::Vec3;

/// Bit set of the rays `start .. start + LANES` that single-ray occlusion finds blocked.
pub(crate) fn single_occlusion(bvh: &Bvh, wide: &[WideNode], rays: &RayBatch, start: usize) -> u32 {
    (0..LANES).fold(0, |b, l| {
        let hit =
            crate::accel::traverse::single::occluded(bvh, wide, &rays.get(start + l), &mut NoStats);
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

/// The rows a leaf's frustum keeps ([`Frustum::rows8`]) hold every row some lane of the
/// packet hits (the single-ray leaf test, lane by lane, on every leaf of a soup), and
/// tight packets drop rows: the culling is conservative and not empty.
#[test]
fn row_culling_keeps_every_row_a_lane_hits() {
    use crate::accel::traverse::sheared::leaf8;
    let tris = crate::accel::testing::soup(3000, 9, 8.0, 0.8);
    let bvh = Bvh::build(&tris, BuildQuality::Medium).unwrap();
    let leaves: Vec<(usize, usize)> = bvh
        .nodes
        .iter()
        .filter(|n| n.is_leaf() && n.count > 0)
        .map(|n| (n.first as usize, n.count as usize))
        .collect();
    let mut r = SplitMix(41);
    let (mut hit_rows, mut dropped) = (0, 0);
    for k in 0..400 {
        let b = coherent_packet(&mut r, [0.0, 0.01, 0.5][k % 3]);
        let p = Packet::load(&b, 0, LANES);
        let f = Frustum::new(&p).expect("one octant");
        let far = max_in(p.tfar, p.valid);
        for &(first, count) in &leaves {
            let kept = f.rows8(&bvh.tris, first, count, far);
            let all = (1u32 << count) - 1;
            let mut hit = 0;
            for l in (0..LANES).filter(|&l| p.valid >> l & 1 == 1) {
                let s = p.sheared_lane(l);
                let (tn, tf) = (p.tnear.as_array()[l], p.tfar.as_array()[l]);
                hit |= leaf8(&bvh.tris, first, &s, tn, tf, all).0;
            }
            assert_eq!(
                hit & !kept,
                0,
                "packet {k}, leaf {first}: a hit row dropped"
            );
            hit_rows += hit.count_ones();
            dropped += (all & !kept).count_ones();
        }
    }
    assert!(
        hit_rows > 200 && dropped > 10_000,
        "{hit_rows} rows hit, {dropped} dropped"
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

/// Packets from a surface (origins spread over a patch of a sphere, directions fanned
/// out around its normal, as mirror rays off a curved object): the tight ones get a
/// bound ([`Frustum::if_tight`]), and with it the frustum walk finds the per-lane BVH2
/// walk's nearest hits; packets whose origins or directions spread further get none.
#[test]
fn tight_surface_packets_are_bounded_and_find_the_plain_packets_hits() {
    let mut r = SplitMix(12);
    let tris: Vec<[Vec3; 3]> = (0..6000)
        .map(|_| {
            let c = v3(&mut r) * 20.0 - 10.0;
            let mut q = || c + (v3(&mut r) - 0.5) * 0.8;
            [q(), q(), q()]
        })
        .collect();
    let bvh = Bvh::build(&tris, BuildQuality::Medium).unwrap();
    let wide = collapse(&bvh);
    let scale = 20.0;
    let (mut bounded, mut loose, mut hits) = (0, 0, 0);
    for k in 0..400 {
        // Spread of origins and directions: inside the bounds for k % 4 < 2.
        let (so, sd) = [(0.1, 0.05), (0.3, 0.08), (2.0, 0.05), (0.1, 0.8)][k % 4];
        let n = (v3(&mut r) - 0.5).normalize();
        let centre = n * 3.0;
        let mut rays = RayBatch::default();
        for _ in 0..LANES {
            let o = centre + (v3(&mut r) - 0.5) * so;
            let d = n + (v3(&mut r) - 0.5) * sd;
            rays.push(Ray::new(o, d, 1e-3, f32::INFINITY));
        }
        let p = Packet::load(&rays, 0, LANES);
        let Some(f) = Frustum::if_tight(&p, scale) else {
            assert!(
                k % 4 >= 2 || Frustum::new(&p).is_none(),
                "packet {k}: tight, not bounded"
            );
            loose += 1;
            continue;
        };
        assert!(k % 4 < 2, "packet {k}: bounded though spread");
        bounded += 1;
        let want = packet::intersect(&bvh, &p, &mut NoStats);
        let got = intersect(&bvh, &wide, &p, &f, &mut NoStats);
        for l in 0..LANES {
            assert_eq!(got.row[l] >= 0, want.row[l] >= 0, "packet {k} lane {l}");
            if want.row[l] >= 0 {
                let (a, b) = (got.t.as_array()[l], want.t.as_array()[l]);
                assert_eq!(a.to_bits(), b.to_bits(), "packet {k} lane {l}: t");
                hits += 1;
            }
        }
    }
    assert!(
        bounded > 150 && loose > 150,
        "{bounded} bounded, {loose} loose"
    );
    assert!(hits > 300, "{hits} hits");
}
