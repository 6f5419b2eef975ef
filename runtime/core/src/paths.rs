//! Where aeronav keeps what its set-up fetched: one cache directory shared by the CLI, the tests and the
//! bundle builders, so that set-up runs once per machine.

use std::path::PathBuf;

/// Version of ONNX Runtime that set-up fetches and the runtime expects.
pub const ORT_VERSION: &str = "1.31.1";

/// `AERONAV_CACHE_DIR`, else `$XDG_CACHE_HOME/aeronav`, else `$HOME/.cache/aeronav`.
pub fn cache_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("AERONAV_CACHE_DIR").filter(|v| !v.is_empty()) {
        return PathBuf::from(dir);
    }
    if let Some(dir) = std::env::var_os("XDG_CACHE_HOME").filter(|v| !v.is_empty()) {
        return PathBuf::from(dir).join("aeronav");
    }
    let home = std::env::var_os("HOME")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("."));
    home.join(".cache").join("aeronav")
}

/// File name of the ONNX Runtime shared library inside the cache and next to the binary.
pub fn ort_library_name() -> String {
    format!("libonnxruntime.so.{ORT_VERSION}")
}

/// Where set-up extracts the ONNX Runtime library.
pub fn cached_ort_library() -> PathBuf {
    cache_dir()
        .join("onnxruntime")
        .join(ORT_VERSION)
        .join(ort_library_name())
}
