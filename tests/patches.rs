//! Bézier patches on the seed's own object: normals at the poles of the teapot (the lid
//! knob's top, where four patches each collapse an edge to one point).

mod common;
use glam::Vec3;
use packtrace::scene::{load, Limits};

/// `scenes/teapot.toml` at `steps`, refined or not.
fn teapot(steps: u32, refine: bool) -> packtrace::scene::Scene {
    load(
        &common::scenes_dir().join("teapot.toml"),
        &Limits {
            steps_override: Some(steps),
            refine_all: refine,
            ..Limits::default()
        },
    )
    .unwrap()
}

/// (largest angle between the normals of the vertices at the knob's top pole, largest
/// angle between a pole vertex's normal and a neighbouring vertex's), degrees.
fn pole_normals(steps: u32) -> (f32, f32) {
    let s = teapot(steps, false);
    let m = &s.mesh;
    let top = m
        .positions
        .iter()
        .copied()
        .fold(Vec3::splat(f32::NEG_INFINITY), |a, b| {
            if b.y > a.y {
                b
            } else {
                a
            }
        });
    let at: Vec<usize> = (0..m.positions.len())
        .filter(|&i| m.positions[i] == top)
        .collect();
    assert!(
        at.len() >= 4,
        "four patches meet at the knob's top: {} vertices",
        at.len()
    );
    let angle = |a: Vec3, b: Vec3| a.dot(b).clamp(-1.0, 1.0).acos().to_degrees();
    let mut spread = 0.0f32;
    for &i in &at {
        for &j in &at {
            spread = spread.max(angle(m.normals[i], m.normals[j]));
        }
    }
    let mut neighbour = 0.0f32;
    for t in &m.tris {
        for &p in t.iter().filter(|&&p| at.contains(&(p as usize))) {
            for &q in t.iter().filter(|&&q| !at.contains(&(q as usize))) {
                neighbour = neighbour.max(angle(m.normals[p as usize], m.normals[q as usize]));
            }
        }
    }
    (spread, neighbour)
}

/// Every patch meeting at the pole gives its vertices one normal there (the knob's axis),
/// and the fan of triangles around the pole shades smoothly: the neighbours' normals lean
/// away from it by about the surface's turn over one grid step. The normals at the pole
/// once pointed sideways and opposite (spread 180°: a pinwheel of light and dark wedges),
/// from a derivative across the collapsed edge that was a rounding residual, not zero.
#[test]
fn the_knob_pole_has_one_upright_normal_and_smooth_neighbours() {
    for (steps, max_neighbour) in [(6, 20.0), (12, 8.0), (64, 1.5)] {
        let (spread, neighbour) = pole_normals(steps);
        assert!(
            spread < 0.1,
            "steps {steps}: normals at the pole spread {spread}°"
        );
        assert!(
            neighbour < max_neighbour,
            "steps {steps}: a neighbour leans {neighbour}°"
        );
    }
}

/// The triangles of the objects of `scene` whose name is `name` (the teapot alone).
fn object_tris(s: &packtrace::scene::Scene, name: &str) -> Vec<[Vec3; 3]> {
    let obj = s.objects.iter().position(|o| o.name == name).unwrap() as u32;
    (0..s.mesh.tris.len())
        .filter(|&t| s.tri_object[t] == obj)
        .map(|t| s.mesh.triangle(t))
        .collect()
}

/// Camera rays at `res × res` from `eye` towards `at` (fov 40°), traced against `tris`:
/// (hits, hits on a front face, i.e. one wound towards the ray).
fn front_faces(tris: &[[Vec3; 3]], eye: Vec3, at: Vec3, res: u32) -> (u32, u32) {
    use packtrace::accel::backends::native::NativeIntersector;
    use packtrace::accel::build::bvh::BuildQuality;
    use packtrace::accel::Intersector;
    use packtrace::render::camera::PinholeCamera;
    let accel = NativeIntersector::new(tris, BuildQuality::Fast).unwrap();
    let up = if (eye - at).normalize().y.abs() > 0.9 {
        Vec3::Z
    } else {
        Vec3::Y
    };
    let cam = PinholeCamera::new(
        &packtrace::scene::Camera {
            position: eye,
            look_at: at,
            up,
            fov: 40.0,
        },
        res,
        res,
    );
    let (mut hits, mut front) = (0, 0);
    for y in 0..res {
        for x in 0..res {
            let r = cam.ray(x as f32 + 0.5, y as f32 + 0.5);
            let h = accel.intersect1(&r);
            if h.is_hit() {
                let [a, b, c] = tris[h.prim as usize];
                hits += 1;
                front += ((b - a).cross(c - a).dot(r.dir) < 0.0) as u32;
            }
        }
    }
    (hits, front)
}

/// Views all around an object: above, below, and the four sides, at `dist` from its centre.
fn views(tris: &[[Vec3; 3]]) -> (Vec3, Vec<(&'static str, Vec3)>) {
    let (lo, hi) = tris
        .iter()
        .flatten()
        .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(a, b), p| {
            (a.min(*p), b.max(*p))
        });
    let c = (lo + hi) * 0.5;
    let d = (hi - lo).length() * 1.6;
    let v = |n: &'static str, dir: Vec3| (n, c + dir.normalize() * d);
    (
        c,
        vec![
            v("above", Vec3::new(0.05, 1.0, 0.1)),
            v("below", Vec3::new(0.05, -1.0, 0.1)),
            v("+x", Vec3::new(1.0, 0.3, 0.1)),
            v("-x", Vec3::new(-1.0, 0.3, -0.1)),
            v("+z", Vec3::new(0.1, 0.3, 1.0)),
            v("-z", Vec3::new(-0.1, 0.3, -1.0)),
        ],
    )
}

/// The teapot's patches come wound inward; after loading, camera rays from all around the
/// teapot alone hit front faces on ≥ 98.5 % of hits overall and ≥ 93 % in every view (the
/// rest is the inside, seen through the gap at the lid). Once it was 1.1 % overall.
#[test]
fn the_teapot_is_wound_outward_from_every_side() {
    for steps in [6, 12] {
        let s = teapot(steps, false);
        let tris = object_tris(&s, "teapot");
        let (c, views) = views(&tris);
        let (mut all, mut all_front) = (0, 0);
        for (name, eye) in views {
            let (h, f) = front_faces(&tris, eye, c, 96);
            assert!(h > 1000, "{name}: {h} hits");
            let share = f as f64 / h as f64;
            eprintln!("steps {steps} {name}: {:.2} % front faces", 100.0 * share);
            assert!(
                share >= 0.93,
                "steps {steps}, view {name}: {:.2} % front",
                100.0 * share
            );
            all += h;
            all_front += f;
        }
        let share = all_front as f64 / all as f64;
        assert!(
            share >= 0.985,
            "steps {steps}: {:.2} % front overall",
            100.0 * share
        );
    }
}

/// Whether every edge of `tris` (vertices welded by exact position) is used by exactly
/// two triangles: a closed surface.
fn closed(tris: &[[Vec3; 3]]) -> bool {
    let key = |p: Vec3| p.to_array().map(f32::to_bits);
    let mut uses = std::collections::HashMap::new();
    for t in tris {
        for k in 0..3 {
            let (a, b) = (key(t[k]), key(t[(k + 1) % 3]));
            *uses.entry(if a < b { (a, b) } else { (b, a) }).or_insert(0) += 1;
        }
    }
    uses.values().all(|&n| n == 2)
}

/// Every closed object of the shipped scenes (the spheres) is wound outward: from all
/// around, ≥ 99 % of its hits are front faces in every view. Open ones (the teapot, in
/// every scene that has it) reach ≥ 98.5 % over all views. One-sided planes and quads are
/// exempt.
#[test]
fn objects_of_the_shipped_scenes_face_outward() {
    let (mut closed_checked, mut open_checked) = (0, 0);
    for path in common::shipped_scenes() {
        let s = load(&path, &Limits::default()).unwrap();
        for o in &s.objects {
            let tris = object_tris(&s, &o.name);
            // Planes and quads are flat: every vertex on one plane.
            let n = (tris[0][1] - tris[0][0]).cross(tris[0][2] - tris[0][0]);
            let flat = tris
                .iter()
                .flatten()
                .all(|p| (*p - tris[0][0]).dot(n).abs() <= 1e-4 * n.length());
            if flat {
                continue;
            }
            let is_closed = closed(&tris);
            let (c, views) = views(&tris);
            let (mut all, mut all_front) = (0, 0);
            for (name, eye) in views {
                let (h, f) = front_faces(&tris, eye, c, 64);
                let share = f as f64 / h.max(1) as f64;
                assert!(
                    !is_closed || share >= 0.99,
                    "{}: closed object {}, view {name}: {:.2} % front",
                    path.display(),
                    o.name,
                    100.0 * share
                );
                (all, all_front) = (all + h, all_front + f);
            }
            let share = all_front as f64 / all as f64;
            assert!(
                share >= 0.985,
                "{}: object {}: {:.2} % front over all views",
                path.display(),
                o.name,
                100.0 * share
            );
            if is_closed {
                closed_checked += 1;
            } else {
                open_checked += 1;
            }
        }
    }
    assert!(
        closed_checked >= 2 && open_checked >= 3,
        "{closed_checked} closed and {open_checked} open objects checked"
    );
}

mod refine {
    use super::*;
    use packtrace::accel::backends::native::NativeIntersector;
    use packtrace::accel::build::bvh::BuildQuality;
    use packtrace::accel::{Coherence, HitBatch, Intersector, RayBatch, TraceMode};
    use packtrace::render::camera::PinholeCamera;
    use packtrace::scene::Scene;

    fn trace(s: &Scene, rays: &RayBatch) -> HitBatch {
        let a = NativeIntersector::new(&s.triangles(), BuildQuality::Fast).unwrap();
        let mut h = HitBatch::default();
        a.intersect(rays, &mut h, TraceMode::Packets, Coherence::Coherent);
        h
    }

    /// (close-up of the lid and knob, whole teapot): 160 × 120 camera rays each.
    fn views() -> [(&'static str, RayBatch); 2] {
        let view = |eye: Vec3, at: Vec3, fov: f32| {
            let cam = PinholeCamera::new(
                &packtrace::scene::Camera {
                    position: eye,
                    look_at: at,
                    up: Vec3::Y,
                    fov,
                },
                160,
                120,
            );
            let mut rays = RayBatch::default();
            for y in 0..120 {
                for x in 0..160 {
                    rays.push(cam.ray(x as f32 + 0.5, y as f32 + 0.5));
                }
            }
            rays
        };
        [
            (
                "lid close-up",
                view(Vec3::new(0.0, 4.2, 1.6), Vec3::new(0.0, 2.9, 0.0), 30.0),
            ),
            (
                "whole teapot",
                view(Vec3::new(0.0, 4.6, 11.0), Vec3::new(0.0, 1.1, 0.0), 34.0),
            ),
        ]
    }

    /// p99 of |Δt|/t between `hits` and `reference` over rays that hit the teapot in both.
    fn p99(s: &Scene, hits: &[f32], prims: &[i32], fine: &Scene, reference: &HitBatch) -> f32 {
        let on_teapot = |sc: &Scene, p: i32| {
            p >= 0 && sc.objects[sc.tri_object[p as usize] as usize].name == "teapot"
        };
        let mut e: Vec<f32> = (0..hits.len())
            .filter(|&i| on_teapot(s, prims[i]) && on_teapot(fine, reference.prim[i]))
            .map(|i| ((hits[i] - reference.t[i]) / reference.t[i]).abs())
            .collect();
        assert!(e.len() > 3000, "{} rays hit the teapot in both", e.len());
        e.sort_by(f32::total_cmp);
        e[e.len() * 99 / 100]
    }

    /// The contract of `refine`: steps 12 refined agrees with steps 256 unrefined to
    /// p99 |Δt|/t ≤ 1e-4 on camera rays that hit both, on a close-up of the lid and knob
    /// and on the whole teapot, where unrefined steps 12 is off by more than 1e-3. At
    /// steps 4 refinement cannot help (coarse triangles send rays to the wrong sheet of
    /// the surface, or past the silhouette): p99 stays above 1e-3 (README, "Refinement").
    #[test]
    fn refined_steps_12_agree_with_steps_256() {
        let fine = teapot(256, false);
        for (name, rays) in views() {
            let reference = trace(&fine, &rays);
            for steps in [12, 4] {
                let s = teapot(steps, true);
                let mut h = trace(&s, &rays);
                let raw = h.t.clone();
                let n = s.refine_hits(&rays, &mut h);
                let (refined, unrefined) = (
                    p99(&s, &h.t, &h.prim, &fine, &reference),
                    p99(&s, &raw, &h.prim, &fine, &reference),
                );
                eprintln!(
                    "{name}, steps {steps}: p99 |Δt|/t {refined:.2e} refined ({n} hits), {unrefined:.2e} unrefined"
                );
                if steps == 12 {
                    assert!(refined <= 1e-4, "{name}: p99 {refined:.2e}");
                    assert!(unrefined > 1e-3, "{name}: the test must discriminate");
                } else {
                    assert!(refined > 1e-3, "{name}: steps 4 refined p99 {refined:.2e}");
                }
            }
        }
    }

    /// Refined hits lie on the surface: the point on the ray at the refined t is Q(u, v) of
    /// the hit's patch, and the exact normal is unit and on the triangle's side or across.
    #[test]
    fn refined_hits_lie_on_their_patch() {
        let s = teapot(8, true);
        let [_, (_, rays)] = views();
        let h = trace(&s, &rays);
        let mut checked = 0;
        for i in 0..rays.len() {
            let (r, hit) = (rays.get(i), h.get(i));
            if let Some(e) = s.refine_hit(&r, &hit) {
                let k = s.tri_patch[hit.prim as usize] as usize;
                let q = s.patches[k].eval(e.u, e.v);
                let on_ray = r.org + r.dir * e.t;
                assert!(
                    (q - on_ray).length() < 1e-4 * (1.0 + q.length()),
                    "{q} {on_ray}"
                );
                assert!((e.n.length() - 1.0).abs() < 1e-4);
                checked += 1;
            }
        }
        assert!(checked > 3000, "{checked} refined");
    }

    /// Refinement is opt-in: without it no hit moves, and patch data is kept only for
    /// what uses it (analytic normals of patches, or refinement).
    #[test]
    fn refinement_is_opt_in() {
        let s = teapot(12, false);
        assert!(s.objects.iter().all(|o| !o.refine));
        let [_, (_, rays)] = views();
        let h = trace(&s, &rays);
        assert!((0..rays.len()).all(|i| s.refine_hit(&rays.get(i), &h.get(i)).is_none()));
        let r = teapot(12, true);
        assert_eq!(r.patches.len(), 32);
        assert_eq!(r.tri_patch.len(), r.mesh.tris.len());
        assert_eq!(r.mesh.uv.len(), r.mesh.positions.len());
        let text = std::fs::read_to_string(common::scenes_dir().join("teapot.toml")).unwrap();
        let averaged = packtrace::scene::parse_toml(
            &text.replace("steps = 12", "steps = 12\nnormals = \"averaged\""),
            &common::scenes_dir().join("teapot.toml"),
            &Limits::default(),
        )
        .unwrap();
        assert!(averaged.patches.is_empty() && averaged.tri_patch.is_empty());
        assert!(averaged.mesh.uv.is_empty());
    }
}

/// The knob close-up of the issue that found the pinwheel: at steps 12 the default
/// (analytic) normals match a steps-128 reference with averaged normals at least as
/// closely as averaged normals do. Share of pixels off by more than 0.1 (of 255 · 0.1 in
/// sRGB 8-bit) at 240 × 180, 4 spp: analytic 0.33 %, averaged 0.44 %; the pinwheel once
/// made it 17 %.
#[test]
fn the_knob_close_up_at_steps_12_matches_the_fine_reference() {
    use packtrace::accel::backends::native::NativeIntersector;
    use packtrace::accel::build::bvh::BuildQuality;
    use packtrace::render::wavefront::{render, RenderOptions};
    let text = std::fs::read_to_string(common::scenes_dir().join("teapot.toml")).unwrap();
    let image = |steps: u32, normals: &str| {
        let t = text.replace(
            "steps = 12",
            &format!("steps = {steps}\nnormals = \"{normals}\""),
        );
        let mut s = packtrace::scene::parse_toml(
            &t,
            &common::scenes_dir().join("teapot.toml"),
            &Limits::default(),
        )
        .unwrap();
        s.camera.position = Vec3::new(0.0, 4.3, 1.9);
        s.camera.look_at = Vec3::new(0.0, 3.0, 0.0);
        s.camera.fov = 22.0;
        let a = NativeIntersector::new(&s.triangles(), BuildQuality::Fast).unwrap();
        let mut o = RenderOptions::from_scene(&s);
        (o.width, o.height, o.spp) = (240, 180, 4);
        render(&s, &a, &o).0.to_srgb8()
    };
    let reference = image(128, "averaged");
    let off = |img: &[u8]| {
        let n = img
            .chunks(3)
            .zip(reference.chunks(3))
            .filter(|(a, b)| a.iter().zip(*b).any(|(x, y)| x.abs_diff(*y) > 25))
            .count();
        n as f64 / (img.len() / 3) as f64
    };
    let (analytic, averaged) = (off(&image(12, "analytic")), off(&image(12, "averaged")));
    eprintln!(
        "knob close-up, steps 12: {:.2} % analytic, {:.2} % averaged",
        100.0 * analytic,
        100.0 * averaged
    );
    assert!(analytic <= averaged, "{analytic} > {averaged}");
    assert!(analytic < 0.01, "{analytic}");
}
