//! Criterion benchmarks: BVH build and traversal per ray kind, native paths and (with the
//! `embree` feature) Embree on the very same rays, through the harness of `packtrace bench`
//! (`packtrace::bench`: the same ray sets and the same timed jobs). Scenes: the teapot at
//! about 8 k, 130 k and 1 M triangles, and a 1 M-triangle random soup.
//!
//! `cargo bench --features embree` (all), or e.g. `cargo bench --features embree -- teapot-8k`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use packtrace::accel::build::bvh::BuildQuality;
use packtrace::accel::{Intersector, NativeIntersector};
use packtrace::bench::{jobs, ray_set, Config};
use packtrace::render::sort::sort_order;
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

/// The harness's sets (`packtrace bench`'s, at its default sizes): every kind but edges.
fn config() -> Config {
    Config {
        native: true,
        embree: cfg!(feature = "embree"),
        threads: vec![1],
        kinds: packtrace::bench::KINDS.to_vec(),
        size: (1920, 1080),
        random: 1_000_000,
        warmup: 0,
        reps: 1,
        files: Vec::new(),
        embree_isa: None,
    }
}

fn benches(c: &mut Criterion) {
    let cfg = config();
    for (name, scene) in scenes() {
        let tris = scene.triangles();
        let mut g = c.benchmark_group(format!("{name}/build"));
        g.sample_size(10).measurement_time(Duration::from_secs(5));
        g.bench_function("native", |b| {
            b.iter(|| NativeIntersector::new(&tris, BuildQuality::default()).unwrap())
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
        #[allow(unused_mut)]
        let mut embree: Vec<(&'static str, &'static str, Box<dyn Intersector>)> = Vec::new();
        #[cfg(feature = "embree")]
        {
            use packtrace::accel::backends::embree::{EmbreeAt, EmbreeIntersector, SceneFlags};
            for (n, f) in [
                ("robust", SceneFlags::Robust),
                ("default", SceneFlags::Default),
            ] {
                let e = EmbreeIntersector::new(&tris, f).unwrap();
                embree.extend(EmbreeAt::each_width(e).map(|(path, acc)| (n, path, acc)));
            }
        }
        for &kind in &cfg.kinds {
            let rays = ray_set(&scene, kind, &cfg).expect("rays");
            if rays.is_empty() {
                continue;
            }
            let given = jobs::queues(&rays);
            let sorted = jobs::queues(&rays.permuted(&sort_order(&rays)));
            let occ = kind.occlusion();
            let mut g = c.benchmark_group(format!("{name}/{}", kind.name()));
            g.sample_size(10)
                .measurement_time(Duration::from_secs(3))
                .throughput(Throughput::Elements(rays.len() as u64));
            let mut all = jobs::native_jobs(&native, &given, &sorted, occ, 1);
            all.extend(jobs::embree_jobs(&embree, &given, &sorted, occ, 1));
            for job in &all {
                let s = job.spec;
                let id = if s.backend == "native" {
                    BenchmarkId::new("native", format!("{}-{}", s.path.name(), s.order))
                } else {
                    BenchmarkId::new(
                        format!("embree-{}-{}", s.flags, s.query),
                        format!("{}-{}", s.path_name, s.order),
                    )
                };
                g.bench_function(id, |b| b.iter(|| job.run(None)));
            }
            g.finish();
        }
    }
}

criterion_group!(all, benches);
criterion_main!(all);
