use clap::Parser;
use packtrace::cli::{run, Cli};
use std::process::ExitCode;
/// mimalloc keeps freed memory for reuse: the BVH build and the per-queue buffers then stop
/// paying a page fault per fresh page (1 M-triangle build: -15-20 %).
#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", e.msg);
            ExitCode::from(e.code)
        }
    }
}
