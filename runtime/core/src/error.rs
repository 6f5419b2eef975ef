//! The error type of the runtime core. Every variant carries enough context (bundle, role, file,
//! tensor, expected, found) for a person to fix the problem without reading code.

use std::path::PathBuf;

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("ONNX Runtime library: {message} (tried: {tried}). {hint}")]
    OrtLibrary {
        message: String,
        tried: String,
        hint: &'static str,
    },

    #[error("ONNX Runtime: {context}: {message}")]
    Ort { context: String, message: String },

    #[error("{path}: {message}")]
    Io {
        path: PathBuf,
        message: String,
        #[source]
        source: std::io::Error,
    },

    #[error("bundle {bundle}: manifest.json: {message}")]
    Manifest { bundle: PathBuf, message: String },

    #[error("bundle {bundle}: {problems} problem(s) found:\n{list}")]
    BundleInvalid {
        bundle: PathBuf,
        problems: usize,
        list: String,
    },

    #[error("bundle {bundle}: role {role}: {message}")]
    Role {
        bundle: PathBuf,
        role: String,
        message: String,
    },

    #[error("tokenizer {path}: {message}")]
    Tokenizer { path: PathBuf, message: String },

    #[error("plugin: {0}")]
    Plugin(String),

    #[error("{what}: expected {expected}, found {found}")]
    InvalidInput {
        what: String,
        expected: String,
        found: String,
    },
}

impl Error {
    pub(crate) fn io(
        path: impl Into<PathBuf>,
        message: impl Into<String>,
        source: std::io::Error,
    ) -> Self {
        Error::Io {
            path: path.into(),
            message: message.into(),
            source,
        }
    }

    /// ONNX Runtime errors are not `Send + Sync` (they can carry a builder to recover); keep the text only.
    pub(crate) fn ort<R>(context: impl Into<String>, err: ort::Error<R>) -> Self {
        Error::Ort {
            context: context.into(),
            message: err.message().to_string(),
        }
    }
}
