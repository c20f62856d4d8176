//! The scene layer's one error type: what went wrong, in which file, at which line:column.

use std::fmt;
use std::path::{Path, PathBuf};

/// A scene-loading error. Displayed as `FILE:LINE:COL: MESSAGE` (line and column 1-based,
/// omitted where the error has no position, e.g. an unreadable file).
#[derive(Debug, Clone, PartialEq)]
pub struct SceneError {
    pub file: PathBuf,
    pub pos: Option<(usize, usize)>,
    pub msg: String,
    /// When a file could not be read: the I/O error's kind, its OS error number and the
    /// file that could not be read (the scene's own, or one it names), so that callers
    /// (Python's `FileNotFoundError`) can tell a missing file from a bad one.
    pub io: Option<Box<IoCause>>,
}

/// Why a file could not be read.
#[derive(Debug, Clone, PartialEq)]
pub struct IoCause {
    pub kind: std::io::ErrorKind,
    pub errno: Option<i32>,
    /// The operating system's words for it ("No such file or directory").
    pub what: String,
    pub file: PathBuf,
}

impl SceneError {
    pub fn new(file: &Path, pos: Option<(usize, usize)>, msg: impl Into<String>) -> Self {
        Self {
            file: file.to_path_buf(),
            pos,
            msg: msg.into(),
            io: None,
        }
    }

    /// This error, caused by `e` while reading `file`.
    pub fn with_io(mut self, e: &std::io::Error, file: &Path) -> Self {
        let text = e.to_string();
        let what = match text.find(" (os error") {
            Some(at) => text[..at].to_string(),
            None => text,
        };
        self.io = Some(Box::new(IoCause {
            kind: e.kind(),
            errno: e.raw_os_error(),
            what,
            file: file.to_path_buf(),
        }));
        self
    }

    /// An error at byte offset `at` of `text`.
    pub fn at(file: &Path, text: &str, at: usize, msg: impl Into<String>) -> Self {
        Self::new(file, Some(line_col(text, at)), msg)
    }
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.pos {
            Some((l, c)) => write!(f, "{}:{}:{}: {}", self.file.display(), l, c, self.msg),
            None => write!(f, "{}: {}", self.file.display(), self.msg),
        }
    }
}

impl std::error::Error for SceneError {}

/// 1-based line and column (in characters) of byte offset `at`.
pub fn line_col(text: &str, at: usize) -> (usize, usize) {
    let at = at.min(text.len());
    let before = &text[..text.floor_char_boundary(at)];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |s| s.chars().count()) + 1;
    (line, col)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_col_counts_from_one() {
        let t = "ab\ncdé\nx";
        assert_eq!(line_col(t, 0), (1, 1));
        assert_eq!(line_col(t, 4), (2, 2));
        assert_eq!(line_col(t, t.len() - 1), (3, 1));
    }
}
