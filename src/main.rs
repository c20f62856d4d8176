use clap::Parser;
use packtrace::cli::{run, Cli, Command};
use std::process::ExitCode;
/// mimalloc keeps freed memory for reuse: the BVH build and the per-queue buffers then stop
/// paying a page fault per fresh page (1 M-triangle build: -15-20 %).
#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// mimalloc's `mi_option_purge_delay`, by the name its own bindings give it (Microsoft's
/// `mimalloc` crate, whose `sys` is generated from `mimalloc.h`); the test below checks it
/// by its default in `options.c`, 1000 ms.
const PURGE_DELAY: mimalloc::sys::mi_option_t = mimalloc::sys::mi_option_purge_delay;

/// Makes mimalloc hand freed pages back to the system at once rather than a second later, for
/// the commands whose peak is the BVH build (`trace`, `check`): the build's phases free and
/// allocate hundreds of MB in quick succession, and the pages that the freed ones would
/// have been reused for are still resident when the next phase faults in new ones. `trace
/// --threads 1` of the 4.2 M-triangle teapot OBJ with 2 M camera rays, 5 runs each: peak
/// 633 -> 484 MiB (medians), wall 0.94-1.23x of before. `render` keeps the delay: its
/// queues come and go, and at once it took 1.10x the wall time (recursive scene, 720p).
fn purge_at_once() {
    // SAFETY: `mi_option_set` takes any option and value (unknown ones are ignored); it
    // only stores the value, read by mimalloc when it next schedules a purge.
    unsafe { mimalloc::sys::mi_option_set(PURGE_DELAY, 0) };
    // SAFETY: as above; a read of the stored value.
    debug_assert_eq!(unsafe { mimalloc::sys::mi_option_get(PURGE_DELAY) }, 0);
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if matches!(cli.cmd, Command::Trace(_) | Command::Check(_)) {
        purge_at_once();
    }
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", e.msg);
            ExitCode::from(e.code)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `PURGE_DELAY` is the purge delay: its default is 1000 (ms), and setting it sticks.
    #[test]
    fn purge_delay_is_the_option_it_names() {
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_some() {
            return; // the environment chose the value
        }
        // SAFETY: a read of an option's stored value.
        assert_eq!(unsafe { mimalloc::sys::mi_option_get(PURGE_DELAY) }, 1000);
        purge_at_once();
        // SAFETY: as above.
        assert_eq!(unsafe { mimalloc::sys::mi_option_get(PURGE_DELAY) }, 0);
    }
}
