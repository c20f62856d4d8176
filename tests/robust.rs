//! Robust geometry: scenes at scale 1e-4 and 1e4 and far from the origin render without
//! acne, holes or NaN (compared with the same scene at scale 1), and still agree with
//! Embree; degenerate patches and triangles render; SIGINT leaves no partial output.

mod common;
use packtrace::accel::{build::bvh::BuildQuality, NativeIntersector};
use packtrace::render::{render, RenderOptions};
use packtrace::scene::{parse_toml, Limits, Scene};

/// The recursive-style test scene scaled by `s` and moved by `off` (solid textures live in
/// object space, so their scale stays).
fn scene_text(s: f64, off: [f64; 3]) -> String {
    let p = |v: [f64; 3]| {
        format!(
            "[{}, {}, {}]",
            v[0] * s + off[0],
            v[1] * s + off[1],
            v[2] * s + off[2]
        )
    };
    format!(
        "[camera]\nposition = {}\nlook_at = {}\nfov = 40\n\n[image]\nwidth = 120\nheight = 90\nspp = 1\nmax_depth = 4\n\n\
         [[lights]]\nposition = {}\n\n\
         [materials.glass]\ndiffuse = 0.0\nspecular = 0.8\nshininess = 200\nreflection = 0.1\ntransmission = 0.85\nior = 1.5\n\n\
         [materials.mirror]\ndiffuse = 0.1\nreflection = 0.8\n\n\
         [materials.check]\ntexture = {{ kind = \"checker\", scale = 1.0, colors = [[0.9, 0.9, 0.9], [0.1, 0.2, 0.3]] }}\n\n\
         [[objects]]\ntype = \"plane\"\nsize = 40\nmaterial = \"check\"\nscale = {s}\ntranslate = {}\n\n\
         [[objects]]\ntype = \"bezier\"\nfile = \"teapot.bpt\"\nsteps = 10\nmaterial = \"mirror\"\nrotate = [-90, 20, 0]\nscale = {s}\ntranslate = {}\n\n\
         [[objects]]\ntype = \"sphere\"\ncenter = {}\nradius = {}\nrings = 24\nmaterial = \"glass\"\n",
        p([1.5, 4.2, 10.0]),
        p([0.0, 1.2, 0.0]),
        p([-5.0, 9.0, 6.0]),
        p([0.0, 0.0, 0.0]),
        p([-1.3, 0.0, -0.4]),
        p([2.3, 1.2, 1.6]),
        1.2 * s,
    )
}

fn load(s: f64, off: [f64; 3]) -> Scene {
    parse_toml(
        &scene_text(s, off),
        &common::scenes_dir().join("robust.toml"),
        &Limits::default(),
    )
    .unwrap()
}

fn image(scene: &Scene) -> Vec<glam::Vec3> {
    let acc = NativeIntersector::new(&scene.triangles(), BuildQuality::Medium).unwrap();
    let (film, st) = render(scene, &acc, &RenderOptions::from_scene(scene));
    assert_eq!(st.nonfinite, 0, "non-finite contributions");
    // The scene is seen: a good share of the pixels is not the background (the film's
    // guard keeps every pixel finite, so finiteness alone would prove nothing).
    let bg = scene.settings.background;
    let seen = film
        .pixels
        .iter()
        .filter(|p| (**p - bg).abs().max_element() > 1e-3)
        .count();
    assert!(
        seen * 10 > film.pixels.len(),
        "only {seen} pixels show the scene"
    );
    film.pixels
}

/// Fraction of pixels whose channels all lie within 3/255 of the reference.
fn close_fraction(a: &[glam::Vec3], b: &[glam::Vec3]) -> f64 {
    let s = |x: f32| packtrace::render::film::srgb8(x) as i32;
    let ok = a
        .iter()
        .zip(b)
        .filter(|(p, q)| (0..3).all(|c| (s(p[c]) - s(q[c])).abs() <= 3))
        .count();
    ok as f64 / a.len() as f64
}

#[test]
fn tiny_huge_and_far_scenes_render_like_the_unit_scene() {
    let reference = image(&load(1.0, [0.0; 3]));
    // At 1e6 the unit-size scene itself is quantised to 1/16 (f32), so the far cases are a
    // 100× larger copy of it: the same image if there is no acne and no hole.
    let reference_big = image(&load(100.0, [0.0; 3]));
    for (s, off, min) in [
        (1e-4, [0.0; 3], 0.99),
        (1e4, [0.0; 3], 0.99),
        (100.0, [1e6, 0.0, 0.0], 0.97),
        (100.0, [1e6, -1e6, 1e6], 0.97),
    ] {
        let img = image(&load(s, off));
        let reference = if s == 100.0 {
            &reference_big
        } else {
            &reference
        };
        let f = close_fraction(&img, reference);
        eprintln!(
            "scale {s:e} offset {off:?}: {:.2} % of pixels within 3/255 of the unit scene",
            f * 100.0
        );
        assert!(
            f >= min,
            "scale {s} offset {off:?}: only {:.2} % of pixels match (acne or holes)",
            f * 100.0
        );
    }
}

#[cfg(feature = "embree")]
#[test]
fn tiny_huge_and_far_scenes_agree_with_embree() {
    use packtrace::accel::backends::embree::{EmbreeIntersector, SceneFlags};
    use packtrace::accel::{Coherence, HitBatch, Intersector, TraceMode};
    use packtrace::check::agreement::{compare, Bounds};
    use packtrace::check::referee::Referee;
    use packtrace::{rays::make_rays, RayKind};
    // Far from the origin the ×100 scene, as in the render test: the unit scene is
    // quantised to 1/16 there, below the size of its own features.
    for (s, off) in [
        (1e-4, [0.0; 3]),
        (1e4, [0.0; 3]),
        (100.0, [1e6, 0.0, 0.0]),
        (100.0, [1e6, -1e6, 1e6]),
    ] {
        let scene = load(s, off);
        let tris = scene.triangles();
        let n = NativeIntersector::new(&tris, BuildQuality::Medium).unwrap();
        let e = EmbreeIntersector::new(&tris, SceneFlags::Robust).unwrap();
        let referee = Referee::new(&tris);
        for kind in [
            RayKind::Primary,
            RayKind::Shadow,
            RayKind::Reflection,
            RayKind::Refraction,
            RayKind::Random,
            RayKind::Edges,
        ] {
            let rays = make_rays(&scene, kind, 20_000, 3, (200, 150), 1).unwrap();
            let (mut hn, mut he) = (HitBatch::default(), HitBatch::default());
            n.intersect(&rays, &mut hn, TraceMode::Packets, Coherence::Incoherent);
            e.intersect(&rays, &mut he, TraceMode::Packets, Coherence::Incoherent);
            let a = compare(&rays, &referee, &hn, &he, false);
            let f = a.failures(&Bounds::default(), false);
            assert!(
                f.is_empty(),
                "scale {s} offset {off:?} {kind:?}: {f:?} {:?}",
                a.first
            );
        }
    }
}

/// At scale 1e-4 and 1e4 every edge/vertex ray hits at its target. Far from the origin a
/// point of an edge is not representable (ulp 0.0625 at 1e6) and its rounding may move the
/// target a little off the surface, so there vertex rays must hit at their target and edge
/// rays must hit something.
#[test]
fn far_scenes_are_still_watertight() {
    use packtrace::accel::{Coherence, HitBatch, Intersector, TraceMode};
    for (s, off) in [(1e-4, [0.0; 3]), (1e4, [0.0; 3]), (1.0, [1e6, 0.0, 0.0])] {
        let scene = load(s, off);
        let acc = NativeIntersector::new(&scene.triangles(), BuildQuality::Medium).unwrap();
        let far = off[0] != 0.0;
        for vertices_only in [true, false] {
            let rays = packtrace::rays::edge_rays(&scene, 20_000, 5, vertices_only);
            assert!(rays.len() > 10_000);
            let mut h = HitBatch::default();
            acc.intersect(&rays, &mut h, TraceMode::Packets, Coherence::Incoherent);
            let leaks = if far && !vertices_only {
                h.prim.iter().filter(|p| **p < 0).count()
            } else {
                h.t.iter()
                    .filter(|t| t.is_nan() || **t > 1.0 + 1e-5)
                    .count()
            };
            assert_eq!(leaks, 0, "scale {s} offset {off:?} vertices_only {vertices_only}: {leaks} rays passed through");
        }
    }
}

#[test]
fn degenerate_patches_and_triangles_render_without_nan() {
    let text = "[camera]\nposition = [0, 1, 6]\nlook_at = [0, 0, 0]\n[image]\nwidth = 40\nheight = 30\n\n\
        [[objects]]\ntype = \"bezier\"\npatches = [[[1,1,1],[1,1,1],[1,1,1],[1,1,1],[1,1,1],[1,1,1],[1,1,1],[1,1,1],[1,1,1],[1,1,1],[1,1,1],[1,1,1],[1,1,1],[1,1,1],[1,1,1],[1,1,1]],\n\
        [[0,0,0],[0,0,0],[0,0,0],[0,0,0],[0,0,1],[1,0,1],[1,0,0],[0,1,0],[0,0,2],[2,0,2],[2,0,0],[0,2,0],[0,0,3],[3,0,3],[3,0,0],[0,3,0]]]\nsteps = 6\n\n\
        [[objects]]\ntype = \"quad\"\npoints = [[0,0,0],[1,0,0],[2,0,0],[3,0,0]]\n";
    let scene = parse_toml(
        text,
        &common::scenes_dir().join("degenerate.toml"),
        &Limits::default(),
    )
    .unwrap();
    assert!(scene
        .mesh
        .normals
        .iter()
        .all(|n| n.is_finite() && (n.length() - 1.0).abs() < 1e-3));
    let img = image(&scene);
    assert!(img.iter().any(|p| p.length() > 0.0));
}

#[test]
fn sigint_mid_render_leaves_the_old_output_and_no_temporary() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r.png");
    std::fs::write(&out, b"old image").unwrap();
    let scene = common::scenes_dir().join("recursive.toml");
    let child = common::bin()
        .args([
            "render",
            scene.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--width",
            "3000",
            "--height",
            "2000",
            "--spp",
            "16",
            "-q",
        ])
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(700));
    let _ = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status();
    let st = child.wait_with_output().unwrap().status;
    assert_eq!(st.code(), Some(130), "interrupted render exits 130");
    assert_eq!(
        std::fs::read(&out).unwrap(),
        b"old image",
        "the old file is untouched"
    );
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, vec!["r.png".to_string()], "no temporary left");
}

#[test]
fn renders_are_bit_identical_run_after_run_and_across_threads() {
    let scene = packtrace::scene::load(
        &common::scenes_dir().join("recursive.toml"),
        &Limits::default(),
    )
    .unwrap();
    let acc = NativeIntersector::new(&scene.triangles(), BuildQuality::Medium).unwrap();
    let mut o = RenderOptions::from_scene(&scene);
    o.width = 100;
    o.height = 75;
    let mut imgs = Vec::new();
    for t in [1, 2, 2, 1] {
        o.threads = t;
        imgs.push(render(&scene, &acc, &o).0.pixels);
    }
    for i in 1..imgs.len() {
        assert!(
            imgs[0]
                .iter()
                .zip(&imgs[i])
                .all(|(a, b)| a.to_array().map(f32::to_bits) == b.to_array().map(f32::to_bits)),
            "run {i} differs"
        );
    }
}

#[test]
fn output_into_a_non_folder_is_a_runtime_error_naming_the_path() {
    let o = common::run(&[
        "render",
        common::scenes_dir().join("teapot.toml").to_str().unwrap(),
        "-o",
        "/etc/passwd/x.png",
        "--width",
        "8",
        "--height",
        "8",
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("/etc/passwd"));
}
