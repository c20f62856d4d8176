//! Tests of the native backend: every path against brute force and against each other.
use super::super::f64_lanes::{rows_f64, widen};
use super::*;
use crate::accel::traverse::packet::Packet;
use crate::accel::traverse::triangle::intersect_one;
use crate::math::rng::SplitMix;

fn soup(n: usize, seed: u64) -> Vec<[Vec3; 3]> {
    let mut r = SplitMix(seed);
    (0..n)
        .map(|_| {
            let c = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 4.0;
            let mut p = || c + (Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5) * 0.8;
            [p(), p(), p()]
        })
        .collect()
}

fn random_rays(n: usize, seed: u64) -> RayBatch {
    let mut r = SplitMix(seed);
    let mut b = RayBatch::with_capacity(n);
    for _ in 0..n {
        let o = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 6.0 - 1.0;
        let d = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5;
        b.push(Ray::new(o, d, 0.0, f32::INFINITY));
    }
    b
}

/// Brute force over every triangle: the reference the BVH kernels must equal.
fn brute(tris: &[[Vec3; 3]], r: &Ray) -> Hit {
    let mut best = Hit::MISS;
    for (i, t) in tris.iter().enumerate() {
        if let Some((t, u, v)) = intersect_one(r.org, r.dir, t, r.tnear, best.t.min(r.tfar)) {
            if t < best.t {
                best = Hit {
                    t,
                    u,
                    v,
                    prim: i as i32,
                };
            }
        }
    }
    best
}

#[test]
fn single_and_packet_kernels_equal_brute_force() {
    let tris = soup(2000, 11);
    let acc = NativeIntersector::new(&tris, BuildQuality::Medium).unwrap();
    let rays = random_rays(3001, 5);
    let mut hs = HitBatch::default();
    let mut hp = HitBatch::default();
    acc.intersect(&rays, &mut hs, TraceMode::Single, Coherence::Incoherent);
    acc.intersect(&rays, &mut hp, TraceMode::Packets, Coherence::Incoherent);
    let mut hits = 0;
    for i in 0..rays.len() {
        let b = brute(&tris, &rays.get(i));
        for h in [hs.get(i), hp.get(i)] {
            assert_eq!(h.is_hit(), b.is_hit(), "ray {i}");
            if b.is_hit() {
                assert!(
                    (h.t - b.t).abs() <= 1e-6 * b.t.max(1.0),
                    "ray {i}: {h:?} vs {b:?}"
                );
                if h.prim == b.prim {
                    assert!((h.u - b.u).abs() < 1e-5 && (h.v - b.v).abs() < 1e-5);
                }
            }
        }
        hits += b.is_hit() as usize;
    }
    assert!(hits > 500, "the test set must actually hit things: {hits}");
}

/// A lane handed over to the single walk with its packet's setup (reciprocal direction,
/// shear) walks exactly as the same ray traced alone: same t, barycentrics and row, bit for
/// bit, also for directions with zero, tiny and negative components (where the reciprocal's
/// sign and the shear's axis choice could part ways).
#[test]
fn a_handed_over_lane_walks_as_the_same_ray_alone() {
    use crate::accel::traverse::single;
    let tris = soup(3000, 14);
    let acc = NativeIntersector::new(&tris, BuildQuality::Medium).unwrap();
    let mut rays = random_rays(1500, 15);
    let mut r = SplitMix(16);
    for k in 0..500 {
        let o = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 6.0 - 1.0;
        let mut d = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5;
        // Zero, signed-zero and denormal components, and exact ties between axes.
        match k % 5 {
            0 => d.x = 0.0,
            1 => d.y = -0.0,
            2 => d.z = 1e-40,
            3 => d.y = d.x,
            _ => d = -d.abs(),
        }
        rays.push(Ray::new(o, d, 0.0, f32::INFINITY));
    }
    let mut hits = 0;
    for start in (0..rays.len()).step_by(LANES) {
        let n = (rays.len() - start).min(LANES);
        let p = Packet::load(&rays, start, n);
        for l in 0..n {
            let ray = rays.get(start + l);
            let (alone, ra) = single::nearest_from(&acc.bvh, &acc.wide, 0, &ray, &mut NoStats);
            let (lane, rl) = {
                let (lane, sr) = p.lane_setup(l);
                single::nearest_from_lane(&acc.bvh, &acc.wide, 0, lane, sr, ray.tfar, &mut NoStats)
            };
            assert_eq!(ra, rl, "ray {}", start + l);
            assert_eq!(
                [alone.t, alone.u, alone.v].map(f32::to_bits),
                [lane.t, lane.u, lane.v].map(f32::to_bits),
                "ray {}",
                start + l
            );
            assert_eq!(alone.prim, lane.prim, "ray {}", start + l);
            hits += usize::from(ra >= 0);
        }
    }
    assert!(hits > 400, "the set must hit: {hits}");
}

/// Single rays walked several at a time (`single::nearest_stream`, each walk one step in
/// turn, a finished one taking the next ray) find each ray's hit bit for bit as its walk
/// alone does, invalid rays (misses at once) and short tfar included, for any number of
/// walks in flight; and `intersect` takes that path on a tree past the stream threshold.
#[test]
fn streamed_single_rays_find_the_hits_of_rays_walked_alone() {
    use crate::accel::traverse::single;
    let tris = soup(3000, 21);
    let acc = NativeIntersector::new(&tris, BuildQuality::Medium).unwrap();
    let mut rays = random_rays(2000, 22);
    let mut r = SplitMix(23);
    for k in 0..600 {
        let o = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 6.0 - 1.0;
        let d = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5;
        rays.push(match k % 3 {
            0 => Ray::new(o, Vec3::ZERO, 0.0, f32::INFINITY), // invalid: no direction
            1 => Ray::new(o, d, 0.0, 0.5 + r.next_f32()),     // short tfar
            _ => Ray::new(Vec3::splat(f32::NAN), d, 0.0, 1.0), // invalid: NaN origin
        });
    }
    let alone: Vec<(Hit, i64)> = (0..rays.len())
        .map(|i| single::nearest(&acc.bvh, &acc.wide, &rays.get(i), &mut NoStats))
        .collect();
    let key = |(h, row): (Hit, i64)| ([h.t, h.u, h.v].map(f32::to_bits), h.prim, row);
    let check = |got: Vec<Option<(Hit, i64)>>, w: usize| {
        for (i, g) in got.into_iter().enumerate() {
            let g = g.unwrap_or_else(|| panic!("{w} walks: ray {i} never answered"));
            assert_eq!(key(g), key(alone[i]), "{w} walks: ray {i}");
        }
    };
    macro_rules! streamed {
        ($w:literal) => {{
            let mut got = vec![None; rays.len()];
            let ray = |j: usize| rays.get(j);
            let out = |j: usize, h: Hit, row: i64| {
                assert!(got[j].replace((h, row)).is_none(), "ray {j} answered twice");
            };
            single::nearest_stream::<$w, _>(
                &acc.bvh,
                &acc.wide,
                rays.len(),
                ray,
                out,
                &mut NoStats,
            );
            check(got, $w);
        }};
    }
    streamed!(1);
    streamed!(2);
    streamed!(3);
    streamed!(4);
    assert!(
        alone.iter().filter(|a| a.1 >= 0).count() > 500,
        "the set must hit"
    );
    // Through the backend: a soup past the threshold, traced singly, equals brute force.
    let big = soup(40_000, 24);
    let acc = NativeIntersector::new(&big, BuildQuality::Medium).unwrap();
    assert!(acc.tree_bytes() >= single::STREAM_MIN_BYTES);
    let rays = random_rays(300, 25);
    let mut hits = HitBatch::default();
    acc.intersect(&rays, &mut hits, TraceMode::Single, Coherence::Incoherent);
    for i in 0..rays.len() {
        let want = brute(&big, &rays.get(i));
        assert_eq!(hits.prim[i], want.prim, "ray {i}");
        assert!((hits.t[i] - want.t).abs() <= 1e-5 * want.t.max(1.0) || want.prim < 0);
    }
}

/// Handing lanes over to the wide tree (at the root, at 4 lanes, at 1) finds the same
/// nearest hits as packets that never hand over.
#[test]
fn hybrid_packets_find_the_hits_of_plain_packets() {
    let tris = soup(3000, 12);
    let acc = NativeIntersector::new(&tris, BuildQuality::Medium).unwrap();
    let rays = random_rays(2001, 13);
    let hand = packet::Handover {
        wide: &acc.wide,
        wide_of: &acc.wide_of,
    };
    let mut hits = 0;
    for start in (0..rays.len()).step_by(LANES) {
        let n = (rays.len() - start).min(LANES);
        let p = Packet::load(&rays, start, n);
        let plain = packet::intersect(&acc.bvh, &p, &mut NoStats);
        for switch in [LANES as u32, 4, 2, 1] {
            let h = packet::intersect_hybrid(&acc.bvh, Some((hand, switch)), &p, &mut NoStats);
            for l in 0..n {
                assert_eq!(
                    h.row[l] >= 0,
                    plain.row[l] >= 0,
                    "ray {} switch {switch}",
                    start + l
                );
                if plain.row[l] >= 0 {
                    let (a, b) = (h.t.as_array()[l], plain.t.as_array()[l]);
                    assert!(
                        (a - b).abs() <= 1e-6 * b.max(1.0),
                        "ray {}: t {a} vs {b}",
                        start + l
                    );
                }
            }
        }
        hits += plain.row[..n].iter().filter(|&&r| r >= 0).count();
    }
    assert!(hits > 500, "the set must hit: {hits}");
}

#[test]
fn occlusion_agrees_with_nearest_hit() {
    let tris = soup(1000, 2);
    let acc = NativeIntersector::new(&tris, BuildQuality::Fast).unwrap();
    let mut rays = random_rays(2000, 9);
    for t in rays.tfar.iter_mut().step_by(2) {
        *t = 0.7;
    }
    let mut h = HitBatch::default();
    acc.intersect(&rays, &mut h, TraceMode::Single, Coherence::Incoherent);
    for mode in [TraceMode::Single, TraceMode::Packets] {
        let mut o = Vec::new();
        acc.occluded(&rays, &mut o, mode, Coherence::Incoherent);
        for i in 0..rays.len() {
            assert_eq!(o[i], h.get(i).is_hit(), "ray {i} {mode:?}");
        }
    }
}

/// A hit at t = 0 lies before any tnear > 0, even when tnear·|det| underflows to zero
/// (found by the ray fuzzer: the teapot's bottom centre, tnear = 2.6e-32).
#[test]
fn hits_before_a_tiny_tnear_are_rejected_in_every_kernel() {
    let e = 1e-18f32;
    let tris = [[
        Vec3::new(-e, -e, 0.0),
        Vec3::new(e, -e, 0.0),
        Vec3::new(0.0, e, 0.0),
    ]];
    let acc = NativeIntersector::new(&tris, BuildQuality::Fast).unwrap();
    let before = Ray::new(Vec3::ZERO, Vec3::Z, 1e-30, f32::INFINITY);
    let at = Ray::new(Vec3::ZERO, Vec3::Z, 0.0, f32::INFINITY);
    assert!(intersect_one(before.org, before.dir, &tris[0], before.tnear, before.tfar).is_none());
    assert!(intersect_one(at.org, at.dir, &tris[0], at.tnear, at.tfar).is_some());
    assert!(!acc.intersect1(&before).is_hit() && !acc.occluded1(&before));
    assert!(acc.intersect1(&at).is_hit() && acc.occluded1(&at));
    let b = RayBatch::from_rays(&[before, at]);
    for mode in [TraceMode::Single, TraceMode::Packets] {
        let mut h = HitBatch::default();
        acc.intersect(&b, &mut h, mode, Coherence::Incoherent);
        assert_eq!(h.prim, vec![-1, 0], "{mode:?}");
        let mut o = Vec::new();
        acc.occluded(&b, &mut o, mode, Coherence::Incoherent);
        assert_eq!(o, vec![false, true], "{mode:?}");
    }
}

#[test]
fn invalid_rays_are_misses() {
    let tris = soup(50, 1);
    let acc = NativeIntersector::new(&tris, BuildQuality::Fast).unwrap();
    let c = Vec3::splat(2.0);
    let bad = [
        Ray::new(Vec3::splat(f32::NAN), Vec3::X, 0.0, 10.0),
        Ray::new(c, Vec3::new(f32::INFINITY, 0.0, 0.0), 0.0, 10.0),
        Ray::new(c, Vec3::ZERO, 0.0, 10.0),
        Ray::new(c - Vec3::X * 5.0, Vec3::X, 5.0, 1.0),
        Ray::new(c, Vec3::X, f32::NAN, 10.0),
    ];
    let b = RayBatch::from_rays(&bad);
    for mode in [TraceMode::Single, TraceMode::Packets] {
        let mut h = HitBatch::default();
        acc.intersect(&b, &mut h, mode, Coherence::Incoherent);
        assert!(h.prim.iter().all(|&p| p == -1));
        assert!(h.t.iter().all(|t| *t == f32::INFINITY));
        let mut o = Vec::new();
        acc.occluded(&b, &mut o, mode, Coherence::Incoherent);
        assert!(o.iter().all(|x| !x));
    }
}

/// Wraps the native backend but keeps the trait's default (copying) ordered methods.
struct Copying<'a>(&'a NativeIntersector);
impl Intersector for Copying<'_> {
    fn name(&self) -> &'static str {
        "copying"
    }
    fn triangle_count(&self) -> usize {
        self.0.triangle_count()
    }
    fn intersect1(&self, ray: &Ray) -> Hit {
        self.0.intersect1(ray)
    }
    fn occluded1(&self, ray: &Ray) -> bool {
        self.0.occluded1(ray)
    }
    fn intersect(&self, r: &RayBatch, h: &mut HitBatch, m: TraceMode, c: Coherence) {
        self.0.intersect(r, h, m, c)
    }
    fn occluded(&self, r: &RayBatch, o: &mut Vec<bool>, m: TraceMode, c: Coherence) {
        self.0.occluded(r, o, m, c)
    }
}

#[test]
fn ordered_tracing_answers_each_ray_in_its_own_slot() {
    let tris = soup(1500, 4);
    let acc = NativeIntersector::new(&tris, BuildQuality::Medium).unwrap();
    let mut rays = random_rays(1203, 8);
    for t in rays.tfar.iter_mut().step_by(3) {
        *t = 0.9;
    }
    // A scrambled order (reversed, then every pair swapped: copied before tracing), and
    // one of mostly runs (packets of 16 in reverse order, every fourth one reversed
    // inside: traced by gathering lanes).
    let mut scrambled: Vec<u32> = (0..rays.len() as u32).rev().collect();
    for p in scrambled.chunks_mut(2) {
        p.reverse();
    }
    let all: Vec<u32> = (0..rays.len() as u32).collect();
    let blocks = all.chunks_exact(LANES);
    let tail = blocks.remainder();
    let mut runs: Vec<u32> = Vec::new();
    for (k, b) in blocks.rev().enumerate() {
        let mut b = b.to_vec();
        if k % 4 == 3 {
            b.reverse();
        }
        runs.extend(b);
    }
    runs.extend(tail);
    assert!(!mostly_runs(&scrambled) && mostly_runs(&runs));
    let copying = Copying(&acc);
    let backends: [&dyn Intersector; 2] = [&acc, &copying];
    let inc = Coherence::Incoherent;
    let (mut hits, mut occ) = (0, 0);
    for (mode, order) in [TraceMode::Single, TraceMode::Packets]
        .into_iter()
        .flat_map(|m| [(m, &scrambled), (m, &runs)])
    {
        let mut want = HitBatch::default();
        acc.intersect(&rays, &mut want, mode, inc);
        let mut want_o = Vec::new();
        acc.occluded(&rays, &mut want_o, mode, inc);
        for b in backends {
            let mut h = HitBatch::default();
            b.intersect_ordered(&rays, order, &mut h, mode, inc);
            assert_eq!(h, want, "{} {mode:?}", b.name());
            let mut o = Vec::new();
            b.occluded_ordered(&rays, order, &mut o, mode, inc);
            assert_eq!(o, want_o, "{} {mode:?}", b.name());
        }
        hits += want.prim.iter().filter(|&&p| p >= 0).count();
        occ += want_o.iter().filter(|&&x| x).count();
    }
    assert!(
        hits > 300 && occ > 300,
        "the set must hit: {hits} hits, {occ} occluded"
    );
}

/// Every native path against the exact referee (`check::referee`, none of the kernels'
/// arithmetic): on every ray, each path's nearest hit is the exact answer, one of an exact
/// tie's triangles, or the exact answer of a ray within the kernel's stated rounding bound
/// (never wrong); its t is within 8 ulps of the exact t of its triangle on 99.9 % of the
/// hits; occlusion likewise. Rays from inside and outside a soup, coherent camera-like
/// packets included (the frustum walk).
#[test]
fn every_path_agrees_with_the_exact_referee() {
    use crate::check::exact::ulps;
    use crate::check::referee::{Referee, Verdict};
    let tris = soup(1500, 41);
    let acc = NativeIntersector::new(&tris, BuildQuality::default()).unwrap();
    let referee = Referee::new(&tris);
    let mut rays = random_rays(1500, 42);
    let eye = Vec3::new(2.0, 2.5, -6.0);
    for i in 0..1024 {
        let (x, y) = ((i % 32) as f32 / 32.0, (i / 32) as f32 / 32.0);
        rays.push(Ray::new(
            eye,
            Vec3::new(x - 0.3, y - 0.3, 1.0),
            0.0,
            f32::INFINITY,
        ));
    }
    let order: Vec<u32> = (0..rays.len() as u32).rev().collect();
    let mut answers = Vec::new();
    for (mode, coh) in [
        (TraceMode::Single, Coherence::Incoherent),
        (TraceMode::Packets, Coherence::Incoherent),
        (TraceMode::Packets, Coherence::Coherent),
    ] {
        let mut h = HitBatch::default();
        acc.intersect(&rays, &mut h, mode, coh);
        answers.push(h);
        let mut h = HitBatch::default();
        acc.intersect_ordered(&rays, &order, &mut h, mode, coh);
        answers.push(h);
    }
    let (mut right, mut hits) = (0, 0);
    let mut t_ulps = Vec::new();
    for i in 0..rays.len() {
        let r = rays.get(i);
        let want = referee.answer(&r);
        for h in &answers {
            let h = h.get(i);
            let v = referee.verdict(&r, h.prim, &want);
            assert_ne!(v, Verdict::Wrong, "ray {i}: {h:?}, exact {want:?}");
            right += (v == Verdict::Right) as usize;
            if h.is_hit() {
                hits += 1;
                t_ulps.push(ulps(h.t, referee.t_of(&r, h.prim as usize).unwrap()));
            }
        }
        let occ = acc.occluded1(&r);
        let v = referee.occlusion_verdict(&r, occ, &want);
        assert_ne!(
            v,
            Verdict::Wrong,
            "ray {i}: occlusion {occ}, exact {want:?}"
        );
    }
    t_ulps.sort_unstable();
    let p999 = t_ulps[t_ulps.len() * 999 / 1000];
    assert!(p999 <= 8, "t p99.9 {p999} ulps (max {:?})", t_ulps.last());
    assert!(
        right * 100 >= answers.len() * rays.len() * 99 && hits > 3000,
        "{right} right answers, {hits} hits"
    );
}

/// The f64 lanes of [`rows_f64`] are exactly the hit rows' vertices, lane for lane, on
/// rows from one block, from two, and from anywhere (the permute and the gather paths
/// where the CPU has them); [`widen`] keeps every lane of a packet's column.
#[test]
fn rows_f64_and_widen_read_the_exact_lanes() {
    let n = NativeIntersector::new(&soup(300, 17), BuildQuality::Medium).unwrap();
    let tris = &n.bvh.tris;
    let blocks = tris.blocks.len();
    assert!(
        blocks >= 3,
        "the soup needs blocks for the three-block case"
    );
    let mut r = SplitMix(5);
    let mut pick = |k: usize| (r.next_f32() * k as f32) as usize % k;
    for case in 0..150 {
        // Case 0: rows of one block, 1: of two, 2: of any (padding rows included).
        let spread = [1, 2, blocks][case % 3];
        let base: Vec<usize> = (0..spread).map(|_| pick(blocks)).collect();
        let rows: [i32; 8] = std::array::from_fn(|l| {
            if l == 3 || (case % 7 == 0 && l == 0) {
                -1
            } else {
                (8 * base[pick(spread)] + pick(8)) as i32
            }
        });
        let got = rows_f64(tris, &rows);
        for (l, &row) in rows.iter().enumerate().filter(|(_, &row)| row >= 0) {
            let want = tris.row(row as usize);
            for v in 0..3 {
                for a in 0..3 {
                    assert_eq!(
                        got[v][a].to_array()[l],
                        want[v][a] as f64,
                        "case {case} row {row} v{v} a{a}"
                    );
                }
            }
        }
    }
    let c = F32s::new(std::array::from_fn(|l| l as f32 * 1.5 - 3.25));
    for g in (0..LANES).step_by(8) {
        let w = widen(c, g).to_array();
        for l in 0..8 {
            assert_eq!(w[l], c.to_array()[g + l] as f64);
        }
    }
}

/// [`two_blocks`] names the blocks of the hit rows when there are one or two of them.
#[cfg(all(target_feature = "avx512f", target_feature = "avx512vl"))]
#[test]
fn two_blocks_names_the_blocks_of_the_hit_rows() {
    use super::super::f64_lanes::two_blocks;
    let m = -1;
    assert_eq!(two_blocks(&[m; 8]), None);
    assert_eq!(two_blocks(&[m, 17, m, 16, 23, m, m, 20]), Some((2, 2)));
    assert_eq!(two_blocks(&[m, 17, 3, 16, 0, m, 7, 20]), Some((2, 0)));
    assert_eq!(two_blocks(&[9, 17, 3, 16, 0, m, 7, 20]), None);
    assert_eq!(two_blocks(&[m, m, m, m, m, m, m, 800]), Some((100, 100)));
}

/// A chunk traced in place ([`NativeIntersector::intersect_range`], the driver's given-order
/// path) gets the hits, bit for bit, of the same rays copied out and traced as a batch:
/// chunks that start off a packet boundary and end short of one, on both paths and hints,
/// into an output that held stale hits.
#[test]
fn a_chunk_traced_in_place_has_the_hits_of_its_copy() {
    let tris = soup(3000, 17);
    let acc = NativeIntersector::new(&tris, BuildQuality::Medium).unwrap();
    let rays = random_rays(5000, 23);
    for (s, e) in [
        (0, 5000),
        (3, 1000),
        (977, 977 + LANES + 5),
        (4990, 5000),
        (100, 100),
    ] {
        for mode in [TraceMode::Single, TraceMode::Packets] {
            for coh in [Coherence::Coherent, Coherence::Incoherent] {
                let mut want = HitBatch::default();
                acc.intersect(&rays.range(s, e), &mut want, mode, coh);
                let mut got = HitBatch::default();
                got.reset(e - s);
                got.t.fill(1.5);
                got.prim.fill(7);
                acc.intersect_range(&rays, s..e, got.as_mut(), mode, coh);
                assert_eq!(got, want, "rays {s}..{e}, {mode:?}, {coh:?}");
            }
        }
    }
}
