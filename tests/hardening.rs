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

/// Rays of the teapot scene in a file, for the output tests.
fn teapot_rays(dir: &Path, n: &str) -> std::path::PathBuf {
    let rays = dir.join("r.npy");
    let o = run(&[
        "rays",
        "random-hit",
        s(&scenes_dir().join("teapot.toml")),
        "-n",
        n,
        "-o",
        s(&rays),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    rays
}

fn hits_of(bytes: &[u8]) -> packtrace::accel::HitBatch {
    packtrace::io::npy::read_hits(bytes).unwrap()
}

/// `-o` onto a symlink writes through it: the link stays a link, its target gets the file.
#[test]
fn outputs_write_through_symlinks() {
    let dir = tempfile::tempdir().unwrap();
    let rays = teapot_rays(dir.path(), "300");
    std::fs::create_dir(dir.path().join("real")).unwrap();
    let teapot = scenes_dir().join("teapot.toml");
    for (args, name) in [
        (vec!["trace", s(&teapot), "--rays", s(&rays)], "hits.npy"),
        (
            vec!["render", s(&teapot), "--width", "8", "--height", "6"],
            "img.png",
        ),
        (vec!["export", s(&teapot)], "mesh.obj"),
    ] {
        let real = dir.path().join("real").join(name);
        std::fs::write(&real, b"old").unwrap();
        let link = dir.path().join(format!("link-{name}"));
        std::os::unix::fs::symlink(format!("real/{name}"), &link).unwrap();
        let mut a = args.clone();
        a.extend(["-o", s(&link)]);
        let o = run(&a);
        assert!(o.status.success(), "{a:?}: {}", stderr(&o));
        let meta = std::fs::symlink_metadata(&link).unwrap();
        assert!(
            meta.file_type().is_symlink(),
            "{name}: the link stays a link"
        );
        let got = std::fs::read(&real).unwrap();
        assert!(
            got.len() > 3 && got != b"old",
            "{name}: the target got the output"
        );
    }
    let names: Vec<String> = std::fs::read_dir(dir.path().join("real"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names.len(),
        3,
        "only the three targets, no temporary: {names:?}"
    );
}

/// `-` reads rays from standard input and writes to standard output; `/dev/stdout` and a
/// FIFO are written straight (no temporary, no rename: the FIFO stays a FIFO).
#[test]
fn pipes_and_special_files_are_written_straight() {
    use std::io::{Read, Write};
    use std::process::Stdio;
    let dir = tempfile::tempdir().unwrap();
    let rays = teapot_rays(dir.path(), "500");
    let teapot = scenes_dir().join("teapot.toml");
    let file = dir.path().join("h.npy");
    let o = run(&["trace", s(&teapot), "--rays", s(&rays), "-o", s(&file)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let want = std::fs::read(&file).unwrap();
    // --rays - -o -
    let mut child = bin()
        .args(["trace", s(&teapot), "--rays", "-", "-o", "-"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let bytes = std::fs::read(&rays).unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let feeder = std::thread::spawn(move || stdin.write_all(&bytes));
    let out = child.wait_with_output().unwrap();
    feeder.join().unwrap().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(out.stdout, want, "stdin to stdout gives the file's bytes");
    // -o /dev/stdout into a pipe
    let o = run(&["trace", s(&teapot), "--rays", s(&rays), "-o", "/dev/stdout"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(o.stdout, want);
    // a FIFO
    let fifo = dir.path().join("fifo");
    assert!(std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let f2 = fifo.clone();
    let reader = std::thread::spawn(move || {
        let mut v = Vec::new();
        std::fs::File::open(&f2)
            .unwrap()
            .read_to_end(&mut v)
            .unwrap();
        v
    });
    let o = run(&["trace", s(&teapot), "--rays", s(&rays), "-o", s(&fifo)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(reader.join().unwrap(), want);
    use std::os::unix::fs::FileTypeExt;
    assert!(std::fs::symlink_metadata(&fifo)
        .unwrap()
        .file_type()
        .is_fifo());
    assert_eq!(hits_of(&want).len(), 500);
    // rays and export to standard output
    let o = run(&[
        "rays",
        "primary",
        s(&teapot),
        "--width",
        "4",
        "--height",
        "3",
        "-o",
        "-",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(packtrace::io::npy::read_rays(&o.stdout).unwrap().len(), 12);
    let o = run(&["export", s(&teapot), "--steps", "2", "-o", "-"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout)
        .lines()
        .any(|l| l.starts_with("f ")));
}

/// SIGTERM while a large output is being made or written: exit 130, no temporary left, no
/// partial target, and a message that says what is true: "no output written" when there
/// is no target, "interrupted after writing" when the rename had already happened; or,
/// if the command won the race, exit 0 and a complete file.
#[test]
fn sigterm_mid_write_leaves_no_temporary_and_no_partial_file() {
    let dir = tempfile::tempdir().unwrap();
    let big = dir.path().join("big.npy");
    let teapot = scenes_dir().join("teapot.toml");
    for delay_ms in [300u64, 900] {
        let _ = std::fs::remove_file(&big);
        let child = bin()
            .args([
                "rays",
                "random",
                s(&teapot),
                "-n",
                "12000000",
                "-o",
                s(&big),
            ])
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(delay_ms));
        let _ = std::process::Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status();
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        let tmps: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains(".tmp-"))
            .collect();
        assert!(tmps.is_empty(), "temporaries left: {tmps:?}");
        match out.status.code() {
            Some(130) if big.exists() => {
                assert!(err.contains("interrupted after writing"), "{err}");
                let n = packtrace::io::npy::read_rays(&std::fs::read(&big).unwrap())
                    .unwrap()
                    .len();
                assert_eq!(n, 12_000_000, "the file named as written is complete");
            }
            Some(130) => assert!(err.contains("interrupted: no output written"), "{err}"),
            Some(0) => {
                let n = packtrace::io::npy::read_rays(&std::fs::read(&big).unwrap())
                    .unwrap()
                    .len();
                assert_eq!(n, 12_000_000, "a finished file is complete");
            }
            c => panic!("exit {c:?}: {err}"),
        }
    }
}

/// Keys hold per object type, and keys that would be ignored together are errors, each
/// naming the file, the line and column of the key, and the key.
#[test]
fn keys_of_another_object_type_and_conflicting_keys_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let head = "[camera]\nposition = [0.0, 2.0, 8.0]\nlook_at = [0.0, 0.0, 0.0]\n\n[[objects]]\n";
    let cases = [
        (
            "type = \"sphere\"\nradius = 1.0\npoints = [[0,0,0],[1,0,0],[1,1,0],[0,1,0]]\n",
            "points",
            8,
        ),
        ("type = \"sphere\"\nsize = 2.0\n", "size", 7),
        ("type = \"sphere\"\nfile = \"x.obj\"\n", "file", 7),
        ("type = \"sphere\"\nsteps = 4\n", "steps", 7),
        ("type = \"plane\"\nsize = 4.0\nradius = 2.0\n", "radius", 8),
        (
            "type = \"bezier\"\nfile = \"teapot.bpt\"\nsteps = 6\nflatness = 0.01\n",
            "steps",
            8,
        ),
        (
            "type = \"bezier\"\nfile = \"teapot.bpt\"\nmax_steps = 6\n",
            "max_steps",
            8,
        ),
    ];
    std::fs::copy(
        scenes_dir().join("teapot.bpt"),
        dir.path().join("teapot.bpt"),
    )
    .unwrap();
    for (i, (obj, key, line)) in cases.iter().enumerate() {
        let p = dir.path().join(format!("k{i}.toml"));
        std::fs::write(&p, format!("{head}{obj}")).unwrap();
        let o = run(&["render", s(&p), "-o", s(&dir.path().join("x.png"))]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{obj}: {err}");
        assert!(
            err.contains(&format!("k{i}.toml:{line}:1")),
            "{key} at line {line}: {err}"
        );
        assert!(err.contains(&format!("`{key}`")), "{err}");
    }
    // The same keys on their own types are fine.
    let p = dir.path().join("ok.toml");
    std::fs::write(&p, format!("{head}type = \"sphere\"\nradius = 1.0\nrings = 8\n\n[[objects]]\ntype = \"plane\"\nsize = 4.0\nsteps = 2\n")).unwrap();
    let o = run(&[
        "render",
        s(&p),
        "-o",
        s(&dir.path().join("ok.png")),
        "--width",
        "8",
        "--height",
        "6",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// Standard input is read as a stream (the header gives the count): a stream cut short, or
/// one with bytes after the last row, is exit 2 with the file reader's "data bytes" message,
/// and nothing is written.
#[test]
fn a_short_or_long_ray_stream_is_bad_input() {
    use std::io::Write;
    let dir = tempfile::tempdir().unwrap();
    let rays = std::fs::read(teapot_rays(dir.path(), "300")).unwrap();
    let teapot = scenes_dir().join("teapot.toml");
    let mut short = rays.clone();
    short.truncate(rays.len() - 40);
    let mut long = rays.clone();
    long.extend_from_slice(&[0u8; 9]);
    for (bytes, data) in [(short, 300 * 32 - 40), (long, 300 * 32 + 9)] {
        let out = dir.path().join("h.npy");
        let o = run_fed(
            &["trace", s(&teapot), "--rays", "-", "-o", s(&out)],
            move |w| w.write_all(&bytes),
        );
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{e}");
        assert!(
            e.contains("standard input") && e.contains(&format!("{data} data bytes")),
            "{e}"
        );
        assert!(!out.exists(), "nothing written");
    }
}
