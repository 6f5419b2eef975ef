//! The bench crate's error type: every variant names what it was doing (file, child process,
//! field) and what it expected.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("navigator: {0}")]
    Core(#[from] aeronav_core::Error),
    #[error("world host: {0}")]
    Sim(#[from] aeronav_sim::SimError),
    #[error("world: {0}")]
    World(#[from] aeronav_world::WorldError),
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    #[error("{what}: expected {expected}, found {found}")]
    Invalid {
        what: String,
        expected: String,
        found: String,
    },
    #[error("child process `{command}`: {message}")]
    Child { command: String, message: String },
}

pub type Result<T> = std::result::Result<T, BenchError>;

impl BenchError {
    pub fn io(path: &Path, what: &str, e: impl std::fmt::Display) -> BenchError {
        BenchError::Io {
            path: path.to_path_buf(),
            message: format!("{what}: {e}"),
        }
    }

    pub fn format(path: &Path, message: impl Into<String>) -> BenchError {
        BenchError::Format {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }

    pub fn invalid(
        what: impl Into<String>,
        expected: impl Into<String>,
        found: impl Into<String>,
    ) -> BenchError {
        BenchError::Invalid {
            what: what.into(),
            expected: expected.into(),
            found: found.into(),
        }
    }
}
