//! Tests of the wavefront renderer: queues, sort keys, orders and whole renders.
use super::*;
use crate::accel::RayBatch;
use crate::render::sort::*;

#[test]
fn sort_groups_octants_and_is_a_permutation() {
    let mut r = crate::math::rng::SplitMix(8);
    let mut b = RayBatch::default();
    for _ in 0..500 {
        let d = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5;
        b.push(Ray::new(
            Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()),
            d,
            0.0,
            1.0,
        ));
    }
    let p = sort_order(&b);
    let keys: Vec<u32> = {
        let lo = Vec3::ZERO;
        p.iter()
            .map(|&i| {
                let r = b.get(i as usize);
                sort_key(r.org, r.dir, lo, Vec3::ONE) >> 9
            })
            .collect()
    };
    assert!(keys.windows(2).all(|w| w[0] <= w[1]), "sorted by octant");
    let mut seen = p.clone();
    seen.sort();
    assert_eq!(seen, (0..500).collect::<Vec<u32>>());
    let oct = |i: u32| {
        let d = b.get(i as usize).dir;
        (d.x < 0.0) as u8 | ((d.y < 0.0) as u8) << 1 | ((d.z < 0.0) as u8) << 2
    };
    let changes = p.windows(2).filter(|w| oct(w[0]) != oct(w[1])).count();
    assert!(
        changes <= 7,
        "octants must be contiguous, {changes} changes"
    );
}

/// A queue in runs of one key (rays of neighbouring pixels) is traced as given; the same
/// rays shuffled are sorted, and the order is a permutation grouping the octants.
#[test]
fn coherent_queues_keep_their_order_and_others_are_sorted() {
    let mut r = crate::math::rng::SplitMix(3);
    let mut b = RayBatch::default();
    for c in 0..64 {
        // 64 patches of 40 rays: origins within one cell, one octant per patch.
        let o = Vec3::new((c % 4) as f32, (c / 4 % 4) as f32, (c / 16) as f32) * 2.0;
        let d = Vec3::new(1.0 - 2.0 * (c % 2) as f32, 0.5, -0.5);
        for _ in 0..40 {
            let j = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 0.1;
            b.push(Ray::new(o + j, d + j, 0.0, 1.0));
        }
    }
    assert!(queue_order(&b).is_none(), "runs of 40 rays are coherent");
    let mut shuffled: Vec<u32> = (0..b.len() as u32).collect();
    for i in (1..shuffled.len()).rev() {
        shuffled.swap(i, (r.next_u64() % (i as u64 + 1)) as usize);
    }
    let s = b.permuted(&shuffled);
    let order = queue_order(&s).expect("shuffled rays are sorted");
    // Sorted means: the octants come in one run each, in key order, and within one octant
    // the rays keep their queue order (the sort is stable). Checked from the directions
    // themselves, not through the sort's own keys.
    let octant = |i: u32| {
        let r = s.get(i as usize);
        (r.dir.x < 0.0) as u32 | ((r.dir.y < 0.0) as u32) << 1 | ((r.dir.z < 0.0) as u32) << 2
    };
    let octs: Vec<u32> = order.iter().map(|&i| octant(i)).collect();
    assert!(
        octs.windows(2).all(|w| w[0] <= w[1]),
        "octants ascend along the order"
    );
    assert!(
        octs.iter().any(|&o| o != octs[0]),
        "both octants are present"
    );
    let mut seen = order.clone();
    seen.sort();
    assert_eq!(seen, (0..s.len() as u32).collect::<Vec<_>>());
}

/// Rays with awkward coordinates: NaN, ±∞, -0, values on cell boundaries, and a
/// count that leaves a partial SIMD block.
fn awkward_rays(n: usize) -> RayBatch {
    let mut r = crate::math::rng::SplitMix(21);
    let special = [
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        -0.0,
        0.0,
        1.0,
        0.5,
        0.125,
    ];
    let mut b = RayBatch::default();
    for i in 0..n {
        let mut c = || {
            if i % 7 == 0 {
                special[(r.next_f32() * 8.0) as usize % 8]
            } else {
                r.next_f32() * 2.0 - 0.5
            }
        };
        let o = Vec3::new(c(), c(), c());
        let d = Vec3::new(c(), c(), c()) - 0.25;
        b.push(Ray::new(o, d, 0.0, 1.0));
    }
    b
}

#[test]
fn simd_keys_and_bounds_equal_the_scalar_definition() {
    for n in [0, 1, LANES - 1, LANES, 3 * LANES + 5, 1000] {
        let b = awkward_rays(n);
        let (lo, hi) = origin_bounds(&b);
        let mut slo = Vec3::INFINITY;
        let mut shi = Vec3::NEG_INFINITY;
        for i in 0..n {
            for (a, x) in [b.ox[i], b.oy[i], b.oz[i]].into_iter().enumerate() {
                if x.is_finite() {
                    slo[a] = slo[a].min(x);
                    shi[a] = shi[a].max(x);
                }
            }
        }
        assert_eq!((lo, hi), (slo, shi), "bounds of {n} rays");
        let inv = Vec3::ONE / (hi - lo).max(Vec3::splat(1e-30));
        let mut keys = vec![0u16; n];
        origin_keys(&b, lo, inv, &mut keys);
        for (i, &k) in keys.iter().enumerate() {
            let r = b.get(i);
            assert_eq!(
                k as u32,
                sort_key(r.org, r.dir, lo, inv),
                "ray {i} of {n}: {r:?}"
            );
        }
        // The order is a stable sort by the full key.
        let p = sort_order(&b);
        assert_eq!(p.len(), n);
        for w in p.windows(2) {
            let (a, c) = (keys[w[0] as usize], keys[w[1] as usize]);
            assert!(a < c || (a == c && w[0] < w[1]), "{w:?}: keys {a} {c}");
        }
    }
}

/// Shadow rays to two lights, queued interleaved: each light's rays are traced as one
/// batch, and only the unblocked ones (light 1, behind the ray origins; light 0 is behind
/// a triangle) light their pixels.
#[test]
fn shadow_queue_traces_light_by_light_and_lights_the_unblocked() {
    let tri = [[
        Vec3::new(-4.0, -4.0, 1.0),
        Vec3::new(4.0, -4.0, 1.0),
        Vec3::new(0.0, 4.0, 1.0),
    ]];
    let accel = crate::accel::NativeIntersector::new(&tri, Default::default()).unwrap();
    let mut q = ShadowQueue::default();
    // One block of three hits (pixels 0, 1, 2); both lights lit at each.
    let o = |j: usize| Vec3::new(j as f32 * 0.1, 0.0, 0.0);
    let origin = Vec3s::new(
        F32s::new(std::array::from_fn(|j| o(j).x)),
        F32s::splat(0.0),
        F32s::splat(0.0),
    );
    let lights =
        [Vec3::new(0.0, 0.0, 2.0), Vec3::new(0.0, 0.0, -2.0)].map(|position| crate::scene::Light {
            position,
            color: Vec3::ONE,
        });
    let terms: Vec<LightLanes> = (0..2)
        .map(|l| LightLanes {
            radiance: Vec3s::splat(Vec3::splat(l as f32 + 1.0)),
            queued: 0b111,
            nonfinite: 0,
        })
        .collect();
    let pixel = std::array::from_fn(|j| j as u32);
    q.push_block(origin, &lights, &terms, &pixel);
    for (l, light) in lights.iter().enumerate() {
        for j in 0..3 {
            let r = q.lights[l].rays.get(j);
            assert_eq!((r.org, r.dir), (o(j), light.position - o(j)));
            assert_eq!((r.tnear, r.tfar), (0.0, 1.0 - 1e-4));
        }
    }
    assert_eq!(q.len(), 6);
    assert_eq!((q.lights[0].pixel.len(), q.lights[1].pixel.len()), (3, 3));
    assert_eq!(q.seq[..3], [(0, 0), (1, 0), (0, 1)]);
    let mut acc = vec![Vec3::ZERO; 3];
    let _ = trace_shadows(&accel, &mut q, TraceMode::Packets, &mut acc);
    assert_eq!((q.lights[0].rays.len(), q.lights[1].rays.len()), (3, 3));
    assert_eq!(
        acc,
        vec![Vec3::splat(2.0); 3],
        "light 0 blocked, light 1 lights each pixel"
    );
    q.clear();
    assert_eq!(q.len(), 0);
}

/// A worker's queues carry nothing from one tile into the next: a tile rendered with the
/// queues another tile (more rays, other lights' queues filled) left behind is bit for bit
/// the tile rendered with fresh ones.
#[test]
fn reused_queues_render_a_tile_as_fresh_ones_do() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/recursive.toml");
    let scene = crate::scene::load(&path, &Default::default()).unwrap();
    let accel =
        crate::accel::NativeIntersector::new(&scene.triangles(), Default::default()).unwrap();
    let mut o = RenderOptions::from_scene(&scene);
    (o.width, o.height, o.max_depth) = (96, 72, 5);
    let cam = PinholeCamera::new(&scene.camera, o.width, o.height);
    let small = Tile {
        x0: 40,
        y0: 30,
        w: 9,
        h: 7,
    };
    let big = Tile {
        x0: 0,
        y0: 0,
        w: 96,
        h: 72,
    };
    let mut fresh_w = TileQueues::default();
    let st = render_tile(&scene, &cam, &accel, &small, &o, &mut fresh_w);
    let fresh = fresh_w.acc;
    let mut w = TileQueues::default();
    let big_st = render_tile(&scene, &cam, &accel, &big, &o, &mut w);
    assert!(big_st.total() > st.total() && st.secondary > 0 && st.shadow > 0);
    assert!(0.0 < st.trace_seconds && st.trace_seconds < st.tile_seconds);
    let st2 = render_tile(&scene, &cam, &accel, &small, &o, &mut w);
    let again = w.acc.clone();
    assert_eq!(again.len(), (small.w * small.h) as usize);
    let bits = |px: &[Vec3]| -> Vec<[u32; 3]> {
        px.iter().map(|p| p.to_array().map(f32::to_bits)).collect()
    };
    assert_eq!(bits(&fresh), bits(&again));
    assert_eq!(
        (st.primary, st.shadow, st.secondary),
        (st2.primary, st2.shadow, st2.secondary)
    );
}

/// Blocks queued one after another keep the hit-by-hit, light-by-light order of `seq`,
/// with each ray's index in its light's queue, whatever lanes each light takes.
#[test]
fn shadow_blocks_keep_the_hit_by_hit_order() {
    let mut q = ShadowQueue::default();
    let lights = [Vec3::Y, Vec3::X, Vec3::Z].map(|position| crate::scene::Light {
        position,
        color: Vec3::ONE,
    });
    let pixel = std::array::from_fn(|j| 100 + j as u32);
    let block = |masks: [u32; 3]| -> Vec<LightLanes> {
        masks
            .iter()
            .map(|&m| LightLanes {
                radiance: Vec3s::splat(Vec3::ONE),
                queued: m,
                nonfinite: 0,
            })
            .collect()
    };
    let zero = Vec3s::splat(Vec3::ZERO);
    q.push_block(zero, &lights, &block([0b101, 0b110, 0]), &pixel);
    q.push_block(zero, &lights, &block([0b010, 0b011, 0b001]), &pixel);
    // The reference: hit by hit, light by light, counting each light's rays.
    let mut want = Vec::new();
    let mut count = [0u32; 3];
    for masks in [[0b101, 0b110, 0], [0b010, 0b011, 0b001]] {
        for j in 0..LANES {
            for (l, m) in masks.iter().enumerate() {
                if m >> j & 1 == 1 {
                    want.push((l as u32, count[l]));
                    count[l] += 1;
                }
            }
        }
    }
    assert_eq!(q.seq, want);
    assert_eq!(q.lights[0].pixel, [100, 102, 101]);
    assert_eq!(q.lights[1].pixel, [101, 102, 100, 101]);
    assert_eq!(q.lights[2].pixel, [100]);
    assert_eq!(q.lights[1].rays.len(), 4);
}
