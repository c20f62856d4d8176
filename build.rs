//! Records the git commit of the checkout (if any) for `bench --json`. With the `embree`
//! feature: finds libembree4 (EMBREE_DIR, then third_party/embree/lib as scripts/setup-embree
//! leaves it, then the system) and emits its link path and an rpath, so test and bench
//! binaries run without LD_LIBRARY_PATH. The rpath is the absolute path of that folder: a
//! binary copied elsewhere finds Embree through it as long as the folder stays (README,
//! "Portable builds").

use std::path::{Path, PathBuf};

fn has_lib(dir: &Path) -> bool {
    dir.join("libembree4.so").exists()
}

/// `PACKTRACE_GIT_COMMIT`: the checkout's HEAD commit, when there is a checkout and git.
fn git_commit() {
    println!("cargo:rerun-if-changed=.git/HEAD");
    println!("cargo:rerun-if-changed=.git/refs/heads");
    let out = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output();
    if let Ok(o) = out {
        let c = String::from_utf8_lossy(&o.stdout).trim().to_string();
        if o.status.success() && c.len() == 40 {
            println!("cargo:rustc-env=PACKTRACE_GIT_COMMIT={c}");
        }
    }
}

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=EMBREE_DIR");
    git_commit();
    if std::env::var_os("CARGO_FEATURE_EMBREE").is_none() {
        return;
    }
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap());
    let local = root.join("third_party/embree/lib");
    println!("cargo:rerun-if-changed={}", local.display());
    let mut candidates = Vec::new();
    if let Some(d) = std::env::var_os("EMBREE_DIR") {
        let d = PathBuf::from(d);
        candidates.push(d.join("lib"));
        candidates.push(d);
    }
    candidates.push(local);
    for sys in [
        "/usr/local/lib",
        "/usr/lib/x86_64-linux-gnu",
        "/usr/lib",
        "/usr/lib64",
    ] {
        candidates.push(PathBuf::from(sys));
    }
    match candidates.into_iter().find(|d| has_lib(d)) {
        Some(dir) => {
            println!("cargo:rustc-link-search=native={}", dir.display());
            println!("cargo:rustc-link-arg=-Wl,-rpath,{}", dir.display());
        }
        None => panic!(
            "the `embree` feature needs libembree4.so: run scripts/setup-embree (it unpacks Embree 4.4 \
             into third_party/embree/lib), or set EMBREE_DIR to a folder holding lib/libembree4.so"
        ),
    }
}
