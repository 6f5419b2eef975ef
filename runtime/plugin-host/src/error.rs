use aeronav_plugin_abi::{PluginKind, Status};
use std::fmt;
use std::path::PathBuf;

/// A status code as a plugin returned it: one this ABI version defines, or an unknown integer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StatusCode(pub i32);

impl StatusCode {
    pub fn known(self) -> Option<Status> {
        Status::from_code(self.0)
    }
}

impl fmt::Display for StatusCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.known() {
            Some(s) => write!(f, "{} ({s})", s.c_name()),
            None => write!(f, "unknown status {}", self.0),
        }
    }
}

fn dirs(list: &[PathBuf]) -> String {
    if list.is_empty() {
        return "no directories".to_string();
    }
    list.iter()
        .map(|d| d.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

fn seen(list: &[String]) -> String {
    if list.is_empty() {
        "; no plugin libraries were found there".to_string()
    } else {
        format!("; found: {}", list.join("; "))
    }
}

/// Everything that can go wrong finding, verifying, loading and driving a plugin. Each message
/// names the library path and/or the plugin's kind and id, and what was expected and found.
#[derive(Debug, thiserror::Error)]
pub enum PluginError {
    #[error("{}: cannot read the plugin library: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    #[error("{kind} plugin `{id}`: invalid sha256 pin \"{pin}\": expected 64 hexadecimal digits")]
    BadPin {
        kind: PluginKind,
        id: String,
        pin: String,
    },

    #[error(
        "{}: sha256 mismatch for {kind} plugin `{id}`: the manifest pins {expected}, the file has {found}; the library was not loaded",
        path.display()
    )]
    Sha256Mismatch {
        path: PathBuf,
        kind: PluginKind,
        id: String,
        expected: String,
        found: String,
    },

    #[error("{}: cannot load the library: {message}", path.display())]
    Open { path: PathBuf, message: String },

    #[error(
        "{}: not an aeronav plugin: it has no `aeronav_plugin_entry` symbol ({message})",
        path.display()
    )]
    MissingEntry { path: PathBuf, message: String },

    #[error("{}: `aeronav_plugin_entry` returned a null descriptor", path.display())]
    NullDescriptor { path: PathBuf },

    #[error(
        "{}: plugin ABI version {found}, but this host supports ABI version {supported}",
        path.display()
    )]
    AbiVersion {
        path: PathBuf,
        found: u32,
        supported: u32,
    },

    #[error(
        "{}: descriptor struct_size is {found} bytes, smaller than the {minimum} bytes of ABI version 1",
        path.display()
    )]
    StructSize {
        path: PathBuf,
        found: u32,
        minimum: u32,
    },

    #[error(
        "{}: unknown plugin kind code {code} (known: 1 map_builder, 2 history_cropper, 3 decision, 4 action_grouping)",
        path.display()
    )]
    UnknownKind { path: PathBuf, code: u32 },

    #[error("{}: descriptor field `{field}` {problem}", path.display())]
    BadDescriptor {
        path: PathBuf,
        field: &'static str,
        problem: String,
    },

    #[error(
        "{}: provides {found_kind} plugin `{found_id}`, but the manifest asks for {kind} plugin `{id}`",
        path.display()
    )]
    Mismatch {
        path: PathBuf,
        kind: PluginKind,
        id: String,
        found_kind: PluginKind,
        found_id: String,
    },

    #[error(
        "no {kind} plugin with id `{id}` in the plugin search path ({}){}",
        dirs(searched),
        seen(found)
    )]
    NotFound {
        kind: PluginKind,
        id: String,
        searched: Vec<PathBuf>,
        /// One line per library looked at: what it provides or why it was rejected.
        found: Vec<String>,
    },

    #[error(
        "{kind} plugin `{id}`: library `{library}` is in none of the plugin search directories ({})",
        dirs(searched)
    )]
    LibraryNotFound {
        kind: PluginKind,
        id: String,
        library: String,
        searched: Vec<PathBuf>,
    },

    #[error("{kind} plugin `{id}`: library name `{library}` {problem}")]
    BadLibraryName {
        kind: PluginKind,
        id: String,
        library: String,
        problem: &'static str,
    },

    #[error(
        "{kind} plugin `{id}` ({}): create failed with {status}: {message}",
        path.display()
    )]
    Create {
        path: PathBuf,
        kind: PluginKind,
        id: String,
        status: StatusCode,
        message: String,
    },

    #[error(
        "{kind} plugin `{id}` ({}): {call} failed with {status}: {message}",
        path.display()
    )]
    Call {
        path: PathBuf,
        kind: PluginKind,
        id: String,
        call: &'static str,
        status: StatusCode,
        message: String,
    },

    #[error("input tensor `{tensor}`: {problem}")]
    Input { tensor: String, problem: String },

    #[error(
        "{kind} plugin `{id}` ({}): malformed output {tensor}: {problem}",
        path.display()
    )]
    MalformedOutput {
        path: PathBuf,
        kind: PluginKind,
        id: String,
        tensor: String,
        problem: String,
    },

    #[error("{kind} plugin `{id}`: output `{tensor}`: {problem}")]
    Output {
        kind: PluginKind,
        id: String,
        tensor: String,
        problem: String,
    },

    #[error("plugin specification `{field}`: {message}")]
    Spec { field: String, message: String },
}

impl PluginError {
    /// The status the plugin returned, for errors that carry one.
    pub fn status(&self) -> Option<StatusCode> {
        match self {
            PluginError::Create { status, .. } | PluginError::Call { status, .. } => Some(*status),
            _ => None,
        }
    }
}
