//! The one error type of the core library.
//!
//! Bad input fails before any work starts, with the offending value in the
//! message. A pixel that cannot be solved is data (NaN, `mask = false`), not an
//! error.

use std::path::PathBuf;

/// Everything that can go wrong in `photoform`.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An array or image has the wrong shape or size.
    #[error("{what}: expected {expected}, got {got}")]
    Shape {
        /// Which input (named as in the API: `images`, `lights`, `mask` ...).
        what: String,
        /// What was expected, in words.
        expected: String,
        /// What was given.
        got: String,
    },
    /// The light directions or intensities are unusable.
    #[error("lights: {0}")]
    Lights(String),
    /// A parameter value is out of its domain.
    #[error("{name}: {message}")]
    Parameter {
        /// The parameter's name.
        name: String,
        /// What is wrong with it.
        message: String,
    },
    /// A dataset folder is not in a layout we can read, or is inconsistent.
    #[error("{}: {message}", path.display())]
    Dataset {
        /// The dataset folder or file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A file could not be decoded or has content we cannot use.
    #[error("{}: {message}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A file could not be opened, read or written.
    #[error("{}: {}", path.display(), io_text(source))]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// Nothing usable is left (an empty mask, no valid pixel).
    #[error("{0}")]
    Empty(String),
    /// An array has a sample type the function does not take.
    #[error("{what}: {message}")]
    DType {
        /// The input (named as in the API).
        what: String,
        /// The type and what was expected.
        message: String,
    },
    /// A request or file would allocate more than the limits allow (see
    /// [`crate::limits`]), or the allocator refused.
    #[error("{what}: {message}")]
    TooLarge {
        /// What was asked for (the parameter or file).
        what: String,
        /// The size and the limit, in words.
        message: String,
    },
}

impl Error {
    /// A shape error.
    pub fn shape(
        what: impl Into<String>,
        expected: impl Into<String>,
        got: impl Into<String>,
    ) -> Self {
        Error::Shape {
            what: what.into(),
            expected: expected.into(),
            got: got.into(),
        }
    }

    /// The same error with a parameter named `from` renamed `to` (a front
    /// end naming its own argument: `source=`, `--from`).
    #[must_use]
    pub fn renamed(self, from: &str, to: &str) -> Self {
        match self {
            Error::Parameter { name, message } if name == from => Error::Parameter {
                name: to.into(),
                message,
            },
            e => e,
        }
    }

    /// A parameter error.
    pub fn parameter(name: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Parameter {
            name: name.into(),
            message: message.into(),
        }
    }

    /// A dataset error.
    pub fn dataset(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::Dataset {
            path: path.into(),
            message: message.into(),
        }
    }

    /// A format error.
    pub fn format(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::Format {
            path: path.into(),
            message: message.into(),
        }
    }

    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}

/// An OS error in words, a symbolic-link loop named as such.
pub fn io_text(e: &std::io::Error) -> String {
    // ELOOP: Linux 40, the BSDs and macOS 62.
    let eloop = if cfg!(target_os = "linux") { 40 } else { 62 };
    if e.raw_os_error() == Some(eloop) {
        format!("a symbolic-link loop ({e})")
    } else {
        e.to_string()
    }
}

/// `Result` with [`Error`] as the default error.
pub type Result<T, E = Error> = std::result::Result<T, E>;
