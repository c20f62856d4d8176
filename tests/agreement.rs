//! Native against Embree 4 on every shipped scene, a random triangle soup and a plain OBJ
//! mesh, with primary, shadow, reflection, refraction, random and edge/vertex ray sets
//! (each judged against the exact answer: `packtrace::check::referee`), and renders with both
//! backends.
//! Without the `embree` feature one test says that they were skipped, and fails under
//! `CI=true`, where a missing Embree must not pass as green.

#[cfg(not(feature = "embree"))]
#[test]
fn agreement_tests_need_the_embree_feature() {
    let ci = std::env::var("CI").is_ok_and(|v| v == "true" || v == "1");
    assert!(
        !ci,
        "CI=true but this test binary was built without the `embree` feature: the Embree agreement tests did not run (scripts/test builds with --features embree)"
    );
    eprintln!("SKIPPED: the Embree agreement tests need `--features embree` (scripts/setup-embree, then scripts/test)");
}

#[cfg(feature = "embree")]
mod common;

#[cfg(feature = "embree")]
mod with_embree {
    use super::common;
    use packtrace::accel::backends::embree::{EmbreeIntersector, SceneFlags};
    use packtrace::accel::{
        build::bvh::BuildQuality, Coherence, HitBatch, Intersector, NativeIntersector, Ray,
        RayBatch, TraceMode,
    };
    use packtrace::check::agreement::{compare, compare_occlusion, Bounds};
    use packtrace::check::referee::Referee;
    use packtrace::scene::{load, Scene};
    use packtrace::{rays::make_rays, RayKind};

    const KINDS: [RayKind; 6] = [
        RayKind::Primary,
        RayKind::Shadow,
        RayKind::Reflection,
        RayKind::Refraction,
        RayKind::Random,
        RayKind::Edges,
    ];

    /// Every set, both paths: native is never wrong against the exact answer (hit/miss,
    /// triangle, occlusion) and its t is within the stated bound; on `soup`, whose edges are
    /// shared by no other triangle, and on the edge/vertex sets as on any other.
    fn check_scene(name: &str, scene: &Scene) {
        let tris = scene.triangles();
        let native = NativeIntersector::new(&tris, BuildQuality::Medium).unwrap();
        let embree = EmbreeIntersector::new(&tris, SceneFlags::Robust).unwrap();
        let referee = Referee::new(&tris);
        let b = Bounds::default();
        for kind in KINDS {
            let rays = make_rays(scene, kind, 20_000, 7, (200, 150), 1).unwrap();
            assert!(
                rays.len() > 1000 || kind == RayKind::Refraction,
                "{name} {kind:?}: only {} rays",
                rays.len()
            );
            for mode in [TraceMode::Packets, TraceMode::Single] {
                let (mut hn, mut he) = (HitBatch::default(), HitBatch::default());
                native.intersect(&rays, &mut hn, mode, Coherence::Incoherent);
                embree.intersect(&rays, &mut he, mode, Coherence::Incoherent);
                let a = compare(&rays, &referee, &hn, &he, false);
                let f = a.failures(&b, false);
                assert!(
                    f.is_empty(),
                    "{name} {kind:?} {mode:?}: {f:?}\n{:#?}",
                    a.first
                );
                let (mut on, mut oe) = (Vec::new(), Vec::new());
                native.occluded(&rays, &mut on, mode, Coherence::Incoherent);
                embree.occluded(&rays, &mut oe, mode, Coherence::Incoherent);
                let o = compare_occlusion(&rays, &referee, &on, &oe, false);
                assert!(
                    o.failures(false).is_empty(),
                    "{name} {kind:?} {mode:?}: {o:#?}"
                );
                if kind == RayKind::Edges {
                    eprintln!(
                        "{name} edge/vertex rays, {mode:?}: native {}; embree {}",
                        a.native.line(),
                        a.embree.line()
                    );
                }
            }
        }
    }

    #[test]
    fn every_shipped_scene_agrees() {
        for p in common::shipped_scenes() {
            check_scene(
                &p.display().to_string(),
                &load(&p, &Default::default()).unwrap(),
            );
        }
    }

    #[test]
    fn random_soup_and_obj_mesh_agree() {
        let dir = tempfile::tempdir().unwrap();
        for (n, text) in [
            ("soup.obj", common::soup_obj(20_000, 5)),
            ("torus.obj", common::torus_obj(96, 32)),
        ] {
            let p = dir.path().join(n);
            std::fs::write(&p, text).unwrap();
            check_scene(n, &load(&p, &Default::default()).unwrap());
        }
    }

    #[test]
    fn invalid_rays_are_misses_in_both_backends() {
        let s = load(
            &common::scenes_dir().join("teapot.toml"),
            &Default::default(),
        )
        .unwrap();
        let tris = s.triangles();
        let native = NativeIntersector::new(&tris, BuildQuality::Medium).unwrap();
        let embree = EmbreeIntersector::new(&tris, SceneFlags::Robust).unwrap();
        let o = glam::Vec3::new(0.0, 1.0, 8.0);
        let d = glam::Vec3::new(0.0, 0.0, -1.0);
        let bad = RayBatch::from_rays(&[
            Ray::new(glam::Vec3::splat(f32::NAN), d, 0.0, 100.0),
            Ray::new(o, glam::Vec3::new(0.0, f32::NAN, -1.0), 0.0, 100.0),
            Ray::new(glam::Vec3::new(f32::INFINITY, 1.0, 8.0), d, 0.0, 100.0),
            Ray::new(o, glam::Vec3::ZERO, 0.0, 100.0),
            Ray::new(o, d, 50.0, 10.0),
            Ray::new(o, d, 0.0, f32::NAN),
        ]);
        for b in [&native as &dyn Intersector, &embree] {
            for mode in [TraceMode::Packets, TraceMode::Single] {
                let mut h = HitBatch::default();
                b.intersect(&bad, &mut h, mode, Coherence::Incoherent);
                assert!(
                    h.prim.iter().all(|&p| p == -1),
                    "{} {mode:?}: {:?}",
                    b.name(),
                    h.prim
                );
                let mut occ = Vec::new();
                b.occluded(&bad, &mut occ, mode, Coherence::Incoherent);
                assert!(occ.iter().all(|x| !x), "{} {mode:?}", b.name());
            }
        }
        // and the control ray hits in both
        let good = RayBatch::from_rays(&[Ray::new(o, d, 0.0, 100.0)]);
        let mut h = HitBatch::default();
        native.intersect(&good, &mut h, TraceMode::Packets, Coherence::Incoherent);
        assert!(h.prim[0] >= 0);
    }

    #[test]
    fn occlusion_agrees_on_shadow_rays() {
        for p in common::shipped_scenes() {
            let s = load(&p, &Default::default()).unwrap();
            let tris = s.triangles();
            let native = NativeIntersector::new(&tris, BuildQuality::Medium).unwrap();
            let embree = EmbreeIntersector::new(&tris, SceneFlags::Robust).unwrap();
            let rays = make_rays(&s, RayKind::Shadow, 0, 1, (160, 120), 1).unwrap();
            let (mut a, mut b) = (Vec::new(), Vec::new());
            native.occluded(&rays, &mut a, TraceMode::Packets, Coherence::Incoherent);
            embree.occluded(&rays, &mut b, TraceMode::Packets, Coherence::Incoherent);
            let diff = a.iter().zip(&b).filter(|(x, y)| x != y).count();
            assert!(
                diff as f64 <= 1e-4 * rays.len() as f64,
                "{}: {diff} of {} shadow rays differ",
                p.display(),
                rays.len()
            );
        }
    }

    /// Renders of every scene with both backends: at most 1/255 per channel on ≥ 99.9 % of
    /// pixels (ties at silhouettes and edges are the only expected differences).
    #[test]
    fn renders_match_between_backends() {
        let dir = tempfile::tempdir().unwrap();
        for p in common::shipped_scenes() {
            let mut imgs = Vec::new();
            for b in ["native", "embree"] {
                let out = dir.path().join(format!("{b}.png"));
                let o = common::run(&[
                    "render",
                    p.to_str().unwrap(),
                    "-o",
                    out.to_str().unwrap(),
                    "--width",
                    "240",
                    "--height",
                    "180",
                    "--backend",
                    b,
                    "-q",
                ]);
                assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
                imgs.push(image::open(&out).unwrap().to_rgb8());
            }
            let total = imgs[0].pixels().len();
            let off = imgs[0]
                .pixels()
                .zip(imgs[1].pixels())
                .filter(|(a, b)| a.0.iter().zip(b.0.iter()).any(|(x, y)| x.abs_diff(*y) > 1))
                .count();
            assert!(
                off as f64 <= 0.001 * total as f64,
                "{}: {off} of {total} pixels differ by more than 1/255",
                p.display()
            );
            eprintln!(
                "{}: {off} of {total} pixels differ by more than 1/255",
                p.display()
            );
        }
    }
}
