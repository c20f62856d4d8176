//! Watertightness of the native tracer: rays aimed exactly at interior edges and vertices of
//! closed tessellated surfaces never pass through, at every tessellation level, with both
//! kernels, judged by the exact referee: every answer is the exact one, one of an exact
//! tie's triangles, or the exact answer of a ray within the kernel's rounding bound, never
//! a ray through a gap. (Agreement with Embree is a separate test: Embree's robust mode
//! leaks here.)

mod common;
use packtrace::accel::{
    build::bvh::BuildQuality, Coherence, HitBatch, Intersector, NativeIntersector, TraceMode,
};
use packtrace::rays;
use packtrace::scene::{load_toml, Limits};

fn scene_with(objects: &str) -> packtrace::scene::Scene {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        common::scenes_dir().join("teapot.bpt"),
        dir.path().join("teapot.bpt"),
    )
    .unwrap();
    let p = dir.path().join("s.toml");
    std::fs::write(
        &p,
        format!("[camera]\nposition = [0, 2, 9]\nlook_at = [0, 1, 0]\n\n{objects}"),
    )
    .unwrap();
    load_toml(&p, &Limits::default()).unwrap()
}

fn assert_no_leak(name: &str, scene: &packtrace::scene::Scene, n: usize) {
    let rays = rays::edges(scene, n, 42);
    assert!(
        rays.len() == n,
        "{name}: generator made {} of {n} rays",
        rays.len()
    );
    let tris = scene.triangles();
    let acc = NativeIntersector::new(&tris, BuildQuality::Medium).unwrap();
    let referee = packtrace::check::referee::Referee::new(&tris);
    let exact: Vec<_> = (0..rays.len())
        .map(|i| referee.answer(&rays.get(i)))
        .collect();
    assert!(
        exact.iter().all(|a| a.is_hit()),
        "{name}: every edge/vertex ray meets the closed surface exactly"
    );
    for mode in [TraceMode::Packets, TraceMode::Single] {
        let mut h = HitBatch::default();
        acc.intersect(&rays, &mut h, mode, Coherence::Incoherent);
        for (i, want) in exact.iter().enumerate() {
            let v = referee.verdict(&rays.get(i), h.prim[i], want);
            assert_ne!(
                v,
                packtrace::check::referee::Verdict::Wrong,
                "{name} {mode:?}: ray {i} {:?} answered {:?}, exact {want:?}",
                rays.get(i),
                h.get(i)
            );
        }
        // A ray that slips through hits the far side of the surface (t ≥ 1.01 on these
        // objects) or nothing. A ray grazing the fan at its target vertex hits it within
        // f32 conditioning of t, which at grazing incidence exceeds 1e-5: teapot steps 12,
        // a vertex target hit at t = 1.0000103 on the one fan triangle f32 finds inside.
        let leaks: Vec<usize> = (0..rays.len())
            .filter(|&i| h.t[i].is_nan() || h.t[i] > 1.0 + 1e-4)
            .collect();
        assert!(
            leaks.is_empty(),
            "{name} {mode:?}: {} of {} edge/vertex rays passed through, first {:?} -> {:?}",
            leaks.len(),
            rays.len(),
            rays.get(leaks[0]),
            h.get(leaks[0])
        );
    }
}

#[test]
fn teapot_never_leaks_at_any_tessellation_level() {
    for steps in [2, 5, 12, 40] {
        let s = scene_with(&format!("[[objects]]\ntype = \"bezier\"\nfile = \"teapot.bpt\"\nsteps = {steps}\nrotate = [-90, 0, 0]\n"));
        assert_no_leak(&format!("teapot steps {steps}"), &s, 30_000);
    }
    for flatness in [0.05, 0.002] {
        let s = scene_with(&format!(
            "[[objects]]\ntype = \"bezier\"\nfile = \"teapot.bpt\"\nflatness = {flatness}\n"
        ));
        assert_no_leak(&format!("teapot flatness {flatness}"), &s, 30_000);
    }
}

#[test]
fn spheres_never_leak() {
    for rings in [4, 16, 96] {
        let s = scene_with(&format!("[[objects]]\ntype = \"sphere\"\nradius = 1.5\nrings = {rings}\ncenter = [0.3, 1, -0.2]\n"));
        assert_no_leak(&format!("sphere rings {rings}"), &s, 30_000);
    }
}

#[test]
fn welded_obj_torus_never_leaks() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("t.obj"), common::torus_obj(64, 24)).unwrap();
    let m = packtrace::scene::load_obj(&dir.path().join("t.obj"), true).unwrap();
    let s = packtrace::scene::Scene::from_mesh(m, "torus");
    assert_no_leak("torus", &s, 30_000);
}
