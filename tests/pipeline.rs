//! The whole pipeline on generated scenes: OBJ text → parse → scene → BVH build → trace
//! (packets and single rays, nearest and occlusion) → render (shade, shadows, bounces).
//! Scenes are drawn from the hard cases: empty, one degenerate triangle, coincident
//! triangles, thousands of copies of one triangle, huge and tiny coordinates, far from the
//! origin, mixed with ordinary triangles. Every case must finish (bounded time: each is a few
//! thousand triangles at most, rendered at 12 × 9), give finite pixels, agree between the
//! packet and single-ray paths, and report only prims that exist.
//!
//! 256 cases per run from a fixed seed in the normal suite; a long run is
//! `PROPTEST_SEED=random PROPTEST_CASES=10000 cargo test --release --test pipeline`.

mod common;
use glam::Vec3;
use packtrace::accel::build::bvh::BuildQuality;
use packtrace::accel::{
    Coherence, HitBatch, Intersector, NativeIntersector, Ray, RayBatch, TraceMode,
};
use packtrace::geometry::mesh::parse_obj;
use packtrace::render::{render, RenderOptions};
use packtrace::scene::Scene;
use proptest::prelude::*;

fn seed() -> proptest::test_runner::RngSeed {
    common::seed(0x7069_7065)
}

/// One piece of a generated scene, in units of `scale` around `offset`.
#[derive(Clone, Debug)]
enum Piece {
    /// A random triangle.
    Tri([[f32; 3]; 3]),
    /// `n` copies of one triangle.
    Copies([[f32; 3]; 3], usize),
    /// A triangle with all three corners on one line (zero area).
    Collinear([f32; 3], [f32; 3]),
    /// One point three times.
    Point([f32; 3]),
}

fn v3() -> impl Strategy<Value = [f32; 3]> {
    proptest::array::uniform3(-1.0f32..1.0)
}

fn piece() -> impl Strategy<Value = Piece> {
    prop_oneof![
        4 => proptest::array::uniform3(v3()).prop_map(Piece::Tri),
        1 => (proptest::array::uniform3(v3()), 1usize..3000).prop_map(|(t, n)| Piece::Copies(t, n)),
        1 => (v3(), v3()).prop_map(|(a, d)| Piece::Collinear(a, d)),
        1 => v3().prop_map(Piece::Point),
    ]
}

/// The scene as OBJ text (what a user would feed `trace` or `render`), and its triangle
/// count.
fn obj_text(pieces: &[Piece], scale: f32, offset: f32) -> (String, usize) {
    use std::fmt::Write;
    let (mut s, mut v, mut f) = (String::from("# generated\n"), 0usize, 0usize);
    let mut tri = |s: &mut String, t: [[f32; 3]; 3]| {
        for p in t {
            let q = p.map(|c| c * scale + offset);
            writeln!(s, "v {} {} {}", q[0], q[1], q[2]).unwrap();
        }
        writeln!(s, "f {} {} {}", v + 1, v + 2, v + 3).unwrap();
        v += 3;
        f += 1;
    };
    for p in pieces {
        match *p {
            Piece::Tri(t) => tri(&mut s, t),
            Piece::Copies(t, n) => (0..n).for_each(|_| tri(&mut s, t)),
            Piece::Collinear(a, d) => {
                let at = |k: f32| [a[0] + d[0] * k, a[1] + d[1] * k, a[2] + d[2] * k];
                tri(&mut s, [at(0.0), at(0.5), at(2.0)])
            }
            Piece::Point(a) => tri(&mut s, [a, a, a]),
        }
    }
    (s, f)
}

/// Rays through the scene's bounds from outside, and from inside.
fn rays_for(scene: &Scene, n: usize) -> RayBatch {
    let (lo, hi) = scene.bounds();
    let (c, r) = if lo.is_finite() && hi.is_finite() {
        ((lo + hi) * 0.5, ((hi - lo).length() * 0.75).max(1e-30))
    } else {
        (Vec3::ZERO, 1.0)
    };
    let mut g = packtrace::math::rng::SplitMix(7);
    let mut u = || 2.0 * g.next_f32() - 1.0;
    let mut b = RayBatch::default();
    for i in 0..n {
        let o = c + Vec3::new(u(), u(), u()).normalize_or_zero()
            * r
            * if i % 2 == 0 { 2.0 } else { 0.1 };
        let target = c + Vec3::new(u(), u(), u()) * r * 0.5;
        b.push(Ray::new(o, target - o, 0.0, f32::INFINITY));
    }
    b
}

proptest! {
    #![proptest_config(ProptestConfig { cases: common::cases(), rng_seed: seed(), .. ProptestConfig::default() })]

    #[test]
    fn generated_scenes_go_through_the_whole_pipeline(
        pieces in proptest::collection::vec(piece(), 0..12),
        scale in prop_oneof![Just(1.0f32), Just(1e-6), Just(1e6), Just(1e-30), Just(1e30)],
        offset in prop_oneof![Just(0.0f32), Just(1e6), Just(-3e7)],
    ) {
        let (text, faces) = obj_text(&pieces, scale, offset);
        let mesh = parse_obj(&text).expect("generated OBJ parses");
        let scene = Scene::from_mesh(mesh, "generated");
        prop_assert_eq!(scene.mesh.tris.len(), faces);
        let tris = scene.triangles();
        let native = NativeIntersector::new(&tris, BuildQuality::default()).expect("build");
        let rays = rays_for(&scene, 200);
        let (mut hp, mut hs) = (HitBatch::default(), HitBatch::default());
        native.intersect(&rays, &mut hp, TraceMode::Packets, Coherence::Incoherent);
        native.intersect(&rays, &mut hs, TraceMode::Single, Coherence::Incoherent);
        let (mut op, mut os) = (Vec::new(), Vec::new());
        native.occluded(&rays, &mut op, TraceMode::Packets, Coherence::Incoherent);
        native.occluded(&rays, &mut os, TraceMode::Single, Coherence::Incoherent);
        for i in 0..rays.len() {
            let (p, s) = (hp.get(i), hs.get(i));
            prop_assert!(p.prim < faces as i32 && s.prim < faces as i32);
            prop_assert_eq!(p.is_hit(), s.is_hit(), "ray {}: packets {:?} single {:?}", i, p, s);
            if p.is_hit() {
                // Equal t; the prim may differ only on a tie (coincident copies).
                prop_assert_eq!(p.t, s.t, "ray {}", i);
                prop_assert!(p.t >= 0.0 && p.t.is_finite());
            } else {
                prop_assert_eq!((p.t, p.u, p.v), (f32::INFINITY, 0.0, 0.0));
            }
            prop_assert_eq!(op[i], os[i], "ray {}: occlusion", i);
            prop_assert!(!p.is_hit() || op[i], "ray {}: a hit ray is occluded", i);
        }
        let mut o = RenderOptions::from_scene(&scene);
        (o.width, o.height, o.spp, o.max_depth) = (12, 9, 1, 3);
        let (film, _) = render(&scene, &native, &o);
        prop_assert_eq!(film.pixels.len(), 108);
        prop_assert!(film.pixels.iter().all(|p| p.is_finite()));
    }
}
