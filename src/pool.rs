//! Thread pools: every parallel phase of a call (load, orientation votes, refinement, BVH
//! build, trace, render) runs on the pool [`with_threads`] gives it, so `--threads N` bounds
//! the whole command and not only its trace.
//!
//! Invariant: one pool per thread count for the life of the process, made on first use and
//! kept, so a driver that is called again (the Python module, `bench`) builds no pool inside
//! its timer.

use rayon::{ThreadPool, ThreadPoolBuilder};
use std::sync::{Arc, Mutex, OnceLock};

/// Runs `f` on a pool of `threads` threads, and with it every rayon call `f` makes.
///
/// `threads == 0` runs `f` where it is called: on rayon's global pool (all cores), or on the
/// pool of an enclosing `with_threads`. So does a count equal to the current pool's. If no
/// pool of that size can start, `f` runs where it is called.
///
/// ```
/// let n = packtrace::with_threads(1, rayon::current_num_threads);
/// assert_eq!(n, 1);
/// // Nested calls with 0 keep the enclosing pool.
/// assert_eq!(packtrace::with_threads(1, || packtrace::with_threads(0, rayon::current_num_threads)), 1);
/// ```
pub fn with_threads<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    if threads == 0 || threads == rayon::current_num_threads() {
        return f();
    }
    match pool(threads) {
        Some(p) => p.install(f),
        None => f(),
    }
}

/// The process's pools, by thread count.
type Pools = Mutex<Vec<(usize, Arc<ThreadPool>)>>;

/// The process's pool of `threads` threads, made on first use.
fn pool(threads: usize) -> Option<Arc<ThreadPool>> {
    static POOLS: OnceLock<Pools> = OnceLock::new();
    let mut pools = POOLS
        .get_or_init(Mutex::default)
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    if let Some((_, p)) = pools.iter().find(|(n, _)| *n == threads) {
        return Some(p.clone());
    }
    let p = Arc::new(ThreadPoolBuilder::new().num_threads(threads).build().ok()?);
    pools.push((threads, p.clone()));
    Some(p)
}

/// The process's user + system CPU time so far, in seconds (`getrusage(RUSAGE_SELF)`), or
/// `None` where the call fails. Over the wall time it is the number of cores a command kept
/// busy: `--threads 1` must stay near 1.
pub fn cpu_seconds() -> Option<f64> {
    // SAFETY: `getrusage` writes one `rusage` into the zeroed struct it is handed and reads
    // nothing else; RUSAGE_SELF is a valid `who`.
    let (rc, u) = unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        (libc::getrusage(libc::RUSAGE_SELF, &mut u), u)
    };
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    (rc == 0).then(|| secs(u.ru_utime) + secs(u.ru_stime))
}

/// The process's peak resident memory so far, in bytes: the kernel's high-water mark of
/// its address space (`VmHWM` of `/proc/self/status`), or else `getrusage`'s
/// `ru_maxrss`; 0 where neither is there. The high-water mark starts afresh at `exec`, where
/// `ru_maxrss` keeps the parent's peak when it was started by fork (a 200 MB Python
/// process makes every child's `ru_maxrss` at least 200 MB). The kernel folds each
/// thread's page counts into it now and then, so two reads can go down by a few hundred
/// KB; the value returned is the highest read so far, so it never falls.
pub fn peak_resident_bytes() -> u64 {
    static HIGHEST: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let now = read_peak_resident();
    HIGHEST
        .fetch_max(now, std::sync::atomic::Ordering::Relaxed)
        .max(now)
}

fn read_peak_resident() -> u64 {
    let hwm = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
            let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
            Some(kb * 1024)
        });
    if let Some(b) = hwm {
        return b;
    }
    // SAFETY: as in `cpu_seconds`: one `rusage` written into a zeroed struct.
    let (rc, u) = unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        (libc::getrusage(libc::RUSAGE_SELF, &mut u), u)
    };
    if rc == 0 {
        u.ru_maxrss.max(0) as u64 * 1024
    } else {
        0
    }
}
