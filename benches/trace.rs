//! Criterion benchmarks: BVH build and traversal per ray kind, native paths and (with the
//! `embree` feature) Embree on the very same rays. Scenes: the teapot at about 8 k, 130 k and
//! 1 M triangles, and a 1 M-triangle random soup. `packtrace bench` measures the same kernels
//! without criterion and prints the target ratios.
//!
//! `cargo bench --features embree` (all), or e.g. `cargo bench --features embree -- teapot-8k`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use packtrace::accel::build::bvh::{BuildQuality, Bvh};
use packtrace::accel::{Coherence, HitBatch, Intersector, NativeIntersector, RayBatch, TraceMode};
use packtrace::cli::{make_rays, RayKind};
use packtrace::render::wavefront::{queue_order, sort_order};
use packtrace::scene::{load, Limits, Scene};
use std::path::Path;
use std::time::Duration;

/// The allocator of the packtrace binary, so that the benches measure what it runs.
#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn teapot(steps: u32) -> Scene {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/teapot.toml");
    load(
        &p,
        &Limits {
            steps_override: Some(steps),
            ..Limits::default()
        },
    )
    .expect("teapot scene")
}

fn soup(n: usize) -> Scene {
    let mut r = packtrace::math::rng::SplitMix(5);
    let mut m = packtrace::geometry::TriMesh::default();
    for i in 0..n as u32 {
        let c = glam::Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 100.0;
        for _ in 0..3 {
            m.positions
                .push(c + (glam::Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5) * 1.5);
            m.normals.push(glam::Vec3::Z);
        }
        m.tris.push([3 * i, 3 * i + 1, 3 * i + 2]);
    }
    Scene::from_mesh(m, "soup")
}

fn scenes() -> Vec<(&'static str, Scene)> {
    vec![
        ("teapot-8k", teapot(11)),
        ("teapot-130k", teapot(45)),
        ("teapot-1m", teapot(125)),
        ("soup-1m", soup(1_000_000)),
    ]
}

fn kinds(s: &Scene) -> Vec<(&'static str, RayBatch, bool, Coherence)> {
    let size = (1920, 1080);
    let mk = |k, g| make_rays(s, k, 1_000_000, 1, size, g).expect("rays");
    let mut gen24 = RayBatch::default();
    for g in 2..=4 {
        let r = mk(RayKind::Reflection, g);
        for i in 0..r.len() {
            gen24.push(r.get(i));
        }
    }
    vec![
        (
            "primary",
            mk(RayKind::Primary, 1),
            false,
            Coherence::Coherent,
        ),
        (
            "shadow",
            mk(RayKind::Shadow, 1),
            true,
            Coherence::Incoherent,
        ),
        (
            "reflection-g1",
            mk(RayKind::Reflection, 1),
            false,
            Coherence::Incoherent,
        ),
        (
            "refraction-g1",
            mk(RayKind::Refraction, 1),
            false,
            Coherence::Incoherent,
        ),
        ("reflection-g2-4", gen24, false, Coherence::Incoherent),
        (
            "random",
            mk(RayKind::Random, 1),
            false,
            Coherence::Incoherent,
        ),
    ]
}

/// Queue size of the sorted paths: the renderer's and `packtrace bench`'s.
const QUEUE: usize = 1 << 16;

/// Traces every queue as given.
fn run(acc: &dyn Intersector, qs: &[RayBatch], occ: bool, mode: TraceMode, coh: Coherence) {
    for q in qs {
        if occ {
            acc.occluded(q, &mut Vec::new(), mode, coh);
        } else {
            acc.intersect(q, &mut HitBatch::default(), mode, coh);
        }
    }
}

/// The native sorted wavefront: each queue in its wavefront order (sorted unless coherent
/// already), then traced in that order.
fn wavefront(acc: &NativeIntersector, qs: &[RayBatch], occ: bool, coh: Coherence) {
    let mode = TraceMode::Packets;
    for q in qs {
        match (queue_order(q), occ) {
            (Some(o), true) => acc.occluded_ordered(q, &o, &mut Vec::new(), mode, coh),
            (Some(o), false) => acc.intersect_ordered(q, &o, &mut HitBatch::default(), mode, coh),
            (None, true) => acc.occluded(q, &mut Vec::new(), mode, coh),
            (None, false) => acc.intersect(q, &mut HitBatch::default(), mode, coh),
        }
    }
}

fn benches(c: &mut Criterion) {
    for (name, scene) in scenes() {
        let tris = scene.triangles();
        let mut g = c.benchmark_group(format!("{name}/build"));
        g.sample_size(10).measurement_time(Duration::from_secs(5));
        g.bench_function("native", |b| {
            b.iter(|| Bvh::build(&tris, BuildQuality::default()).unwrap())
        });
        #[cfg(feature = "embree")]
        {
            use packtrace::accel::backends::embree::{EmbreeIntersector, SceneFlags};
            g.bench_function("embree-robust", |b| {
                b.iter(|| EmbreeIntersector::new(&tris, SceneFlags::Robust).unwrap())
            });
            g.bench_function("embree-default", |b| {
                b.iter(|| EmbreeIntersector::new(&tris, SceneFlags::Default).unwrap())
            });
        }
        g.finish();

        let native = NativeIntersector::new(&tris, BuildQuality::default()).unwrap();
        #[cfg(feature = "embree")]
        let embree: Vec<(&str, packtrace::accel::backends::embree::EmbreeIntersector)> = {
            use packtrace::accel::backends::embree::{EmbreeIntersector, SceneFlags};
            vec![
                (
                    "robust",
                    EmbreeIntersector::new(&tris, SceneFlags::Robust).unwrap(),
                ),
                (
                    "default",
                    EmbreeIntersector::new(&tris, SceneFlags::Default).unwrap(),
                ),
            ]
        };
        for (kind, rays, occ, coh) in kinds(&scene) {
            let queues: Vec<RayBatch> = (0..rays.len())
                .step_by(QUEUE)
                .map(|s| rays.range(s, (s + QUEUE).min(rays.len())))
                .collect();
            let sorted: Vec<RayBatch> = queues.iter().map(|q| q.permuted(&sort_order(q))).collect();
            let mut g = c.benchmark_group(format!("{name}/{kind}"));
            g.sample_size(10)
                .measurement_time(Duration::from_secs(3))
                .throughput(Throughput::Elements(rays.len() as u64));
            g.bench_function("native-single", |b| {
                b.iter(|| run(&native, &queues, occ, TraceMode::Single, coh))
            });
            g.bench_function("native-packets", |b| {
                b.iter(|| run(&native, &queues, occ, TraceMode::Packets, coh))
            });
            g.bench_function("native-wavefront(sort included)", |b| {
                b.iter(|| wavefront(&native, &queues, occ, coh))
            });
            g.bench_function("sort-only", |b| {
                b.iter(|| queues.iter().map(|q| sort_order(q).len()).sum::<usize>())
            });
            #[cfg(feature = "embree")]
            for (flags, e) in &embree {
                for (order, set) in [("given", &queues), ("sorted", &sorted)] {
                    g.bench_function(
                        BenchmarkId::new(format!("embree-{flags}-rtcIntersect1"), order),
                        |b| b.iter(|| run(e, set, occ, TraceMode::Single, coh)),
                    );
                    g.bench_function(
                        BenchmarkId::new(format!("embree-{flags}-rtcIntersect16"), order),
                        |b| b.iter(|| run(e, set, occ, TraceMode::Packets, coh)),
                    );
                }
            }
            let _ = &sorted;
            g.finish();
        }
    }
}

criterion_group!(all, benches);
criterion_main!(all);
