//! Opening one plugin library: hash it (and compare with a pin) before loading, `dlopen` it, read
//! and check its descriptor.

use crate::{PluginError, PluginInfo};
use aeronav_plugin_abi::{ffi, PluginKind, ABI_VERSION, DESCRIPTOR_V1_SIZE, ENTRY_SYMBOL_NUL};
use sha2::{Digest, Sha256};
use std::ffi::{c_char, CStr};
use std::fs::File;
use std::path::{Path, PathBuf};

/// The v1 function table, copied out of the descriptor (valid while the library stays loaded).
#[derive(Clone, Copy)]
pub(crate) struct Functions {
    pub create: ffi::CreateFn,
    pub destroy: ffi::DestroyFn,
    pub reset: ffi::ResetFn,
    pub process: ffi::ProcessFn,
    pub last_error: ffi::LastErrorFn,
}

/// A loaded, verified plugin library.
pub(crate) struct Loaded {
    pub info: PluginInfo,
    pub fns: Functions,
    // Dropped last (dlclose) by whoever holds the last Arc; instances hold one.
    _library: libloading::Library,
}

/// The sha256 a library must have, and whom it is for (for the error message).
pub(crate) struct Pin<'a> {
    pub sha256: &'a str,
    pub kind: PluginKind,
    pub id: &'a str,
}

pub(crate) fn sha256_hex(file: &mut File, path: &Path) -> Result<String, PluginError> {
    let mut hasher = Sha256::new();
    std::io::copy(file, &mut hasher).map_err(|source| PluginError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

/// `dlopen` with every symbol resolved now (a missing dependency fails here, not mid-episode) and
/// kept local to the library (plugins cannot see each other's symbols).
unsafe fn dlopen(path: &Path) -> Result<libloading::Library, libloading::Error> {
    #[cfg(unix)]
    {
        use libloading::os::unix::{Library, RTLD_LOCAL, RTLD_NOW};
        Library::open(Some(path), RTLD_NOW | RTLD_LOCAL).map(Into::into)
    }
    #[cfg(not(unix))]
    {
        libloading::Library::new(path)
    }
}

unsafe fn c_text(
    ptr: *const c_char,
    field: &'static str,
    path: &Path,
) -> Result<String, PluginError> {
    let bad = |problem: &str| PluginError::BadDescriptor {
        path: path.to_path_buf(),
        field,
        problem: problem.to_string(),
    };
    if ptr.is_null() {
        return Err(bad("is a null pointer"));
    }
    let s = CStr::from_ptr(ptr)
        .to_str()
        .map_err(|_| bad("is not valid UTF-8"))?;
    if s.is_empty() {
        return Err(bad("is empty"));
    }
    Ok(s.to_string())
}

/// Opens and verifies the library at `path`. With a pin, the file is hashed first and refused on
/// a mismatch without ever being mapped; on Linux the very file that was hashed (the open file
/// descriptor) is what gets loaded, so it cannot be swapped in between. Without a pin the hash is
/// for the report only, and is taken once the file has proved to be a plugin: a search directory
/// also holds other libraries (`cargo build` puts the C ABI's 60 MB libaeronav.so next to the
/// plugins), and hashing each of them for every plugin looked up cost ≈ 90 ms of start-up.
pub(crate) fn open(path: &Path, pin: Option<&Pin<'_>>) -> Result<Loaded, PluginError> {
    let mut file = File::open(path).map_err(|source| PluginError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let pinned_sha256 = match pin {
        None => None,
        Some(pin) => {
            let sha256 = sha256_hex(&mut file, path)?;
            if pin.sha256 != sha256 {
                return Err(PluginError::Sha256Mismatch {
                    path: path.to_path_buf(),
                    kind: pin.kind,
                    id: pin.id.to_string(),
                    expected: pin.sha256.to_string(),
                    found: sha256,
                });
            }
            Some(sha256)
        }
    };
    let load_path: PathBuf = match pin {
        #[cfg(target_os = "linux")]
        Some(_) => {
            use std::os::fd::AsRawFd;
            // The dynamic loader hands back any library it already has under a name, and
            // /proc/self/fd/N names whatever N is now: N must never name another file, so the
            // descriptor that names this one is never closed (one per pinned load).
            let named = file.try_clone().map_err(|source| PluginError::Read {
                path: path.to_path_buf(),
                source,
            })?;
            let name = PathBuf::from(format!("/proc/self/fd/{}", named.as_raw_fd()));
            std::mem::forget(named);
            name
        }
        _ => path.to_path_buf(),
    };
    // SAFETY: loading a library runs its initialisers; only files from the configured search
    // directories (and, when pinned, with the pinned hash) get here.
    let library = unsafe { dlopen(&load_path) }.map_err(|e| PluginError::Open {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;

    // SAFETY: the symbol's type is the ABI's entry type; the descriptor is read field by field
    // after its version and size are known.
    unsafe {
        let entry = library.get::<ffi::EntryFn>(ENTRY_SYMBOL_NUL).map_err(|e| {
            PluginError::MissingEntry {
                path: path.to_path_buf(),
                message: e.to_string(),
            }
        })?;
        let descriptor = entry();
        if descriptor.is_null() {
            return Err(PluginError::NullDescriptor {
                path: path.to_path_buf(),
            });
        }
        let header = std::ptr::read(descriptor as *const ffi::DescriptorHeader);
        if header.abi_version != ABI_VERSION {
            return Err(PluginError::AbiVersion {
                path: path.to_path_buf(),
                found: header.abi_version,
                supported: ABI_VERSION,
            });
        }
        if header.struct_size < DESCRIPTOR_V1_SIZE {
            return Err(PluginError::StructSize {
                path: path.to_path_buf(),
                found: header.struct_size,
                minimum: DESCRIPTOR_V1_SIZE,
            });
        }
        // Only the v1 fields are read; a newer plugin's extra fields are ignored.
        let d = std::ptr::read(descriptor);
        let kind = PluginKind::from_code(d.kind).ok_or(PluginError::UnknownKind {
            path: path.to_path_buf(),
            code: d.kind,
        })?;
        let id = c_text(d.id, "id", path)?;
        let version = c_text(d.version, "version", path)?;
        let missing = |field: &'static str| PluginError::BadDescriptor {
            path: path.to_path_buf(),
            field,
            problem: "is a null function pointer".to_string(),
        };
        let fns = Functions {
            create: d.create.ok_or_else(|| missing("create"))?,
            destroy: d.destroy.ok_or_else(|| missing("destroy"))?,
            reset: d.reset.ok_or_else(|| missing("reset"))?,
            process: d.process.ok_or_else(|| missing("process"))?,
            last_error: d.last_error.ok_or_else(|| missing("last_error"))?,
        };
        let sha256 = match pinned_sha256 {
            Some(sha256) => sha256,
            None => sha256_hex(&mut file, path)?,
        };
        Ok(Loaded {
            info: PluginInfo {
                kind,
                id,
                version,
                abi_version: header.abi_version,
                struct_size: header.struct_size,
                path: path.to_path_buf(),
                sha256,
            },
            fns,
            _library: library,
        })
    }
}
