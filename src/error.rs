//! Typed errors. Every error that concerns a file names it.

use std::path::{Path, PathBuf};

/// The error type of the uvtrack library.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The operating system refused a read or a write.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file was read but its content is malformed or unsupported.
    #[error("{}: {msg}", path.display())]
    Format { path: PathBuf, msg: String },
    /// Inputs that are individually valid but do not fit together, or bad parameters.
    #[error("{0}")]
    Invalid(String),
}

/// Result alias with the library's error.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// An I/O error concerning `path`.
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.as_ref().to_path_buf(),
            source,
        }
    }

    /// A malformed-content error concerning `path`.
    pub fn format(path: impl AsRef<Path>, msg: impl Into<String>) -> Self {
        Error::Format {
            path: path.as_ref().to_path_buf(),
            msg: msg.into(),
        }
    }

    /// An error about inputs or parameters that is not tied to one file.
    pub fn invalid(msg: impl Into<String>) -> Self {
        Error::Invalid(msg.into())
    }
}
