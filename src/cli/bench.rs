//! `packtrace bench`: throughput per ray kind and backend.

use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Scenes (.toml) or meshes (.obj); default scenes/teapot.toml.
    pub scenes: Vec<PathBuf>,
}

pub fn run(_a: BenchArgs) -> Result<(), super::CliError> {
    Err(super::CliError::input("bench: not built yet"))
}
