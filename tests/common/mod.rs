//! Helpers shared by the integration tests.
#![allow(dead_code)]

use glam::Vec3;
use packtrace::geometry::mesh::{write_obj, TriMesh};
use packtrace::math::rng::SplitMix;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Cases per property test: `PROPTEST_CASES`, or 256 (the normal suite).
pub fn cases() -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(256)
}

/// The property tests' seed: `PROPTEST_SEED=random`, `PROPTEST_SEED=N`, or `default`, so
/// that CI is reproducible.
pub fn seed(default: u64) -> proptest::test_runner::RngSeed {
    use proptest::test_runner::RngSeed;
    match std::env::var("PROPTEST_SEED").ok().as_deref() {
        Some("random") => RngSeed::Random,
        Some(n) => RngSeed::Fixed(n.parse().expect("PROPTEST_SEED: a number or 'random'")),
        None => RngSeed::Fixed(default),
    }
}

pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_packtrace"))
}

pub fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("run packtrace")
}

/// Runs the binary with `args`, `feed` writing its standard input on a thread of its own
/// (the pipe closes when it returns); its output captured.
pub fn run_fed(
    args: &[&str],
    feed: impl FnOnce(&mut std::process::ChildStdin) -> std::io::Result<()> + Send + 'static,
) -> Output {
    use std::process::Stdio;
    let mut child = bin()
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run packtrace");
    let mut stdin = child.stdin.take().expect("a piped stdin");
    let feeder = std::thread::spawn(move || feed(&mut stdin));
    let o = child.wait_with_output().expect("wait for packtrace");
    feeder
        .join()
        .expect("the feeder does not panic")
        .expect("stdin is fed");
    o
}

pub fn scenes_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes")
}

/// Every shipped scene file.
pub fn shipped_scenes() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(scenes_dir())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    v.sort();
    assert!(v.len() >= 3, "scenes/ must ship at least three scenes");
    v
}

/// A random triangle soup as OBJ text (`n` triangles in a 10-unit box).
pub fn soup_obj(n: usize, seed: u64) -> String {
    let mut r = SplitMix(seed);
    let mut m = TriMesh::default();
    for i in 0..n as u32 {
        let c = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 10.0;
        for _ in 0..3 {
            m.positions
                .push(c + (Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5) * 0.8);
            m.normals.push(Vec3::Z);
        }
        m.tris.push([3 * i, 3 * i + 1, 3 * i + 2]);
    }
    write_obj(&m)
}

/// A plain welded OBJ mesh: a bumpy closed torus of `n × m` quads.
pub fn torus_obj(n: u32, m: u32) -> String {
    use std::fmt::Write;
    let mut s = String::from("# torus\n");
    for i in 0..n {
        for j in 0..m {
            let (a, b) = (
                i as f32 / n as f32 * std::f32::consts::TAU,
                j as f32 / m as f32 * std::f32::consts::TAU,
            );
            let r = 0.6 + 0.05 * (5.0 * a).sin() * (3.0 * b).cos();
            let _ = writeln!(
                s,
                "v {} {} {}",
                (2.0 + r * b.cos()) * a.cos(),
                r * b.sin(),
                (2.0 + r * b.cos()) * a.sin()
            );
        }
    }
    for i in 0..n {
        for j in 0..m {
            let id = |i: u32, j: u32| (i % n) * m + (j % m) + 1;
            let _ = writeln!(
                s,
                "f {} {} {} {}",
                id(i, j),
                id(i, j + 1),
                id(i + 1, j + 1),
                id(i + 1, j)
            );
        }
    }
    s
}
