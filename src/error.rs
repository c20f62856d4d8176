//! The front door's one error type: what a [`crate::Scene`], [`crate::Tracer`] or
//! [`crate::read_rays`] call refuses, each message naming the file and, for scenes, the
//! line:column and the fix.

use crate::scene::SceneError;

/// An error of the library's front door.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A scene or mesh that cannot be read or does not parse; it carries the file and,
    /// where there is one, the 1-based line and column.
    #[error("{0}")]
    Scene(#[from] SceneError),
    /// Input the library refuses: a ray file, an option out of range, a mesh the BVH
    /// cannot be built over.
    #[error("{0}")]
    Input(String),
    /// A backend that failed at run time (Embree could not make its device or scene), or a
    /// backend this build lacks.
    #[error("{0}")]
    Backend(String),
    /// An output that could not be written (a full disk, a closed pipe); it names the
    /// file.
    #[error("{0}")]
    Output(String),
}

impl Error {
    /// Whether the error is the caller's input (the command line's exit status 2) rather
    /// than a failure at run time (exit status 1).
    pub fn is_input(&self) -> bool {
        !matches!(self, Error::Backend(_) | Error::Output(_))
    }
}
