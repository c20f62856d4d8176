//! `--threads N` bounds every phase of a command: load, orientation votes, BVH build and
//! trace or render run in one pool of N threads. Measured as the process sees it: the
//! command's user + system CPU time (`cpu_seconds`, from getrusage) over its wall time.

mod common;
use common::*;

/// The tests of this file run one at a time: two at once would share the machine's cores,
/// and a `--threads 2` run beside another could keep fewer than one busy.
static ALONE: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The JSON summary of a command that succeeded.
fn json_of(args: &[&str]) -> serde_json::Value {
    let o = run(args);
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("one JSON object")
}

/// Cores kept busy: CPU time over wall time of the whole command.
fn cores(j: &serde_json::Value) -> f64 {
    let cpu = j["cpu_seconds"].as_f64().expect("cpu_seconds");
    cpu / j["seconds"].as_f64().expect("seconds")
}

#[test]
fn one_thread_trace_of_a_million_triangles_keeps_one_core_busy() {
    let _alone = ALONE.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let teapot = scenes_dir().join("teapot.toml");
    let (rays, hits) = (dir.path().join("r.npy"), dir.path().join("h.npy"));
    let p = |p: &std::path::Path| p.to_str().unwrap().to_string();
    let r = run(&[
        "rays",
        "random-hit",
        &p(&teapot),
        "-o",
        &p(&rays),
        "-n",
        "2000",
        "-q",
    ]);
    assert!(r.status.success());
    // --steps 125: 1 M triangles, so the build is most of the command (about 0.5-1 s).
    let trace = |threads: &str| {
        let (t, r, h) = (p(&teapot), p(&rays), p(&hits));
        let args = [
            "trace",
            &t,
            "--rays",
            &r,
            "-o",
            &h,
            "--steps",
            "125",
            "--threads",
            threads,
        ];
        json_of(&[&args[..], &["--json"]].concat())
    };
    let j = trace("1");
    assert!(j["triangles"].as_u64().unwrap() > 990_000, "{j}");
    let c = cores(&j);
    assert!(c <= 1.1, "trace --threads 1 kept {c:.2} cores busy: {j}");
    // The measurement can fail: before the build ran in the command's pool this command
    // kept 1.28-1.29 cores busy (`/usr/bin/time %P` on a 2-core machine). A check that
    // `--threads 2` keeps more than one busy is not made: on a loaded machine (CI beside
    // other work) a two-thread process can get less than a core.
}

#[test]
fn one_thread_render_keeps_one_core_busy() {
    let _alone = ALONE.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("i.png");
    let j = json_of(&[
        "render",
        scenes_dir().join("recursive.toml").to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--width",
        "320",
        "--height",
        "240",
        "--steps",
        "64",
        "--threads",
        "1",
        "--json",
    ]);
    let c = cores(&j);
    assert!(c <= 1.1, "render --threads 1 kept {c:.2} cores busy: {j}");
}
