use clap::Parser;
use packtrace::cli::{run, Cli, Command};
use packtrace::Backend;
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

/// Whether the command's memory is ours alone to place: every command but `bench` (which
/// times Embree beside us in one process) and `trace` or `render` on Embree's backend (whose
/// allocator asks for huge pages to run at its best).
fn pages_are_ours(cmd: &Command) -> bool {
    match cmd {
        Command::Bench(_) => false,
        Command::Trace(a) => a.backend == Backend::Native,
        Command::Render(a) => a.backend == Backend::Native,
        Command::Export(_) | Command::Rays(_) | Command::Check(_) => true,
    }
}

/// Turns transparent huge pages off for this process, or back to the system's policy
/// (`prctl(PR_SET_THP_DISABLE)`, the kernel's documented switch; mimalloc asks for huge
/// pages with `madvise` on its arenas). A 2 MiB page is faulted in and zeroed whole on its
/// first touch, and on a machine whose memory is fragmented the kernel compacts memory to
/// find one first: that was the build's system time. `trace --threads 1`, pinned, huge
/// pages / 4 KiB pages: peak resident of a one-triangle OBJ 13.9 → 10.3 MB, 262 k
/// triangles 46.5 → 37.6 MB, 1 M 129 → 115 MB; the 1 M build 0.57-0.87 → 0.41-0.62 s;
/// tracing rates unchanged (docs/PERFORMANCE.md, "Huge pages"). It is off before anything
/// is allocated ([`SMALL_PAGES_FIRST`]): a page faulted in huge keeps its size for the
/// whole run (the runtime's first allocations took two huge pages, 4 MB of the
/// one-triangle peak, when this ran first thing in `main`).
fn small_pages(on: bool) {
    // SAFETY: PR_SET_THP_DISABLE takes integer arguments only and sets or clears a flag of
    // this process's memory map; no memory is touched. A failure (an old kernel) leaves
    // the system's policy in place, which is harmless.
    #[cfg(target_os = "linux")]
    unsafe {
        libc::prctl(libc::PR_SET_THP_DISABLE, libc::c_ulong::from(on), 0, 0, 0)
    };
    #[cfg(not(target_os = "linux"))]
    let _ = on;
}

extern "C" fn small_pages_first() {
    small_pages(true);
}

/// [`small_pages`] as a process constructor of priority 100: the loader runs
/// `.init_array.00100` before mimalloc's own constructor (priority 101), which starts its
/// first arena, and before the runtime's first allocation.
#[cfg(target_os = "linux")]
#[used]
#[link_section = ".init_array.00100"]
static SMALL_PAGES_FIRST: extern "C" fn() = small_pages_first;

fn main() -> ExitCode {
    let cli = Cli::parse();
    if !pages_are_ours(&cli.cmd) {
        small_pages(false);
    }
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

    /// Whether the kernel lets this process have transparent huge pages (`THP_enabled` of
    /// /proc/self/status; `None` on kernels that do not say).
    fn huge_pages_allowed() -> Option<bool> {
        let status = std::fs::read_to_string("/proc/self/status").ok()?;
        let line = status
            .lines()
            .find_map(|l| l.strip_prefix("THP_enabled:"))?;
        Some(line.trim() == "1")
    }

    /// The constructor turned huge pages off before `main` (and before any test ran), and
    /// `small_pages` switches them.
    #[test]
    fn huge_pages_are_off_from_the_start() {
        let Some(allowed) = huge_pages_allowed() else {
            return;
        };
        assert!(!allowed, "SMALL_PAGES_FIRST did not run before the tests");
        small_pages(false);
        // (The system's own setting may still say never.)
        small_pages(true);
        assert_eq!(huge_pages_allowed(), Some(false));
    }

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
