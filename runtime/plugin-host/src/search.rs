//! Where plugins are looked for, what is found there, and loading by kind and id.

use crate::instance::PluginInstance;
use crate::library::{self, Loaded, Pin};
use crate::{PluginError, PluginSpec};
use aeronav_plugin_abi::PluginKind;
use serde::Serialize;
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;

/// Colon-separated list of extra plugin directories, searched after the bundle and the binary's
/// own directory.
pub const PLUGIN_PATH_ENV: &str = "AERONAV_PLUGIN_PATH";

/// What a plugin library says about itself.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct PluginInfo {
    pub kind: PluginKind,
    pub id: String,
    pub version: String,
    pub abi_version: u32,
    /// The plugin's descriptor size in bytes (≥ the v1 size).
    pub struct_size: u32,
    pub path: PathBuf,
    /// Of the library file, lower-case hex (what a manifest pins).
    pub sha256: String,
}

/// A library file in the search path that is not a usable plugin, and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Rejected {
    pub path: PathBuf,
    pub reason: String,
}

/// The result of scanning the search path.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Discovery {
    /// In search-path order; when two libraries provide the same kind and id, the first is the one
    /// [`PluginSearchPath::load`] picks.
    pub plugins: Vec<PluginInfo>,
    pub rejected: Vec<Rejected>,
    /// The directories scanned, in order (those that do not exist included).
    pub searched: Vec<PathBuf>,
}

/// The ordered list of directories plugins may come from. Only these directories are scanned, and
/// only their own files (no recursion), so what can be loaded is exactly what was put there.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PluginSearchPath {
    dirs: Vec<PathBuf>,
}

/// A verified library, loaded once, from which any number of instances can be created.
#[derive(Clone)]
pub struct PluginLibrary {
    inner: Arc<Loaded>,
}

impl PluginLibrary {
    pub fn info(&self) -> &PluginInfo {
        &self.inner.info
    }

    /// Creates a configured instance (the plugin's `create`).
    pub fn instantiate(&self, config: &serde_json::Value) -> Result<PluginInstance, PluginError> {
        PluginInstance::create(self.inner.clone(), config)
    }
}

fn is_library_name(name: &str) -> bool {
    name.starts_with(std::env::consts::DLL_PREFIX)
        && name.ends_with(std::env::consts::DLL_SUFFIX)
        && name.len() > std::env::consts::DLL_PREFIX.len() + std::env::consts::DLL_SUFFIX.len()
}

impl PluginSearchPath {
    /// The standard search path: `bundle_dir` (when given), then the directory of the running
    /// executable, then each directory of `AERONAV_PLUGIN_PATH`. Duplicates are dropped.
    pub fn new(bundle_dir: Option<&Path>) -> PluginSearchPath {
        let mut dirs = Vec::new();
        if let Some(b) = bundle_dir {
            dirs.push(b.to_path_buf());
        }
        if let Some(exe_dir) = std::env::current_exe()
            .ok()
            .and_then(|e| e.parent().map(Path::to_path_buf))
        {
            dirs.push(exe_dir);
        }
        if let Some(list) = std::env::var_os(PLUGIN_PATH_ENV) {
            dirs.extend(std::env::split_paths(&list).filter(|p| !p.as_os_str().is_empty()));
        }
        PluginSearchPath::from_dirs(dirs)
    }

    /// Exactly these directories, in this order (duplicates dropped).
    pub fn from_dirs(dirs: impl IntoIterator<Item = PathBuf>) -> PluginSearchPath {
        let mut unique: Vec<PathBuf> = Vec::new();
        let mut keys: Vec<PathBuf> = Vec::new();
        for d in dirs {
            let key = std::fs::canonicalize(&d).unwrap_or_else(|_| d.clone());
            if !keys.contains(&key) {
                keys.push(key);
                unique.push(d);
            }
        }
        PluginSearchPath { dirs: unique }
    }

    pub fn dirs(&self) -> &[PathBuf] {
        &self.dirs
    }

    /// Every `lib*.so` file directly inside the search directories, in search order and, within a
    /// directory, by file name.
    pub fn candidates(&self) -> Vec<PathBuf> {
        let mut out = Vec::new();
        for dir in &self.dirs {
            let Ok(entries) = std::fs::read_dir(dir) else {
                continue;
            };
            let mut files: Vec<PathBuf> = entries
                .filter_map(Result::ok)
                .filter(|e| e.file_name().to_str().is_some_and(is_library_name))
                .map(|e| e.path())
                .filter(|p| p.is_file())
                .collect();
            files.sort();
            out.extend(files);
        }
        out
    }

    /// Opens every candidate library and reports what it is, or why it is not a usable plugin.
    /// Loading runs each library's initialisers: only point the search path at directories you
    /// trust.
    pub fn discover(&self) -> Discovery {
        let mut plugins = Vec::new();
        let mut rejected = Vec::new();
        for path in self.candidates() {
            match library::open(&path, None) {
                Ok(loaded) => plugins.push(loaded.info.clone()),
                Err(e) => rejected.push(Rejected {
                    path,
                    reason: e.to_string(),
                }),
            }
        }
        Discovery {
            plugins,
            rejected,
            searched: self.dirs.clone(),
        }
    }

    fn resolve_library(&self, spec: &PluginSpec, library: &str) -> Result<PathBuf, PluginError> {
        let bad = |problem| PluginError::BadLibraryName {
            kind: spec.kind,
            id: spec.id.clone(),
            library: library.to_string(),
            problem,
        };
        let rel = Path::new(library);
        if library.is_empty() {
            return Err(bad("is empty"));
        }
        if !rel.components().all(|c| matches!(c, Component::Normal(_))) {
            return Err(bad(
                "must be a file name or a relative path inside a search directory (no `/` prefix, no `..`)",
            ));
        }
        self.dirs
            .iter()
            .map(|d| d.join(rel))
            .find(|p| p.is_file())
            .ok_or_else(|| PluginError::LibraryNotFound {
                kind: spec.kind,
                id: spec.id.clone(),
                library: library.to_string(),
                searched: self.dirs.clone(),
            })
    }

    /// Finds and verifies the library for `spec` without creating an instance.
    ///
    /// With `spec.library`, that file (the first search directory that has it) must provide the
    /// requested kind and id. Without it, candidates are examined in search order and the first
    /// that provides them is used. With `spec.sha256`, every file is hashed before it is loaded and
    /// only a file with that hash is ever loaded.
    pub fn open(&self, spec: &PluginSpec) -> Result<PluginLibrary, PluginError> {
        let pin = spec.normalized_pin()?;
        let pin = pin.as_deref().map(|sha256| Pin {
            sha256,
            kind: spec.kind,
            id: &spec.id,
        });
        if let Some(name) = &spec.library {
            let path = self.resolve_library(spec, name)?;
            let loaded = library::open(&path, pin.as_ref())?;
            if loaded.info.kind != spec.kind || loaded.info.id != spec.id {
                return Err(PluginError::Mismatch {
                    path,
                    kind: spec.kind,
                    id: spec.id.clone(),
                    found_kind: loaded.info.kind,
                    found_id: loaded.info.id.clone(),
                });
            }
            return Ok(PluginLibrary {
                inner: Arc::new(loaded),
            });
        }
        let mut seen = Vec::new();
        for path in self.candidates() {
            match library::open(&path, pin.as_ref()) {
                Ok(loaded) if loaded.info.kind == spec.kind && loaded.info.id == spec.id => {
                    return Ok(PluginLibrary {
                        inner: Arc::new(loaded),
                    })
                }
                Ok(loaded) => seen.push(format!(
                    "{} provides {} plugin `{}`",
                    path.display(),
                    loaded.info.kind,
                    loaded.info.id
                )),
                Err(e) => seen.push(e.to_string()),
            }
        }
        Err(PluginError::NotFound {
            kind: spec.kind,
            id: spec.id.clone(),
            searched: self.dirs.clone(),
            found: seen,
        })
    }

    /// Finds, verifies and creates the plugin `spec` asks for, configured with `spec.config`.
    pub fn load(&self, spec: &PluginSpec) -> Result<PluginInstance, PluginError> {
        self.open(spec)?.instantiate(&spec.config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn library_names_and_dedup() {
        assert!(is_library_name("libaeronav_hstf.so"));
        assert!(!is_library_name("aeronav_hstf.so"));
        assert!(!is_library_name("libfoo.so.1"));
        assert!(!is_library_name("lib.so"));
        let d = tempfile::tempdir().unwrap();
        let p = d.path().to_path_buf();
        let sp = PluginSearchPath::from_dirs([p.clone(), p.join("."), p.join("missing")]);
        assert_eq!(sp.dirs(), &[p.clone(), p.join("missing")]);
    }

    #[test]
    fn candidates_are_only_direct_library_files() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("libb.so"), b"x").unwrap();
        std::fs::write(d.path().join("liba.so"), b"x").unwrap();
        std::fs::write(d.path().join("notes.txt"), b"x").unwrap();
        std::fs::create_dir(d.path().join("libdir.so")).unwrap();
        std::fs::create_dir(d.path().join("sub")).unwrap();
        std::fs::write(d.path().join("sub/libc.so"), b"x").unwrap();
        let sp = PluginSearchPath::from_dirs([d.path().to_path_buf()]);
        assert_eq!(
            sp.candidates(),
            vec![d.path().join("liba.so"), d.path().join("libb.so")]
        );
    }
}
