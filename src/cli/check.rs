//! `packtrace check`: native against Embree on the same rays.

use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct CheckArgs {
    /// Scene file (.toml) or mesh (.obj).
    pub input: PathBuf,
    /// Rays to check (default: primary, random and edge sets made from the scene).
    #[arg(long, value_name = "RAYS.npy")]
    pub rays: Option<PathBuf>,
    /// Print one JSON object per ray set.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub load: super::LoadArgs,
}

#[cfg(not(feature = "embree"))]
pub fn run(_a: CheckArgs) -> Result<(), super::CliError> {
    Err(super::CliError::input("`check` needs the Embree backend: build with `--features embree` after scripts/setup-embree"))
}
