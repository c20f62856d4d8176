//! With the `embree` feature: finds libembree4 (EMBREE_DIR, then third_party/embree/lib as
//! scripts/setup-embree leaves it, then the system) and emits its link path and an rpath, so
//! test and bench binaries run without LD_LIBRARY_PATH. Without the feature: nothing.

use std::path::{Path, PathBuf};

fn has_lib(dir: &Path) -> bool {
    dir.join("libembree4.so").exists()
}

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=EMBREE_DIR");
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
