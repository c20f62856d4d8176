//! Where outputs go, and how they get there whole.
//!
//! - `-` is standard output, written straight.
//! - A path that is (or resolves to) anything but a regular file — a character device such
//!   as `/dev/stdout` or `/dev/null`, a FIFO, a socket — or that resolves into `/dev` or
//!   `/proc`, is written straight: there is no file to replace.
//! - Anything else is a regular file, new or existing: its symlinks are resolved first (the
//!   link stays a link and its target gets the data), the bytes go to a temporary beside
//!   the resolved target, and a rename puts the complete file in place.
//!
//! An interrupt (SIGINT, SIGTERM, SIGHUP; see [`install_interrupt_cleanup`]) removes the
//! temporaries being written and says truthfully what it leaves: the rename of a write and
//! its bookkeeping happen under one lock, so the handler sees either the temporary (and
//! removes it) or the finished file (and names it).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Writes in flight (temporaries) and outputs already complete, for the interrupt handler.
struct Ledger {
    pending: Vec<PathBuf>,
    done: Vec<PathBuf>,
}

static LEDGER: Mutex<Ledger> = Mutex::new(Ledger {
    pending: Vec::new(),
    done: Vec::new(),
});

/// The message an interrupt prints, from what the ledger holds then.
fn interrupt_message(l: &Ledger) -> String {
    let names = |v: &[PathBuf]| {
        v.iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    };
    match (l.done.is_empty(), l.pending.is_empty()) {
        (true, _) => "interrupted: no output written".to_string(),
        (false, true) => format!("interrupted after writing {}", names(&l.done)),
        (false, false) => format!(
            "interrupted: {} written; the output in progress was discarded",
            names(&l.done)
        ),
    }
}

/// On SIGINT, SIGTERM or SIGHUP: remove every temporary being written, say what was written
/// (if anything), and exit with status 130. A target is only ever replaced by the rename of
/// a complete file, so an interrupt never leaves a partial one.
pub fn install_interrupt_cleanup() {
    let _ = ctrlc::set_handler(|| {
        let msg = match LEDGER.lock() {
            Ok(l) => {
                for f in &l.pending {
                    let _ = std::fs::remove_file(f);
                }
                interrupt_message(&l)
            }
            Err(_) => "interrupted".to_string(),
        };
        eprintln!("{msg}");
        std::process::exit(130);
    });
}

/// How an output path is written.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Target {
    /// `-`: standard output.
    Stdout,
    /// Not a regular file (device, FIFO, socket, or under /dev or /proc): written straight.
    Direct(PathBuf),
    /// A regular file (new or existing), symlinks resolved: temporary beside it, then rename.
    Replace(PathBuf),
}

/// Follows `p`'s symlinks as far as they go, even to a target that does not exist yet (a
/// dangling link gets its target created).
fn resolve_links(p: &Path) -> PathBuf {
    let mut cur = p.to_path_buf();
    for _ in 0..40 {
        match std::fs::read_link(&cur) {
            Ok(next) => {
                cur = match cur.parent() {
                    Some(dir) if next.is_relative() => dir.join(next),
                    _ => next,
                };
            }
            Err(_) => break,
        }
    }
    cur
}

/// Where and how `path` is written.
pub fn target(path: &Path) -> Target {
    // The process's own standard output, however it is spelled: fd 1, never a reopen.
    if ["-", "/dev/stdout", "/dev/fd/1", "/proc/self/fd/1"]
        .iter()
        .any(|s| path.as_os_str() == *s)
    {
        return Target::Stdout;
    }
    let resolved = resolve_links(path);
    let special = |p: &Path| p.starts_with("/dev") || p.starts_with("/proc");
    match std::fs::metadata(&resolved) {
        Ok(m) if !m.is_file() && !m.is_dir() => Target::Direct(path.to_path_buf()),
        _ if special(&resolved) || special(path) => Target::Direct(path.to_path_buf()),
        _ => Target::Replace(resolved),
    }
}

/// `DIR/.NAME.tmp-PID` beside the target (same filesystem, so the rename is atomic).
pub fn temp_beside(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let tmp = format!(".{name}.tmp-{}", std::process::id());
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.join(tmp),
        _ => PathBuf::from(tmp),
    }
}

/// Writes an output through `write`, which streams into the writer it is given (buffered).
/// Errors name `path`.
pub fn write_with(
    path: &Path,
    write: impl FnOnce(&mut (dyn Write + Send)) -> std::io::Result<()>,
) -> Result<(), String> {
    let fail = |e: std::io::Error| format!("{}: cannot write: {e}", path.display());
    match target(path) {
        Target::Stdout => {
            let mut w = std::io::BufWriter::with_capacity(1 << 20, std::io::stdout());
            write(&mut w).and_then(|()| w.flush()).map_err(fail)
        }
        Target::Direct(p) => {
            let f = std::fs::OpenOptions::new()
                .write(true)
                .open(&p)
                .map_err(fail)?;
            let mut w = std::io::BufWriter::with_capacity(1 << 20, f);
            write(&mut w).and_then(|()| w.flush()).map_err(fail)
        }
        Target::Replace(p) => replace(&p, path, write),
    }
}

/// Temporary beside `p`, filled by `write`, renamed over `p` under the ledger's lock.
fn replace(
    p: &Path,
    shown: &Path,
    write: impl FnOnce(&mut (dyn Write + Send)) -> std::io::Result<()>,
) -> Result<(), String> {
    let tmp = temp_beside(p);
    if let Ok(mut l) = LEDGER.lock() {
        l.pending.push(tmp.clone());
    }
    let filled = std::fs::File::create(&tmp).and_then(|f| {
        let mut w = std::io::BufWriter::with_capacity(1 << 20, f);
        write(&mut w)?;
        w.flush()
    });
    let mut l = LEDGER.lock().unwrap_or_else(|e| e.into_inner());
    let res = match filled {
        Ok(()) => std::fs::rename(&tmp, p).map_err(|e| {
            format!(
                "{}: cannot move the finished file into place: {e}",
                shown.display()
            )
        }),
        Err(e) => Err(format!("{}: cannot write: {e}", shown.display())),
    };
    if res.is_err() {
        let _ = std::fs::remove_file(&tmp);
    } else {
        l.done.push(shown.to_path_buf());
    }
    l.pending.retain(|f| f != &tmp);
    res
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_follow_the_kind_of_file() {
        assert_eq!(target(Path::new("-")), Target::Stdout);
        assert_eq!(target(Path::new("/dev/stdout")), Target::Stdout);
        assert_eq!(
            target(Path::new("/dev/null")),
            Target::Direct("/dev/null".into())
        );
        let dir = tempfile::tempdir().unwrap();
        let real = dir.path().join("real.npy");
        assert_eq!(target(&real), Target::Replace(real.clone()));
        let link = dir.path().join("link.npy");
        std::os::unix::fs::symlink("real.npy", &link).unwrap();
        assert_eq!(
            target(&link),
            Target::Replace(real.clone()),
            "dangling link"
        );
        std::fs::write(&real, b"x").unwrap();
        assert_eq!(target(&link), Target::Replace(real));
    }

    #[test]
    fn a_link_stays_a_link_and_its_target_gets_the_bytes() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("real")).unwrap();
        let real = dir.path().join("real/target.bin");
        std::fs::write(&real, b"old").unwrap();
        let link = dir.path().join("link.bin");
        std::os::unix::fs::symlink("real/target.bin", &link).unwrap();
        write_with(&link, |w| w.write_all(b"new bytes")).unwrap();
        assert!(std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(std::fs::read(&real).unwrap(), b"new bytes");
        let left: Vec<_> = std::fs::read_dir(dir.path().join("real"))
            .unwrap()
            .collect();
        assert_eq!(left.len(), 1, "no temporary left beside the target");
    }

    #[test]
    fn interrupt_messages_say_what_is_true() {
        let l = |done: &[&str], pending: &[&str]| Ledger {
            done: done.iter().map(PathBuf::from).collect(),
            pending: pending.iter().map(PathBuf::from).collect(),
        };
        assert_eq!(
            interrupt_message(&l(&[], &[".a.tmp"])),
            "interrupted: no output written"
        );
        assert_eq!(
            interrupt_message(&l(&["a.png"], &[])),
            "interrupted after writing a.png"
        );
        assert!(interrupt_message(&l(&["a.csv"], &[".b.tmp"])).contains("a.csv written"));
    }
}
