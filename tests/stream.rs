//! `packtrace trace` streams: its answers are the in-memory trace's bit for bit whatever
//! the path, order, query and thread count, block boundaries show nowhere, its memory does
//! not grow with the ray count, and every fault leaves what the README says it leaves.

mod common;
use common::*;
use packtrace::accel::RayBatch;
use packtrace::io::npy;
use packtrace::{Backend, Limits, Order, Paths, RayKind, Scene, TraceOptions};
use std::io::Write;
use std::path::Path;
use std::process::{Output, Stdio};

/// Rays per stream block on two threads ([`packtrace::stream::BLOCK_RAYS`]).
const BLOCK: usize = packtrace::stream::BLOCK_RAYS;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// How many entries the folder holds.
fn entries(dir: &Path) -> usize {
    std::fs::read_dir(dir).unwrap().count()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn teapot() -> (std::path::PathBuf, Scene) {
    let path = scenes_dir().join("teapot.toml");
    let limits = Limits {
        steps_override: Some(12),
        ..Limits::default()
    };
    let scene = Scene::load(&path, &limits).expect("the shipped teapot loads");
    (path, scene)
}

/// A set over several blocks that mixes camera rays (packets) and random rays (single
/// rays), so that the per-block path choice goes both ways: 2.3 blocks.
fn mixed_rays(scene: &Scene) -> RayBatch {
    let cam = packtrace::rays::make_rays(scene, RayKind::Primary, 0, 1, (640, 480), 1).unwrap();
    let rnd = packtrace::rays::make_rays(scene, RayKind::Random, 300_000, 5, (1, 1), 1).unwrap();
    let mut all = RayBatch::default();
    for (b, range) in [
        (&cam, 0..200_000),
        (&rnd, 0..300_000),
        (&cam, 200_000..307_200),
    ] {
        for i in range {
            all.push(b.get(i));
        }
    }
    assert!(all.len() > 2 * BLOCK && all.len() < 3 * BLOCK);
    all
}

fn write_rays(dir: &Path, name: &str, r: &RayBatch) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, npy::write_rays(r)).unwrap();
    p
}

/// `packtrace trace SCENE --steps 12 --rays - -o OUT EXTRA…` with `feed` writing its
/// standard input on a thread of its own (the pipe closes when it returns).
fn trace_piped(
    scene: &Path,
    out: &str,
    extra: &[&str],
    feed: impl FnOnce(&mut std::process::ChildStdin) -> std::io::Result<()> + Send + 'static,
) -> Output {
    let mut args = vec!["trace", s(scene), "--steps", "12", "--rays", "-", "-o", out];
    args.extend_from_slice(extra);
    run_fed(&args, feed)
}

fn trace_cli(scene: &Path, rays: &Path, out: &Path, extra: &[&str]) {
    let mut args = vec![
        "trace",
        s(scene),
        "--steps",
        "12",
        "--rays",
        s(rays),
        "-o",
        s(out),
    ];
    args.extend_from_slice(extra);
    let o = run(&args);
    assert!(o.status.success(), "{extra:?}: {}", stderr(&o));
}

#[test]
fn streamed_answers_are_the_in_memory_trace_s_bits_for_every_path_order_and_thread_count() {
    let (path, scene) = teapot();
    let tracer = scene.tracer(Backend::Native).unwrap();
    let rays = mixed_rays(&scene);
    let dir = tempfile::tempdir().unwrap();
    let rp = write_rays(dir.path(), "r.npy", &rays);
    let out = dir.path().join("h.npy");
    for (flags, order, paths) in [
        (&[][..], Order::Given, Paths::Auto),
        (&["--single"][..], Order::Given, Paths::Single),
        (&["--packets"][..], Order::Given, Paths::Packets),
        (&["--order", "sorted"][..], Order::Sorted, Paths::Auto),
        (
            &["--order", "sorted", "--packets"][..],
            Order::Sorted,
            Paths::Packets,
        ),
    ] {
        let o = TraceOptions {
            threads: 1,
            order,
            paths,
        };
        let hits = npy::write_hits(&tracer.trace(&rays, &o));
        let occ = {
            let mut b = Vec::new();
            npy::write_occ_to(&mut b, &tracer.occluded(&rays, &o)).unwrap();
            b
        };
        for threads in ["1", "2"] {
            let mut f = flags.to_vec();
            f.extend(["--threads", threads]);
            trace_cli(&path, &rp, &out, &f);
            assert!(std::fs::read(&out).unwrap() == hits, "{f:?}: hits differ");
            f.push("--occluded");
            trace_cli(&path, &rp, &out, &f);
            assert!(
                std::fs::read(&out).unwrap() == occ,
                "{f:?}: occlusion differs"
            );
        }
    }
    // Refined hits too: the in-memory trace, then its refinement.
    let refined = {
        let limits = Limits {
            steps_override: Some(12),
            refine_all: true,
            ..Limits::default()
        };
        let sc = Scene::load(&path, &limits).unwrap();
        let mut h = sc
            .tracer(Backend::Native)
            .unwrap()
            .trace(&rays, &TraceOptions::default());
        assert!(sc.refine_hits(&rays, &mut h) > 0);
        npy::write_hits(&h)
    };
    trace_cli(&path, &rp, &out, &["--refine"]);
    assert!(
        std::fs::read(&out).unwrap() == refined,
        "--refine: hits differ"
    );
}

/// Block boundaries show nowhere: a file traced whole is its pieces traced apart, cut
/// anywhere (here inside the first block and inside the second), their rows concatenated.
#[test]
fn a_file_traced_whole_is_its_pieces_traced_apart() {
    let (path, scene) = teapot();
    let rays = mixed_rays(&scene);
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole.npy");
    trace_cli(&path, &write_rays(dir.path(), "r.npy", &rays), &whole, &[]);
    let whole = npy::read_hits(&std::fs::read(&whole).unwrap()).unwrap();
    let cuts = [0, 100_003, BLOCK + 7_777, rays.len()];
    let mut joined = packtrace::accel::HitBatch::default();
    for w in cuts.windows(2) {
        let piece = write_rays(dir.path(), "p.npy", &rays.range(w[0], w[1]));
        let out = dir.path().join("p_hits.npy");
        trace_cli(&path, &piece, &out, &[]);
        let h = npy::read_hits(&std::fs::read(&out).unwrap()).unwrap();
        joined.t.extend(&h.t);
        joined.u.extend(&h.u);
        joined.v.extend(&h.v);
        joined.prim.extend(&h.prim);
    }
    assert!(npy::write_hits(&joined) == npy::write_hits(&whole));
}

/// A regular ray file shorter than its header says is refused before anything is traced
/// or written: exit 2 naming the file and where its data ends; an existing output stays.
#[test]
fn a_short_ray_file_is_refused_before_anything_is_written() {
    let (path, scene) = teapot();
    let dir = tempfile::tempdir().unwrap();
    let rays = packtrace::rays::make_rays(&scene, RayKind::RandomHit, 5_000, 2, (1, 1), 1).unwrap();
    let mut bytes = npy::write_rays(&rays);
    let full = bytes.len();
    bytes.truncate(full - 100);
    let rp = dir.path().join("short.npy");
    std::fs::write(&rp, &bytes).unwrap();
    let out = dir.path().join("h.npy");
    std::fs::write(&out, b"keep me").unwrap();
    let o = run(&["trace", s(&path), "--rays", s(&rp), "-o", s(&out)]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(
        e.contains("short.npy")
            && e.contains(&format!("the data ends at byte {}, not {full}", full - 100)),
        "{e}"
    );
    assert_eq!(
        std::fs::read(&out).unwrap(),
        b"keep me",
        "the old output is left"
    );
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(left.len(), 2, "no temporary left");
}

/// Standard input cut short after its first block: to standard output the first block's
/// hits stay written (exactly those, and the in-memory trace's bits) and the command ends
/// with exit 2; to a regular file nothing is put in place.
#[test]
fn to_standard_output_the_blocks_already_written_stay_written() {
    let (path, scene) = teapot();
    let tracer = scene.tracer(Backend::Native).unwrap();
    let rays = mixed_rays(&scene);
    let bytes = npy::write_rays(&rays);
    let header = bytes.len() - rays.len() * 32;
    // The header's count, but the data stops 5 rows into the second block.
    let cut = bytes[..header + (BLOCK + 5) * 32].to_vec();
    let dir = tempfile::tempdir().unwrap();
    for out in ["-", "h.npy"] {
        let target = dir.path().join(out);
        let o_arg = if out == "-" { "-" } else { s(&target) };
        let data = cut.clone();
        let o = trace_piped(&path, o_arg, &["--threads", "2"], move |w| {
            w.write_all(&data)
        });
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{e}");
        assert!(
            e.contains("standard input") && e.contains("data bytes"),
            "{e}"
        );
        if out == "-" {
            let whole = npy::write_hits(&tracer.trace(&rays, &TraceOptions::default()));
            let hh = npy::hits_header(rays.len() as u64).len();
            assert_eq!(o.stdout.len(), hh + BLOCK * 16, "the header and one block");
            assert!(
                o.stdout[..] == whole[..hh + BLOCK * 16],
                "that block's bits"
            );
        } else {
            assert!(!target.exists(), "no partial file");
            assert_eq!(entries(dir.path()), 0, "no temporary");
        }
    }
}

/// A write that fails (a full disk: /dev/full) is exit 1, naming the output.
#[test]
fn a_full_disk_is_exit_1_naming_the_output() {
    let (path, scene) = teapot();
    let dir = tempfile::tempdir().unwrap();
    let rays =
        packtrace::rays::make_rays(&scene, RayKind::RandomHit, 50_000, 2, (1, 1), 1).unwrap();
    let rp = write_rays(dir.path(), "r.npy", &rays);
    let o = run(&["trace", s(&path), "--rays", s(&rp), "-o", "/dev/full"]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("/dev/full") && e.contains("cannot write"), "{e}");
}

/// SIGTERM while rays are still coming: exit 130, the temporary removed, no target.
#[test]
fn sigterm_mid_stream_removes_the_temporary() {
    let (path, scene) = teapot();
    let rays = mixed_rays(&scene);
    let bytes = npy::write_rays(&rays);
    let dir = tempfile::tempdir().unwrap();
    let target = dir.path().join("h.npy");
    let mut child = bin()
        .args([
            "trace",
            s(&path),
            "--steps",
            "12",
            "--rays",
            "-",
            "-o",
            s(&target),
        ])
        .stdin(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    // One block and a bit, then the stream stalls (the pipe stays open).
    stdin.write_all(&bytes[..bytes.len() / 2]).unwrap();
    let mut seen_tmp = false;
    for _ in 0..100 {
        std::thread::sleep(std::time::Duration::from_millis(50));
        seen_tmp = std::fs::read_dir(dir.path())
            .unwrap()
            .any(|e| e.unwrap().file_name().to_string_lossy().contains(".tmp-"));
        if seen_tmp {
            break;
        }
    }
    assert!(seen_tmp, "the temporary is being written");
    std::thread::sleep(std::time::Duration::from_millis(200));
    let _ = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let o = child.wait_with_output().unwrap();
    drop(stdin);
    assert_eq!(o.status.code(), Some(130), "{}", stderr(&o));
    assert!(stderr(&o).contains("no output written"), "{}", stderr(&o));
    assert_eq!(entries(dir.path()), 0, "nothing left");
}

/// Peak memory does not grow with the ray count: 4 M rays (128 MB) piped through hold no
/// more than 1 M do, within a few blocks, and far less than the 48 bytes a ray of holding
/// them all (192 MB).
#[test]
fn memory_does_not_grow_with_the_ray_count() {
    let (path, _) = teapot();
    let peak = |n: usize| -> f64 {
        let feed = move |stdin: &mut std::process::ChildStdin| -> std::io::Result<()> {
            stdin.write_all(&npy::header("'<f4'", &format!("({n}, 8)")))?;
            // Rays at the teapot from a ring around it, generated as they are sent.
            let mut rows = Vec::with_capacity(4096 * 32);
            for start in (0..n).step_by(4096) {
                rows.clear();
                for i in start..(start + 4096).min(n) {
                    let a = i as f32 * 0.001;
                    let o = [5.0 * a.cos(), 1.5, 5.0 * a.sin()];
                    for v in [
                        o[0],
                        o[1],
                        o[2],
                        -o[0],
                        -0.2 * o[1],
                        -o[2],
                        0.0,
                        f32::INFINITY,
                    ] {
                        rows.extend_from_slice(&v.to_le_bytes());
                    }
                }
                stdin.write_all(&rows)?;
            }
            Ok(())
        };
        let o = trace_piped(&path, "/dev/null", &["--json", "--threads", "2"], feed);
        assert!(o.status.success(), "{}", stderr(&o));
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(j["rays"], n);
        assert!(
            j["hits"].as_u64().unwrap() > n as u64 / 2,
            "the rays hit: {j}"
        );
        j["peak_resident_mb"].as_f64().unwrap()
    };
    let (small, large) = (peak(1 << 20), peak(1 << 22));
    assert!(
        large < small + 16.0,
        "1 M rays {small} MB, 4 M rays {large} MB"
    );
    assert!(large < 120.0, "4 M rays {large} MB");
}
