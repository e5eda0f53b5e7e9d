//! The crate's one error type.
//!
//! Every error a user can cause names where it came from (file, field) and what was
//! expected, on one line; outside errors are wrapped with `#[from]`.

use std::path::PathBuf;

/// Result alias used throughout the crate.
pub type Result<T> = std::result::Result<T, Error>;

/// Everything that can go wrong in trajbench.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A problem file could not be read.
    #[error("{path}: cannot read file: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A problem file is not valid TOML or has unknown/missing keys (the message carries line and key).
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    /// A field of an input has a value that is not allowed.
    #[error("{source_name}: {field}: {message}")]
    Invalid {
        /// The file (or "command line") the value came from.
        source_name: String,
        /// Dotted path of the field, e.g. `cost.input`.
        field: String,
        message: String,
    },
    /// A matrix or vector has the wrong shape.
    #[error("{what}: expected {expected}, found {found}")]
    Shape { what: String, expected: String, found: String },
    /// An output file could not be written.
    #[error("{path}: cannot write: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A figure could not be drawn or written.
    #[error("plot: {0}")]
    Plot(String),
    /// A solver failed in a way the run could not recover from.
    #[error("solver: {0}")]
    Solver(String),
    #[error(transparent)]
    Csv(#[from] csv::Error),
    #[error(transparent)]
    Json(#[from] serde_json::Error),
}

impl From<argmin::core::Error> for Error {
    fn from(e: argmin::core::Error) -> Self {
        Error::Solver(e.to_string())
    }
}

impl Error {
    /// Shorthand for [`Error::Invalid`].
    pub fn invalid(source_name: impl Into<String>, field: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Invalid {
            source_name: source_name.into(),
            field: field.into(),
            message: message.into(),
        }
    }

    /// The same refusal attributed to where the value came from: an [`Error::Invalid`]
    /// (a builder's, which names only itself) with `source_name` and `field` in place of
    /// its own, its message kept; any other error unchanged.
    pub fn named_as(self, source_name: &str, field: impl Into<String>) -> Self {
        match self {
            Error::Invalid { message, .. } => Error::invalid(source_name, field, message),
            other => other,
        }
    }

    /// `value` when it is a finite number > 0, else [`Error::Invalid`] naming
    /// `source_name` and `field` ("expected a finite number > 0, found ...").
    pub fn positive(source_name: &str, field: &str, value: f64) -> Result<f64> {
        if value.is_finite() && value > 0.0 {
            Ok(value)
        } else {
            Err(Error::invalid(
                source_name,
                field,
                format!("expected a finite number > 0, found {value}"),
            ))
        }
    }

    /// Shorthand for [`Error::Shape`].
    pub fn shape(what: impl Into<String>, expected: impl Into<String>, found: impl Into<String>) -> Self {
        Error::Shape {
            what: what.into(),
            expected: expected.into(),
            found: found.into(),
        }
    }
}
