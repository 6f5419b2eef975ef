//! Helpers shared by the workspace-level integration tests: where the repository, the bundles and the
//! set-up's Python environment are. Tests fail (never skip) when set-up has not run, with the command
//! that fixes it.

use std::path::{Path, PathBuf};
use std::process::Command;

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .canonicalize()
        .unwrap()
}

fn bundle(name: &str, setup: &str) -> PathBuf {
    let dir = repo_root().join("models").join(name);
    assert!(
        dir.join("manifest.json").is_file(),
        "{} is missing: run `{setup}`",
        dir.display()
    );
    dir
}

pub fn tiny_bundle() -> PathBuf {
    bundle("tiny", "bash models/setup.sh --tiny-only")
}

pub fn default_bundle() -> PathBuf {
    bundle("default", "bash models/setup.sh")
}

/// The set-up's Python (with onnxruntime, numpy, gguf) for reference computations.
pub fn venv_python() -> PathBuf {
    let py = aeronav_core::paths::cache_dir().join("venv/bin/python");
    assert!(
        py.is_file(),
        "{} is missing: run `bash models/setup.sh`",
        py.display()
    );
    py
}

/// Runs a Python script of the repository with the set-up's Python; panics with its stderr on failure.
pub fn run_python(script: &str, args: &[&str]) -> String {
    let out = Command::new(venv_python())
        .arg(repo_root().join(script))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{script} failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}
