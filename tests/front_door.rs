//! The library's front door as a Rust user drives it: `Scene::load` → `Scene::tracer` →
//! `trace` / `occluded` / `render`. Its answers are the `trace` command's bit for bit, the
//! same for any thread count, order and path choice, and the two backends agree.

mod common;
use common::*;
use packtrace::accel::HitBatch;
use packtrace::{Backend, Limits, Order, Paths, RayKind, Scene, TraceOptions};

fn teapot() -> Scene {
    let limits = Limits {
        steps_override: Some(16),
        ..Limits::default()
    };
    Scene::load(&scenes_dir().join("teapot.toml"), &limits).expect("the shipped teapot loads")
}

fn rays(scene: &Scene, kind: RayKind) -> packtrace::accel::RayBatch {
    packtrace::rays::make_rays(scene, kind, 20_000, 3, (160, 120), 1).expect("ray set")
}

fn same(a: &HitBatch, b: &HitBatch) -> bool {
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    bits(&a.t) == bits(&b.t) && bits(&a.u) == bits(&b.u) && a.prim == b.prim
}

#[test]
fn hits_do_not_depend_on_threads_order_or_path_choice() {
    let scene = teapot();
    let tracer = scene.tracer(Backend::Native).unwrap();
    for kind in [RayKind::Primary, RayKind::Reflection, RayKind::RandomHit] {
        let r = rays(&scene, kind);
        let base = tracer.trace(
            &r,
            &TraceOptions {
                threads: 1,
                ..Default::default()
            },
        );
        assert_eq!(base.len(), r.len());
        assert!(base.prim.iter().any(|&p| p >= 0), "{kind:?}: no hit at all");
        for (threads, order, paths) in [
            (2, Order::Given, Paths::Auto),
            (1, Order::Sorted, Paths::Auto),
            (2, Order::Sorted, Paths::Packets),
            (1, Order::Given, Paths::Single),
        ] {
            let o = TraceOptions {
                threads,
                order,
                paths,
            };
            let h = tracer.trace(&r, &o);
            assert!(same(&base, &h), "{kind:?}: {o:?} changed the hits");
        }
        let occ = tracer.occluded(&r, &TraceOptions::default());
        let hit: Vec<bool> = base.prim.iter().map(|&p| p >= 0).collect();
        assert_eq!(
            occ, hit,
            "{kind:?}: occluded on [tnear, inf) is 'has a nearest hit'"
        );
    }
}

#[test]
fn trace_into_reuses_the_callers_columns_and_reports_the_paths() {
    let scene = teapot();
    let tracer = scene.tracer(Backend::Native).unwrap();
    let r = rays(&scene, RayKind::Primary);
    let mut hits = HitBatch::default();
    let single = TraceOptions {
        paths: Paths::Single,
        ..Default::default()
    };
    let report = tracer.trace_into(&r, &single, &mut hits);
    assert_eq!(report.single_rays(), r.len());
    let packets = TraceOptions {
        paths: Paths::Packets,
        ..Default::default()
    };
    let report = tracer.trace_into(&r, &packets, &mut hits);
    assert_eq!(report.single_rays(), 0);
    assert_eq!(hits.len(), r.len());
    let stats = tracer.count(&r, &report, false).expect("native counts");
    assert!(stats.nodes_per_ray > 0.0 && stats.rays == r.len());
}

#[test]
fn the_front_door_gives_the_trace_commands_hits() {
    let dir = tempfile::tempdir().unwrap();
    let scene = teapot();
    let r = rays(&scene, RayKind::Reflection);
    let (rp, hp) = (dir.path().join("r.npy"), dir.path().join("h.npy"));
    let mut bytes = Vec::new();
    packtrace::io::npy::write_rays_to(&mut bytes, &r).unwrap();
    std::fs::write(&rp, bytes).unwrap();
    let o = run(&[
        "trace",
        scenes_dir().join("teapot.toml").to_str().unwrap(),
        "--steps",
        "16",
        "--rays",
        rp.to_str().unwrap(),
        "-o",
        hp.to_str().unwrap(),
        "-q",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let read = packtrace::read_rays(&rp).unwrap();
    let h = scene
        .tracer(Backend::Native)
        .unwrap()
        .trace(&read, &TraceOptions::default());
    let mut ours = Vec::new();
    packtrace::io::npy::write_hits_to(&mut ours, &h).unwrap();
    assert_eq!(std::fs::read(&hp).unwrap(), ours, "HITS.npy bytes differ");
}

#[test]
fn errors_name_the_file_and_say_what_kind_they_are() {
    let e = Scene::load("no/such/scene.toml".as_ref(), &Limits::default()).unwrap_err();
    assert!(
        e.is_input() && e.to_string().contains("no/such/scene.toml"),
        "{e}"
    );
    let e = packtrace::read_rays("no/such/rays.npy".as_ref()).unwrap_err();
    assert!(
        e.is_input() && e.to_string().contains("no/such/rays.npy"),
        "{e}"
    );
}

#[cfg(feature = "embree")]
#[test]
fn both_backends_agree_through_the_front_door() {
    let scene = teapot();
    let (n, e) = (
        scene.tracer(Backend::Native).unwrap(),
        scene.tracer(Backend::Embree).unwrap(),
    );
    assert_eq!((n.name(), e.name()), ("native", "embree"));
    let r = rays(&scene, RayKind::Primary);
    let (a, b) = (
        n.trace(&r, &TraceOptions::default()),
        e.trace(&r, &TraceOptions::default()),
    );
    let agree = a
        .prim
        .iter()
        .zip(&b.prim)
        .filter(|(x, y)| (**x >= 0) == (**y >= 0))
        .count();
    assert!(
        agree as f64 >= 0.9999 * r.len() as f64,
        "hit/miss agreement {agree} of {}",
        r.len()
    );
}
