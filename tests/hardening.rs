//! Round-2 hardening, on the real binary: empty scenes, numeric flags and size limits.
//! Every case ends in exit 0 with a complete output or exit 2 with the reason, never a
//! panic, an abort or unbounded memory (each run is capped at 4 GB of address space).

mod common;
use common::*;
use std::path::Path;
use std::process::Output;

/// Runs the binary under `ulimit -v 4000000` (about 4 GB): an unbounded allocation aborts
/// instead of eating the machine, and the test sees the abort.
fn run_capped(args: &[&str]) -> Output {
    std::process::Command::new("sh")
        .arg("-c")
        .arg("ulimit -v 4000000 && exec \"$@\"")
        .arg("sh")
        .arg(env!("CARGO_BIN_EXE_packtrace"))
        .args(args)
        .output()
        .expect("run packtrace under sh")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Inputs with no triangle to trace: an OBJ with no faces, an OBJ whose faces are all
/// degenerate, a scene with a camera and no objects, and a `.bpt` read as a mesh.
fn empty_inputs(dir: &Path) -> Vec<std::path::PathBuf> {
    let e = dir.join("empty.obj");
    std::fs::write(&e, "# nothing\n").unwrap();
    let d = dir.join("degenerate.obj");
    std::fs::write(&d, "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 1 2\n").unwrap();
    let c = dir.join("camera_only.toml");
    std::fs::write(
        &c,
        "[camera]\nposition = [0.0, 0.0, 5.0]\nlook_at = [0.0, 0.0, 0.0]\n",
    )
    .unwrap();
    std::fs::copy(scenes_dir().join("teapot.bpt"), dir.join("teapot.bpt")).unwrap();
    let b = dir.join("bpt_as_mesh.toml");
    std::fs::write(
        &b,
        "[camera]\nposition = [0.0, 0.0, 5.0]\nlook_at = [0.0, 0.0, 0.0]\n\n[[objects]]\ntype = \"mesh\"\nfile = \"teapot.bpt\"\n",
    )
    .unwrap();
    vec![e, d, c, b]
}

#[test]
fn empty_scenes_trace_render_check_and_bench_as_misses() {
    let dir = tempfile::tempdir().unwrap();
    let rays = dir.path().join("r.npy");
    let o = run(&[
        "rays",
        "random",
        s(&scenes_dir().join("teapot.toml")),
        "-n",
        "2000",
        "-o",
        s(&rays),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for input in empty_inputs(dir.path()) {
        let name = input.display().to_string();
        let hits = dir.path().join("h.npy");
        for extra in [&[][..], &["--single"][..], &["--order", "sorted"][..]] {
            let mut args = vec!["trace", s(&input), "--rays", s(&rays), "-o", s(&hits)];
            args.extend_from_slice(extra);
            let o = run_capped(&args);
            // A .bpt read as OBJ is refused with its line, or read as no faces: both fine.
            if o.status.code() == Some(2) && name.contains("bpt_as_mesh") {
                assert!(stderr(&o).contains("teapot.bpt"), "{}", stderr(&o));
                continue;
            }
            assert!(o.status.success(), "{name} {extra:?}: {}", stderr(&o));
            let h = packtrace::io::npy::read_hits(&std::fs::read(&hits).unwrap()).unwrap();
            assert_eq!(h.len(), 2000);
            assert!(h.prim.iter().all(|&p| p == -1), "{name}: every ray misses");
            assert!(h.t.iter().all(|&t| t == f32::INFINITY));
        }
        let png = dir.path().join("x.png");
        let o = run_capped(&[
            "render",
            s(&input),
            "-o",
            s(&png),
            "--width",
            "16",
            "--height",
            "12",
        ]);
        if o.status.code() == Some(2) && name.contains("bpt_as_mesh") {
            continue;
        }
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        let img = image::open(&png).unwrap().to_rgb8();
        let first = *img.get_pixel(0, 0);
        assert!(
            img.pixels().all(|p| *p == first),
            "{name}: an empty scene renders its background alone"
        );
        let o = run_capped(&[
            "bench",
            s(&input),
            "--width",
            "16",
            "--height",
            "12",
            "--random",
            "200",
            "--reps",
            "1",
            "--backend",
            "native",
            "--kinds",
            "primary,shadow,random-hit",
            "--json",
        ]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let kinds = j["scenes"][0]["kinds"].as_array().unwrap();
        for k in kinds {
            if k["kind"] != "primary" {
                assert_eq!(k["rays"], 0, "{name}: {k}");
                assert!(
                    k["rows"].as_array().unwrap().is_empty(),
                    "no rate of no rays"
                );
            }
        }
    }
}

#[cfg(feature = "embree")]
#[test]
fn empty_scenes_check_clean_and_say_what_they_skipped() {
    let dir = tempfile::tempdir().unwrap();
    for input in empty_inputs(dir.path()).into_iter().take(3) {
        let o = run_capped(&["check", s(&input), "-n", "500"]);
        assert!(o.status.success(), "{}: {}", input.display(), stderr(&o));
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(
            out.contains("edges: 0 rays, nothing to compare (skipped)"),
            "{out}"
        );
        assert!(!out.contains("FAIL"), "{out}");
    }
    // A ray file of zero rays is nothing to compare, not a 0 % agreement.
    let zero = dir.path().join("zero.npy");
    std::fs::write(
        &zero,
        packtrace::io::npy::write_rays(&packtrace::accel::RayBatch::default()),
    )
    .unwrap();
    let o = run_capped(&[
        "check",
        s(&scenes_dir().join("teapot.toml")),
        "--rays",
        s(&zero),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("nothing to compare"));
}

#[test]
fn numeric_flags_out_of_range_exit_2_naming_the_flag() {
    let teapot = scenes_dir().join("teapot.toml");
    let t = s(&teapot);
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["bench", t, "--kernel", "primary", "--seconds", "nan"],
            "--seconds",
        ),
        (
            vec!["bench", t, "--kernel", "primary", "--seconds", "inf"],
            "--seconds",
        ),
        (
            vec!["bench", t, "--kernel", "primary", "--seconds", "1e30"],
            "--seconds",
        ),
        (
            vec!["bench", t, "--kernel", "primary", "--seconds=-1"],
            "--seconds",
        ),
        (
            vec!["bench", t, "--kernel", "primary", "--seconds", "0"],
            "--seconds",
        ),
        (
            vec!["bench", t, "--width", "20000", "--height", "20000"],
            "--width",
        ),
        (vec!["bench", t, "--width", "0"], "--width"),
        (vec!["bench", t, "--reps", "0"], "--reps"),
        (vec!["bench", t, "--random", "0"], "--random"),
        (
            vec![
                "rays",
                "random",
                t,
                "-n",
                "300000000",
                "-o",
                "/tmp/never.npy",
            ],
            "--count",
        ),
        (
            vec!["rays", "random", t, "-n", "0", "-o", "/tmp/never.npy"],
            "--count",
        ),
        (
            vec!["rays", "primary", t, "--width", "0", "-o", "/tmp/never.npy"],
            "--width",
        ),
    ];
    for (args, flag) in cases {
        let o = run_capped(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains(flag),
            "{args:?} names {flag}: {}",
            stderr(&o)
        );
    }
    assert!(!Path::new("/tmp/never.npy").exists());
}

#[test]
fn bench_sets_over_the_budget_are_refused_before_allocating() {
    let teapot = scenes_dir().join("teapot.toml");
    // 16384² camera rays is 2^28, over the 2^25 of a benchmark set.
    let o = run_capped(&[
        "bench",
        s(&teapot),
        "--width",
        "16384",
        "--height",
        "16384",
        "--backend",
        "native",
        "--kinds",
        "primary",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("268435456 camera rays"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn ray_kinds_that_come_out_empty_say_why() {
    let dir = tempfile::tempdir().unwrap();
    let quad = dir.path().join("quad.obj");
    std::fs::write(&quad, "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n").unwrap();
    let out = dir.path().join("e.npy");
    let o = run(&["rays", "edges", s(&quad), "-n", "10", "-o", s(&out)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let n = packtrace::io::npy::read_rays(&std::fs::read(&out).unwrap())
        .unwrap()
        .len();
    if n == 0 {
        assert!(stderr(&o).contains("0 rays ("), "{}", stderr(&o));
    }
    // Shadow rays need a light: a scene without one is refused, not filled with rays
    // towards a made-up light.
    let dark = dir.path().join("dark.toml");
    std::fs::write(
        &dark,
        "[camera]\nposition = [0.5, 0.5, 3.0]\nlook_at = [0.5, 0.5, 0.0]\n\n[[objects]]\ntype = \"mesh\"\nfile = \"quad.obj\"\n",
    )
    .unwrap();
    let o = run(&["rays", "shadow", s(&dark), "-o", s(&out)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("no lights"), "{}", stderr(&o));
}

/// A material whose light overflows f32 gives non-finite contributions: they are kept out
/// of the image and counted (the count was once thrown away, so the summary warning the
/// README promises could never fire). The scene parser bounds every number, so the material
/// is made in code: a colour of f32::MAX under a light of intensity 2.
#[test]
fn non_finite_contributions_are_counted_and_kept_out_of_the_image() {
    use packtrace::accel::build::bvh::BuildQuality;
    use packtrace::render::{render, RenderOptions};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("hot.toml");
    std::fs::write(
        &path,
        "[camera]\nposition = [0.0, 3.0, 6.0]\nlook_at = [0.0, 0.0, 0.0]\n\n[[lights]]\nposition = [0.0, 5.0, 5.0]\nintensity = 2.0\n\n[materials.hot]\ndiffuse = 1.0\n\n[[objects]]\ntype = \"plane\"\nsize = 10\nmaterial = \"hot\"\n",
    )
    .unwrap();
    let mut scene = packtrace::scene::load(&path, &Default::default()).unwrap();
    let hot = scene.materials.iter().position(|m| m.kd == 1.0).unwrap();
    scene.materials[hot].color = glam::Vec3::splat(f32::MAX);
    let accel =
        packtrace::accel::NativeIntersector::new(&scene.triangles(), BuildQuality::default())
            .unwrap();
    let mut o = RenderOptions::from_scene(&scene);
    (o.width, o.height, o.spp) = (16, 12, 1);
    let (film, st) = render(&scene, &accel, &o);
    assert!(st.nonfinite > 0, "the overflowing light is counted");
    assert_eq!(film.pixels.len(), 192);
    assert!(
        film.pixels.iter().all(|p| p.is_finite()),
        "no pixel is NaN or infinite"
    );
}
