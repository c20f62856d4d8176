//! The real binary on real scenes: renders, exports, traces, and every kind of bad input.

mod common;
use common::*;
use std::path::Path;

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn every_shipped_scene_renders_small_without_nan() {
    let dir = tempfile::tempdir().unwrap();
    for scene in shipped_scenes() {
        let out = dir.path().join(format!(
            "{}.exr",
            scene.file_stem().unwrap().to_string_lossy()
        ));
        let o = run(&[
            "render",
            scene.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--width",
            "96",
            "--height",
            "72",
            "--spp",
            "2",
        ]);
        assert!(o.status.success(), "{}: {}", scene.display(), stderr(&o));
        let img = image::open(&out).unwrap().to_rgb32f();
        assert_eq!(img.dimensions(), (96, 72));
        assert!(
            img.pixels()
                .all(|p| p.0.iter().all(|c| c.is_finite() && *c >= 0.0)),
            "{}: NaN or negative pixel",
            scene.display()
        );
        let mean: f32 = img.pixels().map(|p| p.0[0] + p.0[1] + p.0[2]).sum::<f32>() / (96.0 * 72.0);
        assert!(mean > 0.05, "{}: image is black", scene.display());
        assert!(stderr(&o).contains("Mrays/s"), "summary line");
        // The render's time and the share of it in the intersector, a percentage.
        let e = stderr(&o);
        let share = e
            .split_once(" % of it tracing")
            .and_then(|(before, _)| before.rsplit(", ").next())
            .and_then(|p| p.parse::<f64>().ok())
            .unwrap_or_else(|| panic!("no tracing share in the summary: {e}"));
        assert!((0.0..=100.0).contains(&share), "tracing share {share} %");
        let shading = e
            .split_once(" % shading")
            .and_then(|(before, _)| before.rsplit(", ").next())
            .and_then(|p| p.parse::<f64>().ok())
            .unwrap_or_else(|| panic!("no shading share in the summary: {e}"));
        assert!(
            shading > 0.0 && share + shading <= 100.5,
            "shading share {shading} % beside tracing {share} %"
        );
    }
}

#[test]
fn png_output_and_one_vs_two_threads_are_bit_identical() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scenes_dir().join("recursive.toml");
    let mut imgs = Vec::new();
    for t in ["1", "2"] {
        let out = dir.path().join(format!("r{t}.png"));
        let o = run(&[
            "render",
            scene.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--width",
            "80",
            "--height",
            "60",
            "--threads",
            t,
            "-q",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(o.stderr.is_empty(), "--quiet prints nothing");
        imgs.push(std::fs::read(&out).unwrap());
    }
    assert_eq!(imgs[0], imgs[1]);
}

#[test]
fn export_writes_the_traced_triangles_and_reloads_bit_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("teapot.obj");
    let scene = scenes_dir().join("teapot.toml");
    let o = run(&[
        "export",
        scene.to_str().unwrap(),
        "-o",
        obj.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = packtrace::scene::load(&scene, &Default::default()).unwrap();
    let m = packtrace::scene::load_obj(&obj, true).unwrap();
    assert_eq!(m.tris.len(), s.mesh.tris.len());
    for i in 0..m.tris.len() {
        assert_eq!(m.triangle(i), s.mesh.triangle(i));
    }
    let text = std::fs::read_to_string(&obj).unwrap();
    assert!(text
        .lines()
        .all(|l| l.starts_with("v ") || l.starts_with("f ") || l.starts_with('#')));
}

/// `trace` picks its path per 64 k-ray block: random rays that hit go singly (the JSON's
/// `single_rays` counts them), with exactly the hits `--single` writes; camera rays go in
/// packets; `--packets` and `--single` force one path.
#[test]
fn trace_picks_single_rays_for_random_hits_and_packets_for_camera_rays() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_string();
    let scene = scenes_dir().join("teapot.toml");
    let scene = scene.to_str().unwrap();
    let trace = |rays: &str, out: &str, extra: &[&str]| -> serde_json::Value {
        let mut args = vec!["trace", scene, "--steps", "24", "--rays", rays, "-o", out];
        args.extend_from_slice(&["--json", "--threads", "1"]);
        args.extend_from_slice(extra);
        let o = run(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        serde_json::from_slice(&o.stdout).unwrap()
    };
    for (kind, n) in [("random-hit", 70_000usize), ("primary", 0)] {
        let rays = p(&format!("{kind}.npy"));
        let mut args = vec!["rays", kind, scene, "--steps", "24", "-o", &rays, "-q"];
        let count = n.to_string();
        if n > 0 {
            args.extend_from_slice(&["-n", &count]);
        }
        assert!(run(&args).status.success());
        let auto = trace(&rays, &p("auto.npy"), &[]);
        let total = auto["rays"].as_u64().unwrap();
        let expect = if kind == "random-hit" { total } else { 0 };
        assert_eq!(auto["single_rays"].as_u64(), Some(expect), "{kind}");
        let single = trace(&rays, &p("single.npy"), &["--single"]);
        assert_eq!(single["single_rays"].as_u64(), Some(total));
        let packets = trace(&rays, &p("packets.npy"), &["--packets"]);
        assert_eq!(packets["single_rays"].as_u64(), Some(0));
        let same = if kind == "random-hit" {
            "single.npy"
        } else {
            "packets.npy"
        };
        assert_eq!(
            std::fs::read(p("auto.npy")).unwrap(),
            std::fs::read(p(same)).unwrap(),
            "{kind}: the default path's hits are {same}'s"
        );
    }
    let o = run(&[
        "trace",
        scene,
        "--rays",
        "x.npy",
        "-o",
        "y.npy",
        "--single",
        "--packets",
    ]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn trace_writes_hits_in_input_order_for_given_and_sorted() {
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("soup.obj");
    std::fs::write(&obj, soup_obj(500, 3)).unwrap();
    let rays = dir.path().join("rays.npy");
    let o = run(&[
        "rays",
        "random",
        obj.to_str().unwrap(),
        "-o",
        rays.to_str().unwrap(),
        "-n",
        "3000",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut outs = Vec::new();
    for order in ["given", "sorted"] {
        let hits = dir.path().join(format!("hits-{order}.npy"));
        let o = run(&[
            "trace",
            obj.to_str().unwrap(),
            "--rays",
            rays.to_str().unwrap(),
            "-o",
            hits.to_str().unwrap(),
            "--order",
            order,
            "--json",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(j["rays"], 3000);
        assert_eq!(j["triangles"], 500);
        for k in ["build_seconds", "trace_seconds", "mrays_per_s"] {
            assert!(j[k].as_f64().unwrap() > 0.0, "{k}");
        }
        outs.push(packtrace::io::npy::read_hits(&std::fs::read(&hits).unwrap()).unwrap());
    }
    assert_eq!(
        outs[0], outs[1],
        "sorted order must restore the input order"
    );
    // Check against brute force.
    let rb = packtrace::io::npy::read_rays(&std::fs::read(&rays).unwrap()).unwrap();
    let mesh = packtrace::scene::load_obj(&obj, true).unwrap();
    let mut hits = 0;
    for i in 0..rb.len() {
        let r = rb.get(i);
        let mut best = (f32::INFINITY, -1);
        for k in 0..mesh.tris.len() {
            if let Some((t, _, _)) = packtrace::accel::traverse::triangle::intersect_one(
                r.org,
                r.dir,
                &mesh.triangle(k),
                r.tnear,
                r.tfar,
            ) {
                if t < best.0 {
                    best = (t, k as i32);
                }
            }
        }
        assert_eq!(outs[0].prim[i] >= 0, best.1 >= 0, "ray {i}");
        if best.1 >= 0 {
            hits += 1;
            assert!((outs[0].t[i] - best.0).abs() <= 1e-6 * best.0.max(1.0));
        }
    }
    assert!(hits > 100);
}

/// Writes `text` as a scene in a fresh folder (with the teapot beside it) and renders it.
fn render_bad(name: &str, text: &str) -> (std::process::Output, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        scenes_dir().join("teapot.bpt"),
        dir.path().join("teapot.bpt"),
    )
    .unwrap();
    let p = dir.path().join(name);
    std::fs::write(&p, text).unwrap();
    let out = dir.path().join("out.png");
    let o = run(&["render", p.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    assert!(!out.exists(), "{name}: no output on bad input");
    assert!(
        std::fs::read_dir(dir.path()).unwrap().all(|e| !e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .contains(".tmp-")),
        "no temporary left"
    );
    (o, dir)
}

const GOOD: &str = "[camera]\nposition = [0, 2, 8]\nlook_at = [0, 1, 0]\n\n[image]\nwidth = 32\nheight = 24\n\n[[objects]]\ntype = \"bezier\"\nfile = \"teapot.bpt\"\nsteps = 4\n";

fn assert_bad(name: &str, text: &str, expect_pos: &str, expect_msg: &str) {
    let (o, _d) = render_bad(name, text);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{name}: {e}");
    assert!(
        e.contains(expect_pos),
        "{name}: wanted position '{expect_pos}' in: {e}"
    );
    assert!(
        e.to_lowercase().contains(expect_msg),
        "{name}: wanted '{expect_msg}' in: {e}"
    );
    assert!(!e.contains("panicked"), "{name}: {e}");
}

#[test]
fn the_good_scene_renders() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        scenes_dir().join("teapot.bpt"),
        dir.path().join("teapot.bpt"),
    )
    .unwrap();
    let p = dir.path().join("good.toml");
    std::fs::write(&p, GOOD).unwrap();
    let out = dir.path().join("out.png");
    let o = run(&["render", p.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    // A complete image of the scene's size that shows something besides the background.
    let img = image::open(&out).unwrap().to_rgb8();
    let (w, h) = img.dimensions();
    assert!(w > 0 && h > 0);
    let corner = *img.get_pixel(0, 0);
    let differ = img.pixels().filter(|p| **p != corner).count();
    assert!(
        differ * 20 > (w * h) as usize,
        "{differ} of {} pixels differ from the background",
        w * h
    );
}

#[test]
fn toml_syntax_error_names_line_and_column() {
    assert_bad(
        "syntax.toml",
        &GOOD.replace("look_at = [0, 1, 0]", "look_at = [0, 1, 0"),
        "syntax.toml:5:1",
        "expected",
    );
    assert_bad(
        "syntax2.toml",
        &GOOD
            .replace("fov", "x")
            .replace("look_at = [0, 1, 0]", "look_at == [0, 1, 0]"),
        "syntax2.toml:3:",
        "extra `=`",
    );
}

#[test]
fn unknown_key_is_rejected_with_its_position() {
    assert_bad(
        "unknown.toml",
        &GOOD.replace("width = 32", "widht = 32"),
        "unknown.toml:6:1",
        "unknown field",
    );
}

#[test]
fn wrong_type_is_rejected() {
    assert_bad(
        "type.toml",
        &GOOD.replace("width = 32", "width = \"wide\""),
        "type.toml:6:9",
        "invalid type",
    );
}

#[test]
fn nan_and_infinite_numbers_are_rejected() {
    assert_bad(
        "nan.toml",
        &GOOD.replace("position = [0, 2, 8]", "position = [0, nan, 8]"),
        "nan.toml:2:",
        "finite",
    );
    assert_bad(
        "inf.toml",
        &GOOD.replace("look_at = [0, 1, 0]", "look_at = [0, inf, 0]"),
        "inf.toml:3:",
        "finite",
    );
}

#[test]
fn zero_negative_and_absurd_image_sizes_are_rejected() {
    assert_bad(
        "zero.toml",
        &GOOD.replace("width = 32", "width = 0"),
        "zero.toml:6:9",
        "out of range",
    );
    assert_bad(
        "neg.toml",
        &GOOD.replace("height = 24", "height = -5"),
        "neg.toml:7:10",
        "out of range",
    );
    assert_bad(
        "huge.toml",
        &GOOD.replace("width = 32", "width = 1000000"),
        "huge.toml:6:9",
        "out of range",
    );
}

#[test]
fn missing_and_unreadable_files_are_rejected() {
    assert_bad(
        "missing.toml",
        &GOOD.replace("teapot.bpt", "nope.bpt"),
        "missing.toml:",
        "cannot read",
    );
    let dir = tempfile::tempdir().unwrap();
    let o = run(&[
        "render",
        dir.path().join("absent.toml").to_str().unwrap(),
        "-o",
        dir.path().join("x.png").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("absent.toml: cannot read"));
}

#[test]
fn bad_bpt_files_name_their_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let bpt = std::fs::read_to_string(scenes_dir().join("teapot.bpt")).unwrap();
    for (name, text, pos, msg) in [
        (
            "count.bpt",
            bpt.replacen("32", "33", 1),
            "count.bpt:",
            "ends before",
        ),
        (
            "nonnum.bpt",
            bpt.replacen("1.4 0.0 2.4", "1.4 zero 2.4", 1),
            "nonnum.bpt:3:5",
            "expected a number",
        ),
        (
            "degree.bpt",
            bpt.replacen("3 3", "3 4", 1),
            "degree.bpt:2:3",
            "bicubic",
        ),
        (
            "less.bpt",
            bpt.replacen("32", "31", 1),
            "less.bpt:",
            "after the 31 declared patches",
        ),
    ] {
        std::fs::write(dir.path().join(name), text).unwrap();
        let scene = GOOD.replace("teapot.bpt", name);
        let (o, _d) = render_bad(
            "s.toml",
            &scene.replace("file = \"", &format!("file = \"{}/", dir.path().display())),
        );
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{name}: {e}");
        assert!(e.contains(pos) && e.contains(msg), "{name}: {e}");
    }
}

#[test]
fn unknown_material_points_at_the_reference() {
    assert_bad(
        "mat.toml",
        &format!("{GOOD}material = \"gold\"\n"),
        "mat.toml:13:12",
        "unknown material",
    );
}

#[test]
fn bad_command_lines_exit_2() {
    let o = run(&["render", "scenes/teapot.toml", "-o", "x.gif"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("png or .exr"));
    let o = run(&["render", "scenes/teapot.toml"]);
    assert_eq!(o.status.code(), Some(2));
    let o = run(&["render", "scenes/teapot.toml", "-o", "x.png", "--spp", "0"]);
    assert_eq!(o.status.code(), Some(2));
    let o = run(&["frobnicate"]);
    assert_eq!(o.status.code(), Some(2));
    let o = run(&["--help"]);
    assert!(o.status.success());
    let help = String::from_utf8_lossy(&o.stdout);
    for c in [
        "render",
        "export",
        "trace",
        "rays",
        "check",
        "bench",
        "Exit status",
    ] {
        assert!(help.contains(c), "--help mentions {c}");
    }
}

#[test]
fn unwritable_output_is_a_runtime_error() {
    let o = run(&[
        "render",
        scenes_dir().join("teapot.toml").to_str().unwrap(),
        "-o",
        "/nonexistent-dir/x.png",
        "--width",
        "8",
        "--height",
        "8",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("/nonexistent-dir"));
    assert!(!Path::new("/nonexistent-dir/x.png").exists());
}

#[test]
fn bad_ray_files_exit_2_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let rays = dir.path().join("bad.npy");
    std::fs::write(&rays, b"\x93NUMPY\x01\x00\x10\x00{'descr': '<f8'}").unwrap();
    let obj = dir.path().join("s.obj");
    std::fs::write(&obj, soup_obj(10, 1)).unwrap();
    let out = dir.path().join("h.npy");
    let o = run(&[
        "trace",
        obj.to_str().unwrap(),
        "--rays",
        rays.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("bad.npy"), "{}", stderr(&o));
    assert!(!out.exists());
}

/// A lit diffuse quad facing the camera: the centre pixel follows ambient + kd·(N·L) as the
/// light swings away from the normal (linear EXR output, no specular).
#[test]
fn diffuse_quad_shading_follows_n_dot_l() {
    let dir = tempfile::tempdir().unwrap();
    let mut prev = f32::INFINITY;
    for deg in [0.0f32, 30.0, 60.0, 80.0] {
        let a = deg.to_radians();
        let light = [10.0 * a.sin(), 0.0, 10.0 * a.cos()];
        let text = format!(
            "[camera]\nposition = [0, 0, 5]\nlook_at = [0, 0, 0]\nfov = 20\n[image]\nwidth = 9\nheight = 9\nmax_depth = 0\n\
             [world]\nambient = [0.1, 0.1, 0.1]\nbackground = [0, 0, 0]\n\
             [[lights]]\nposition = [{}, {}, {}]\n\
             [materials.m]\ncolor = [1, 1, 1]\nambient = 1.0\ndiffuse = 0.5\nspecular = 0.0\n\
             [[objects]]\ntype = \"quad\"\npoints = [[-50, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0]]\nmaterial = \"m\"\n",
            light[0], light[1], light[2]
        );
        let p = dir.path().join("q.toml");
        std::fs::write(&p, text).unwrap();
        let out = dir.path().join("q.exr");
        let o = run(&[
            "render",
            p.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "-q",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let img = image::open(&out).unwrap().to_rgb32f();
        let c = img.get_pixel(4, 4).0[0];
        // N·L at the centre: the light direction from the origin.
        let expect = 0.1 + 0.5 * a.cos();
        assert!((c - expect).abs() < 2e-3, "{deg}°: {c} vs {expect}");
        assert!(c < prev);
        prev = c;
    }
}

#[test]
fn normal_modes_are_unit_and_consistent() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        scenes_dir().join("teapot.bpt"),
        dir.path().join("teapot.bpt"),
    )
    .unwrap();
    let mut meshes = Vec::new();
    for mode in ["analytic", "averaged", "flat"] {
        let p = dir.path().join(format!("{mode}.toml"));
        std::fs::write(&p, format!("{GOOD}normals = \"{mode}\"\n")).unwrap();
        let s = packtrace::scene::load(&p, &Default::default()).unwrap();
        assert!(
            s.mesh
                .normals
                .iter()
                .all(|n| (n.length() - 1.0).abs() < 1e-4),
            "{mode}"
        );
        assert_eq!(s.objects[0].flat, mode == "flat");
        meshes.push(s.mesh);
    }
    // Averaged normals stay close to the analytic ones on the smooth body.
    let close = meshes[0]
        .normals
        .iter()
        .zip(&meshes[1].normals)
        .filter(|(a, b)| a.dot(**b) > 0.95)
        .count();
    assert!(
        close as f64 > 0.9 * meshes[0].normals.len() as f64,
        "{close} of {}",
        meshes[0].normals.len()
    );
    assert_eq!(meshes[0].tris.len(), meshes[2].tris.len());
}

/// `bench --kernel KIND` loops the very ray set the table measures for KIND: the rays it
/// reports traced are a whole number of passes over that set (the loop once traced gen-1
/// reflection rays for `secondary`).
#[test]
fn bench_kernel_loops_the_tables_ray_set() {
    let scene = scenes_dir().join("teapot.toml");
    let common = [
        scene.to_str().unwrap(),
        "--steps",
        "11",
        "--width",
        "96",
        "--height",
        "64",
        "--random",
        "1000",
        "--backend",
        "native",
    ];
    let kinds = [
        "primary",
        "shadow",
        "reflection",
        "refraction",
        "secondary",
        "random",
        "random-hit",
    ];
    let mut args = vec!["bench", "--reps", "1", "--json", "--kinds"];
    let all = kinds.join(",");
    args.push(&all);
    args.extend(common);
    let o = run(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let sizes: Vec<(String, u64)> = j["scenes"][0]["kinds"]
        .as_array()
        .unwrap()
        .iter()
        .map(|k| {
            (
                k["kind"].as_str().unwrap().to_string(),
                k["rays"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(sizes.len(), kinds.len());
    let size = |k: &str| sizes.iter().find(|(n, _)| n == k).unwrap().1;
    // Gens 2-4 are a different set from gen 1, so the test can tell them apart.
    assert_ne!(size("secondary"), size("reflection"));
    // The table's sets have the sizes that `packtrace rays` (another path to the same
    // generators) and the flags give, so a wrong set cannot hide behind itself.
    assert_eq!(size("primary"), 96 * 64);
    assert_eq!(size("random"), 1000);
    assert_eq!(size("random-hit"), 1000);
    let dir = tempfile::tempdir().unwrap();
    for k in ["shadow", "reflection", "refraction", "secondary"] {
        let f = dir.path().join(format!("{k}.npy"));
        let o = run(&[
            "rays",
            k,
            scene.to_str().unwrap(),
            "--steps",
            "11",
            "--width",
            "96",
            "--height",
            "64",
            "-o",
            f.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let n = packtrace::io::npy::read_rays(&std::fs::read(&f).unwrap())
            .unwrap()
            .len();
        assert_eq!(
            size(k) as usize,
            n,
            "{k}: the table's set is the rays command's set"
        );
    }
    for k in kinds {
        let mut args = vec!["bench", "--kernel", k, "--seconds", "0.05"];
        args.extend(common);
        let o = run(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let err = stderr(&o);
        let traced: u64 = err
            .lines()
            .find_map(|l| {
                l.strip_prefix("kernel ")?
                    .split(": ")
                    .nth(1)?
                    .split(' ')
                    .next()
            })
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no kernel summary in {err}"));
        assert!(
            traced >= size(k) && traced.is_multiple_of(size(k)),
            "{k}: {traced} rays traced, not a multiple of the table's {}",
            size(k)
        );
    }
}

/// `bench` from any folder (the teapot is built in), with warm-up, samples, medians and
/// spreads in the JSON, and the CSV and Markdown exports.
#[test]
fn bench_runs_from_anywhere_and_reports_every_sample() {
    let dir = tempfile::tempdir().unwrap();
    let (csv, md) = (dir.path().join("b.csv"), dir.path().join("b.md"));
    let o = bin()
        .current_dir("/")
        .args([
            "bench",
            "--steps",
            "6",
            "--width",
            "64",
            "--height",
            "48",
            "--random",
            "500",
            "--kinds",
            "primary,random-hit",
            "--warmup",
            "1",
            "--reps",
            "3",
            "--json",
            "--export-csv",
        ])
        .arg(&csv)
        .arg("--export-markdown")
        .arg(&md)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["reps"], 3);
    assert_eq!(j["version"]["package"], env!("CARGO_PKG_VERSION"));
    assert!(j["lanes"].as_u64().unwrap() >= 4);
    let scene = &j["scenes"][0];
    assert_eq!(scene["scene"], "teapot alone (built in)");
    assert!(scene["build"]
        .as_array()
        .unwrap()
        .iter()
        .all(|b| b["threads"].is_u64()));
    // Native build rows carry the phases of their median sample, which sum to no more
    // than that sample; Embree's have none.
    for b in scene["build"].as_array().unwrap() {
        let p = &b["phases"];
        if b["backend"] == "native" {
            let sum: f64 = p
                .as_object()
                .unwrap()
                .values()
                .map(|v| v.as_f64().unwrap())
                .sum();
            let longest = b["samples"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap());
            assert!(sum > 0.0 && sum <= longest.fold(0.0, f64::max), "{b}");
        } else {
            assert!(p.is_null(), "{b}");
        }
    }
    let rows = scene["kinds"][0]["rows"].as_array().unwrap();
    assert!(!rows.is_empty());
    // Native runs on both inputs Embree gets: the rays as given and pre-sorted.
    for (path, order) in [
        ("single", "given"),
        ("packets", "given"),
        ("wavefront", "given"),
        ("single", "sorted"),
        ("packets", "sorted"),
    ] {
        assert!(
            rows.iter()
                .any(|r| r["backend"] == "native" && r["path"] == path && r["order"] == order),
            "no native {path} row on the {order} rays"
        );
    }
    for r in rows {
        let s: Vec<f64> = r["samples"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert_eq!(s.len(), 3, "one sample per rep");
        let (lo, hi) = (
            r["spread"]["min"].as_f64().unwrap(),
            r["spread"]["max"].as_f64().unwrap(),
        );
        let med = r["mrays_per_s"].as_f64().unwrap();
        assert!(lo <= med && med <= hi && s.contains(&med), "{r}");
    }
    if cfg!(feature = "embree") {
        let k = &scene["kinds"][0];
        assert!(k["embree_coherent_speedup"].as_f64().unwrap() > 0.0);
        assert!(k["target"]["ratio"].as_f64().unwrap() > 0.0);
        assert_eq!(k["target"]["required"], 1.0);
    }
    let csv = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(
        csv.lines().count(),
        1 + rows.len() + scene["kinds"][1]["rows"].as_array().unwrap().len()
    );
    assert!(std::fs::read_to_string(&md)
        .unwrap()
        .contains("| primary | native | packets |"));
}

/// `trace --occluded` writes OCC.npy (|u1, shape (N,)): 1 exactly where the nearest-hit
/// trace finds a hit within [tnear, tfar], on both paths; `--stats` adds per-ray counters
/// to the JSON; `-q` prints nothing.
#[test]
fn trace_occluded_writes_the_any_hit_answers() {
    let dir = tempfile::tempdir().unwrap();
    let teapot = scenes_dir().join("teapot.toml");
    let t = teapot.to_str().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_string();
    for kind in ["shadow", "random-hit"] {
        let rays = p(&format!("{kind}.npy"));
        let o = run(&[
            "rays", kind, t, "--width", "64", "--height", "48", "-n", "3000", "-o", &rays,
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let o = run(&["trace", t, "--rays", &rays, "-o", &p("h.npy"), "-q"]);
        assert!(
            o.status.success() && o.stderr.is_empty(),
            "-q: {}",
            stderr(&o)
        );
        let hits = packtrace::io::npy::read_hits(&std::fs::read(p("h.npy")).unwrap()).unwrap();
        for single in [false, true] {
            let mut args = vec![
                "trace",
                t,
                "--rays",
                &rays,
                "--occluded",
                "--json",
                "--stats",
            ];
            let out = p("occ.npy");
            args.extend(["-o", &out]);
            if single {
                args.push("--single");
            }
            let o = run(&args);
            assert!(o.status.success(), "{}", stderr(&o));
            let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
            assert_eq!(j["query"], "occluded");
            assert!(j["stats"]["nodes_per_ray"].as_f64().unwrap() > 0.0);
            let packets = j["stats"]["packets"].as_u64().unwrap();
            assert_eq!(
                packets == 0,
                single,
                "packets counted only when traced: {j}"
            );
            let share = j["stats"]["switched_share"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&share), "{share}");
            let occ = packtrace::io::npy::read_occ(&std::fs::read(&out).unwrap()).unwrap();
            assert_eq!(occ.len(), hits.len());
            let blocked = occ.iter().filter(|&&b| b).count();
            assert_eq!(j["hits"].as_u64().unwrap() as usize, blocked);
            for i in 0..occ.len() {
                assert_eq!(
                    occ[i],
                    hits.prim[i] >= 0,
                    "{kind} ray {i} (single {single})"
                );
            }
            assert!(
                blocked > 0 && blocked < occ.len() || kind == "random-hit",
                "{kind}: {blocked}"
            );
        }
    }
}

/// `trace --stats --order sorted` counts the rays in the order the timed pass traced them:
/// the same counters as the rays sorted beforehand by the same queue order and traced as
/// given, and not those of the file order (sorted random packets visit fewer nodes).
#[test]
fn trace_stats_count_the_order_that_was_traced() {
    let dir = tempfile::tempdir().unwrap();
    let teapot = scenes_dir().join("teapot.toml");
    let t = teapot.to_str().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_string();
    let rays = p("r.npy");
    // One sorted queue: at most 64 k rays, a multiple of the lane widths.
    let o = run(&["rays", "random-hit", t, "-n", "16384", "-o", &rays]);
    assert!(o.status.success(), "{}", stderr(&o));
    let batch = packtrace::io::npy::read_rays(&std::fs::read(&rays).unwrap()).unwrap();
    let order = packtrace::render::sort::queue_order(&batch).expect("random rays sort");
    let pre = p("pre.npy");
    std::fs::write(
        &pre,
        packtrace::io::npy::write_rays(&batch.permuted(&order)),
    )
    .unwrap();
    let stats = |file: &str, extra: &[&str]| {
        let out = p("h.npy");
        let mut args = vec!["trace", t, "--rays", file, "--packets", "--json", "--stats"];
        args.extend(["-o", &out]);
        args.extend(extra);
        let o = run(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        // With --stats the build's phases come along, and sum to no more than the build.
        let phases = j["build_phases"]
            .as_object()
            .expect("build_phases with --stats");
        let sum: f64 = phases.values().map(|v| v.as_f64().unwrap()).sum();
        assert_eq!(phases.len(), 7, "{j}");
        assert!(phases["ploc"].as_f64().unwrap() > 0.0, "{j}");
        assert!(sum <= j["build_seconds"].as_f64().unwrap(), "{j}");
        j["stats"].clone()
    };
    let sorted = stats(&rays, &["--order", "sorted"]);
    let presorted = stats(&pre, &[]);
    let given = stats(&rays, &[]);
    for key in ["nodes_per_ray", "tris_per_ray", "packets"] {
        assert_eq!(
            sorted[key], presorted[key],
            "{key}: {sorted} against {presorted}"
        );
    }
    let nodes = |s: &serde_json::Value| s["nodes_per_ray"].as_f64().unwrap();
    assert!(
        nodes(&sorted) < nodes(&given),
        "sorted {sorted} against file order {given}"
    );
}

/// `render --json` prints one object on standard output and no summary line; its parts
/// add up: the trace and the shading within the tiles' time, the rays by kind those the
/// counting pass of --stats counted, and both backends render the same camera rays.
#[test]
fn render_json_is_one_object_whose_parts_add_up() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("j.png");
    let scene = scenes_dir().join("recursive.toml");
    let render = |extra: &[&str]| {
        let mut args = vec![
            "render",
            scene.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--width",
            "40",
            "--height",
            "30",
            "--json",
        ];
        args.extend(extra);
        let o = run(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(
            !stderr(&o).contains("Mrays/s"),
            "no summary line: {}",
            stderr(&o)
        );
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        j
    };
    let j = render(&["--stats"]);
    let f = |k: &str| j[k].as_f64().unwrap_or_else(|| panic!("{k} in {j}"));
    assert_eq!(
        (j["width"].as_u64(), j["height"].as_u64()),
        (Some(40), Some(30))
    );
    assert_eq!(j["backend"], "native");
    assert!(
        f("trace_seconds") + f("shade_seconds") <= f("tile_seconds"),
        "{j}"
    );
    assert!(f("render_seconds") <= f("seconds"), "{j}");
    let rays = &j["rays"];
    let total: u64 = ["primary", "shadow", "secondary"]
        .iter()
        .map(|k| rays[k].as_u64().unwrap())
        .sum();
    assert_eq!(rays["primary"].as_u64(), Some(40 * 30 * 4), "{j}");
    assert_eq!(j["stats"]["rays"].as_u64(), Some(total), "{j}");
    assert!(image::open(&out).is_ok(), "the image is written too");
    #[cfg(feature = "embree")]
    {
        let e = render(&["--backend", "embree"]);
        assert_eq!(e["backend"], "embree");
        assert_eq!(e["rays"]["primary"], j["rays"]["primary"]);
        assert!(e["stats"].is_null(), "{e}");
    }
}

/// `render --stats` counts the same rays the render traced, in a second, counted pass.
#[test]
fn render_stats_count_every_traced_ray() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s.png");
    let o = run(&[
        "render",
        scenes_dir().join("recursive.toml").to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--width",
        "48",
        "--height",
        "36",
        "--stats",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    let total: u64 = ["primary", "shadow", "secondary"]
        .iter()
        .map(|k| {
            let before = err.split(&format!(" {k}")).next().unwrap();
            before.rsplit(' ').next().unwrap().parse::<u64>().unwrap()
        })
        .sum();
    let counted: u64 = err
        .split(" rays counted")
        .next()
        .and_then(|s| s.rsplit('(').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no stats line in {err}"));
    assert_eq!(counted, total, "{err}");
    assert!(
        err.contains("nodes/ray") && err.contains("mean active lanes"),
        "{err}"
    );
    // The secondary queues are incoherent: some of their packets hand a lone lane over.
    let switched: f64 = err
        .split(" % of them switched to single rays")
        .next()
        .and_then(|s| s.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no switched share in {err}"));
    assert!(switched > 0.0 && switched < 100.0, "{err}");
    let o = run(&[
        "render",
        scenes_dir().join("teapot.toml").to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--stats",
        "--backend",
        "embree",
    ]);
    assert_eq!(o.status.code(), Some(2), "--stats needs the native backend");
}

/// `check` judges every disagreeing ray exactly (no cap), dumps them, and ends in PASS or
/// FAIL as its exit status says; `--reference exact` judges every ray, `--strict-embree`
/// holds Embree to the same rule.
#[cfg(feature = "embree")]
#[test]
fn check_judges_every_disagreement_exactly_and_dumps_them() {
    let dir = tempfile::tempdir().unwrap();
    let soup = dir.path().join("soup.obj");
    std::fs::write(&soup, soup_obj(3000, 9)).unwrap();
    let dump = dir.path().join("d.npy");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let o = run(&[
        "check",
        &s(&soup),
        "-n",
        "20000",
        "--dump",
        &s(&dump),
        "--embree-flags",
        "default",
        "--json",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let sets = j["sets"].as_array().unwrap();
    let count = |s: &serde_json::Value, k: &str| s["agreement"][k].as_u64().unwrap_or(0);
    let mut disagreeing = 0;
    for set in sets.iter().filter(|s| s["rays"] != 0) {
        let d = count(set, "native_only") + count(set, "embree_only") + count(set, "other_prim");
        disagreeing += d;
        for b in ["native", "embree"] {
            let v = &set["agreement"][b];
            let sum: u64 = ["right", "tie", "rounding", "wrong"]
                .iter()
                .map(|k| v[k].as_u64().unwrap())
                .sum();
            assert_eq!(
                v["judged"].as_u64(),
                Some(d),
                "{b}: every disagreement judged"
            );
            assert_eq!(sum, d);
        }
        assert_eq!(set["agreement"]["native"]["wrong"], 0, "{set}");
    }
    assert!(disagreeing > 0, "a soup's edge rays disagree somewhere");
    let bytes = std::fs::read(&dump).unwrap();
    let h = packtrace::io::npy::parse_header(&bytes).unwrap();
    assert_eq!(h.shape, vec![disagreeing as usize]);
    assert!(h.descr.contains("native_prim") && h.descr.contains("embree_t"));
    assert_eq!(bytes.len() - h.data_offset, 24 * disagreeing as usize);
    // Every ray judged: as many verdicts as rays.
    let o = run(&[
        "check",
        &s(&soup),
        "-n",
        "2000",
        "--reference",
        "exact",
        "--json",
    ]);
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for set in j["sets"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["rays"] != 0)
    {
        let rays = &set["agreement"]["rays"];
        assert_eq!(&set["agreement"]["native"]["judged"], rays, "{set}");
    }
    // The last line agrees with the exit status: exit 1 and FAIL, with a FAIL line per
    // failing set, or exit 0 and PASS.
    for strict in [false, true] {
        let mut args = vec!["check".to_string(), s(&soup), "-n".into(), "20000".into()];
        if strict {
            args.push("--strict-embree".into());
        }
        let args: Vec<&str> = args.iter().map(|a| a.as_str()).collect();
        let o = run(&args);
        let out = String::from_utf8_lossy(&o.stdout).into_owned();
        let last = out.lines().last().unwrap_or("");
        match o.status.code() {
            Some(1) => assert!(
                strict && last.starts_with("FAIL:") && out.contains("            FAIL: embree"),
                "{out}"
            ),
            Some(0) => assert!(last.starts_with("PASS:") && !out.contains("FAIL"), "{out}"),
            c => panic!("exit {c:?}: {}", stderr(&o)),
        }
    }
}

/// `trace --refine` writes the refined t of the teapot's hits and leaves u, v and prim,
/// and every floor hit, as they were; the JSON says how many it moved. `--refine` with
/// `--occluded` is refused; `refine` on a non-Bézier object is an error at its key.
#[test]
fn trace_refine_moves_t_only() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scenes_dir().join("teapot.toml");
    let rays = dir.path().join("rays.npy");
    let o = run(&[
        "rays",
        "primary",
        scene.to_str().unwrap(),
        "-o",
        rays.to_str().unwrap(),
        "--width",
        "80",
        "--height",
        "60",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut outs = Vec::new();
    for refine in [false, true] {
        let hits = dir.path().join(format!("hits-{refine}.npy"));
        let mut args = vec![
            "trace",
            scene.to_str().unwrap(),
            "--rays",
            rays.to_str().unwrap(),
            "-o",
            hits.to_str().unwrap(),
            "--json",
        ];
        if refine {
            args.push("--refine");
        }
        let o = run(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        if refine {
            assert!(j["refined"].as_u64().unwrap() > 500, "{j}");
            assert!(j["refine_seconds"].as_f64().unwrap() > 0.0);
        } else {
            assert!(j.get("refined").is_none(), "{j}");
        }
        outs.push(packtrace::io::npy::read_hits(&std::fs::read(&hits).unwrap()).unwrap());
    }
    let (plain, refined) = (&outs[0], &outs[1]);
    assert_eq!(plain.prim, refined.prim);
    assert_eq!(plain.u, refined.u);
    assert_eq!(plain.v, refined.v);
    let moved = (0..plain.t.len())
        .filter(|&i| plain.t[i] != refined.t[i])
        .inspect(|&i| {
            let rel = (plain.t[i] - refined.t[i]).abs() / plain.t[i];
            assert!(rel < 1e-2, "ray {i}: t {} -> {}", plain.t[i], refined.t[i]);
        })
        .count();
    assert!(moved > 500, "{moved} hits moved");

    let o = run(&[
        "trace",
        scene.to_str().unwrap(),
        "--rays",
        rays.to_str().unwrap(),
        "-o",
        dir.path().join("occ.npy").to_str().unwrap(),
        "--occluded",
        "--refine",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--occluded"), "{}", stderr(&o));
    assert_bad(
        "refine_sphere.toml",
        &GOOD.replace(
            "type = \"bezier\"\nfile = \"teapot.bpt\"\nsteps = 4\n",
            "type = \"sphere\"\nrefine = true\n",
        ),
        "refine_sphere.toml:11:1",
        "no key `refine`",
    );
}

/// `render --refine` shades with the exact normal: the image differs from the plain one
/// on the teapot, slightly, and not on the background.
#[test]
fn render_refine_changes_only_the_shading_of_patches() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scenes_dir().join("teapot.toml");
    let mut imgs = Vec::new();
    for refine in [false, true] {
        let out = dir.path().join(format!("r-{refine}.png"));
        let mut args = vec![
            "render",
            scene.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--width",
            "96",
            "--height",
            "72",
            "--spp",
            "1",
            "--steps",
            "6",
            "-q",
        ];
        if refine {
            args.push("--refine");
        }
        let o = run(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        imgs.push(image::open(&out).unwrap().to_rgb8());
    }
    let differ = imgs[0]
        .pixels()
        .zip(imgs[1].pixels())
        .filter(|(a, b)| a != b)
        .count();
    let total = (96 * 72) as usize;
    assert!(
        differ > 50 && differ < total / 2,
        "{differ} of {total} pixels differ"
    );
    assert_eq!(imgs[0].get_pixel(0, 0), imgs[1].get_pixel(0, 0));
}

/// `bench --rays FILE` measures a user's ray file exactly as a built-in kind: every
/// backend and path, the samples and the ratio, nearest or (`--occluded`) any-hit; with no
/// `--kinds`, only the files.
#[test]
fn bench_measures_a_users_ray_files() {
    let dir = tempfile::tempdir().unwrap();
    let teapot = scenes_dir().join("teapot_alone.toml");
    let (cam, rnd) = (dir.path().join("cam.npy"), dir.path().join("rnd.npy"));
    for (kind, out) in [("primary", &cam), ("random-hit", &rnd)] {
        let o = run(&[
            "rays",
            kind,
            teapot.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--steps",
            "6",
            "--width",
            "64",
            "--height",
            "36",
            "-n",
            "800",
            "-q",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let list = format!("{},{}", cam.display(), rnd.display());
    for occluded in [false, true] {
        let mut args = vec![
            "bench",
            teapot.to_str().unwrap(),
            "--steps",
            "6",
            "--rays",
            &list,
            "--warmup",
            "0",
            "--reps",
            "2",
            "--json",
        ];
        let svg = dir.path().join("b.svg");
        if occluded {
            args.push("--occluded");
        } else {
            args.extend(["--plot", svg.to_str().unwrap()]);
        }
        let o = run(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let kinds = j["scenes"][0]["kinds"].as_array().unwrap();
        assert_eq!(kinds.len(), 2, "only the two files, no built-in kind");
        for (k, (file, n)) in kinds.iter().zip([(&cam, 64 * 36), (&rnd, 800)]) {
            assert_eq!(k["file"], file.display().to_string());
            assert_eq!(k["rays"], n);
            assert_eq!(k["query"], if occluded { "occluded" } else { "nearest" });
            let rows = k["rows"].as_array().unwrap();
            assert!(rows
                .iter()
                .any(|r| r["backend"] == "native" && r["path"] == "packets"));
            if cfg!(feature = "embree") {
                assert!(rows
                    .iter()
                    .any(|r| r["backend"] == "embree" && r["path"] == "packets8"));
                assert!(k["target"]["ratio"].as_f64().unwrap() > 0.0);
                assert!(k["target"]["required"].is_null(), "a file has no target");
            }
        }
        if !occluded {
            // The chart: an SVG with one bar per backend and group, and each ratio.
            let text = std::fs::read_to_string(&svg).expect("bench --plot writes the SVG");
            assert!(text.starts_with("<svg") && text.trim_end().ends_with("</svg>"));
            assert!(
                text.contains("cam.npy") && text.contains("rnd.npy"),
                "group labels"
            );
            if cfg!(feature = "embree") {
                let ratio = kinds[0]["target"]["ratio"].as_f64().unwrap();
                assert!(
                    text.contains(&format!("{ratio:.2}×")),
                    "the ratio is labelled"
                );
            }
        }
    }
    let o = run(&["bench", teapot.to_str().unwrap(), "--occluded"]);
    assert_eq!(
        o.status.code(),
        Some(2),
        "--occluded without --rays is bad input"
    );
    let o = run(&["bench", teapot.to_str().unwrap(), "--rays", "no/such.npy"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("no/such.npy"), "{}", stderr(&o));
}

/// `trace --exact` answers as the native kernels do wherever they are exact: the same
/// triangle on all but the rays the referee calls ties or rounding (a few near edges), the
/// t of every common hit within one ulp (native rounds its f64 plane t once), and the same
/// occlusion bytes; `--exact` and `--backend` together are refused.
#[test]
fn trace_exact_answers_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_string();
    std::fs::write(p("torus.obj"), torus_obj(48, 16)).unwrap();
    let o = run(&[
        "rays",
        "random-hit",
        &p("torus.obj"),
        "-o",
        &p("r.npy"),
        "-n",
        "4000",
        "-q",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut hits = Vec::new();
    for (name, extra) in [("native", None), ("exact", Some("--exact"))] {
        for occ in [false, true] {
            let out = p(&format!("{name}{occ}.npy"));
            let mut args = vec!["trace", "--rays", "", "-o", &out, "-q"];
            let rays = p("r.npy");
            let torus = p("torus.obj");
            args[2] = &rays;
            args.insert(1, &torus);
            if let Some(e) = extra {
                args.push(e);
            }
            if occ {
                args.push("--occluded");
            }
            let o = run(&args);
            assert!(o.status.success(), "{name}: {}", stderr(&o));
            hits.push(std::fs::read(&out).unwrap());
        }
    }
    assert_eq!(hits[1], hits[3], "occlusion bytes");
    let n = packtrace::io::npy::read_hits(&hits[0]).unwrap();
    let e = packtrace::io::npy::read_hits(&hits[2]).unwrap();
    assert_eq!(n.prim.len(), 4000);
    let same = (0..4000).filter(|&i| n.prim[i] == e.prim[i]).count();
    assert!(
        same >= 3990 && e.prim.iter().all(|&p| p >= 0),
        "{same} of 4000"
    );
    for i in (0..4000).filter(|&i| n.prim[i] == e.prim[i]) {
        let ulps = packtrace::check::exact::ulps(n.t[i], e.t[i]);
        assert!(ulps <= 1, "ray {i}: native t {} exact {}", n.t[i], e.t[i]);
    }
    let o = run(&[
        "trace",
        &p("torus.obj"),
        "--rays",
        &p("r.npy"),
        "-o",
        &p("x.npy"),
        "--exact",
        "--backend",
        "native",
    ]);
    assert_eq!(o.status.code(), Some(2));
}
