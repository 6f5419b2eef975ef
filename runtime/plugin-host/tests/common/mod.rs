//! Locating the plugin libraries cargo built for these tests.
//!
//! The four real plugins are dev-dependencies, so `cargo test` builds their cdylibs into
//! `target/<profile>/deps/`; the fixture libraries are this crate's cdylib examples, built into
//! `target/<profile>/examples/`. The test executable itself lives in `target/<profile>/deps/`.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

pub fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    exe.parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps/<test>")
        .to_path_buf()
}

fn existing(path: PathBuf) -> PathBuf {
    assert!(
        path.is_file(),
        "{} is missing: run the tests with `cargo test -p aeronav-plugin-host`, which builds it",
        path.display()
    );
    path
}

/// `libaeronav_<name>.so` of a real plugin.
pub fn plugin(name: &str) -> PathBuf {
    existing(
        profile_dir()
            .join("deps")
            .join(format!("libaeronav_{name}.so")),
    )
}

pub fn all_plugins() -> Vec<PathBuf> {
    ["hstf", "sta", "pnaq", "action_grouping"]
        .into_iter()
        .map(plugin)
        .collect()
}

/// `libfixture_<name>.so` of a test fixture.
pub fn fixture(name: &str) -> PathBuf {
    existing(
        profile_dir()
            .join("examples")
            .join(format!("libfixture_{name}.so")),
    )
}

/// A fresh directory holding copies of `libs` (same file names).
pub fn dir_with(libs: &[PathBuf]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("temp dir");
    for lib in libs {
        std::fs::copy(lib, dir.path().join(lib.file_name().unwrap())).expect("copy library");
    }
    dir
}

pub fn sha256_of(path: &Path) -> String {
    use sha2::{Digest, Sha256};
    let bytes = std::fs::read(path).unwrap();
    Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}
