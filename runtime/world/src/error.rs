//! Error type of the world crate.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum WorldError {
    #[error("invalid {what}: expected {expected}, found {found}")]
    InvalidArgument {
        what: String,
        expected: String,
        found: String,
    },
    #[error("unknown split `{found}`: expected one of train, val-seen, val-unseen, test-unseen")]
    UnknownSplit { found: String },
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error("{path}: image error: {message}")]
    Image { path: String, message: String },
    #[error("{path}: {message}")]
    Format { path: String, message: String },
    #[error("{path}: episode {index}: field `{field}`: {message}")]
    EpisodeField {
        path: String,
        index: usize,
        field: String,
        message: String,
    },
    #[error("line {line}: field `{field}`: {message}")]
    MetricsLine {
        line: usize,
        field: String,
        message: String,
    },
    #[error("move rejected: {action}: {reason}")]
    MoveRejected { action: String, reason: String },
    #[error("could not generate {what} after {attempts} attempts (world seed {seed})")]
    GenerationFailed {
        what: String,
        attempts: usize,
        seed: u64,
    },
}

impl WorldError {
    pub(crate) fn io(path: &std::path::Path, e: std::io::Error) -> Self {
        WorldError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        }
    }
}
