//! Finding and loading ONNX Runtime.
//!
//! aeronav links ONNX Runtime at run time (`ort`'s `load-dynamic`), so the workspace builds without the
//! library and set-up can fetch it from the Python package index. The library is looked for, in order:
//! an explicit path, `AERONAV_ORT_LIB`, the set-up cache, and next to the running binary. An explicit
//! path that does not exist is an error: silently falling back would run a different library than the
//! one the user asked for.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use crate::error::{Error, Result};
use crate::paths;

const SETUP_HINT: &str = "Run `bash models/setup.sh` to fetch ONNX Runtime 1.31.1 into the cache, or point AERONAV_ORT_LIB at libonnxruntime.so.1.31.1";

/// Where a candidate library path came from; reported in errors and by `bundle inspect`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LibrarySource {
    Explicit,
    Environment,
    Cache,
    NextToBinary,
}

impl std::fmt::Display for LibrarySource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            LibrarySource::Explicit => "explicit option",
            LibrarySource::Environment => "AERONAV_ORT_LIB",
            LibrarySource::Cache => "set-up cache",
            LibrarySource::NextToBinary => "next to the binary",
        })
    }
}

/// The candidates in search order. Explicit and environment paths are mandatory when given.
pub fn candidates(explicit: Option<&Path>) -> Vec<(LibrarySource, PathBuf)> {
    let mut out = Vec::new();
    if let Some(p) = explicit {
        out.push((LibrarySource::Explicit, p.to_path_buf()));
        return out;
    }
    if let Some(p) = std::env::var_os("AERONAV_ORT_LIB").filter(|v| !v.is_empty()) {
        out.push((LibrarySource::Environment, PathBuf::from(p)));
        return out;
    }
    out.push((LibrarySource::Cache, paths::cached_ort_library()));
    if let Some(dir) = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_path_buf))
    {
        out.push((
            LibrarySource::NextToBinary,
            dir.join(paths::ort_library_name()),
        ));
        out.push((LibrarySource::NextToBinary, dir.join("libonnxruntime.so")));
    }
    out
}

/// Resolves which library file would be loaded, without loading it.
pub fn resolve_library(explicit: Option<&Path>) -> Result<(LibrarySource, PathBuf)> {
    let cands = candidates(explicit);
    let tried = cands
        .iter()
        .map(|(s, p)| format!("{} ({s})", p.display()))
        .collect::<Vec<_>>()
        .join(", ");
    for (source, path) in &cands {
        if path.is_file() {
            return Ok((*source, path.clone()));
        }
        if matches!(source, LibrarySource::Explicit | LibrarySource::Environment) {
            return Err(Error::OrtLibrary {
                message: format!("the path given by the {source} does not exist"),
                tried,
                hint: SETUP_HINT,
            });
        }
    }
    Err(Error::OrtLibrary {
        message: "libonnxruntime was not found".into(),
        tried,
        hint: SETUP_HINT,
    })
}

/// The process-wide environment and the library it was loaded from.
pub struct Runtime {
    pub environment: ort::environment::Environment,
    pub library: PathBuf,
    pub source: LibrarySource,
    pub version: String,
}

/// Threads of the process-wide intra-op pool that sessions share: the target computer has two
/// cores.
pub const SHARED_POOL_THREADS: usize = 2;

/// ONNX Runtime 1.31 starts its telemetry while it creates the environment, before
/// `DisableTelemetryEvents` (which [`runtime`] calls) can stop it: it writes a device id and an
/// offline event store under `~/.cache/Microsoft/DeveloperTools` and tries to send a process event.
/// Only this variable, set to `1` in the process environment before the environment is created,
/// keeps it from starting. The `aeronav` binary sets it when it is absent; library and C hosts set
/// it themselves, since changing the environment of a process that may have other threads is not
/// safe. ONNX Runtime also leaves it off where variables such as `CI` or `GITHUB_ACTIONS` are set.
pub const TELEMETRY_OPT_OUT_ENV: &str = "ORT_DISABLE_TELEMETRY";

static RUNTIME: OnceLock<Runtime> = OnceLock::new();
static INIT_LOCK: Mutex<()> = Mutex::new(());

/// Loads ONNX Runtime and creates the one environment this process will ever have (ONNX Runtime
/// refuses a second one, even after the first is dropped). Later calls return the same runtime,
/// whatever path they name.
pub fn runtime(explicit: Option<&Path>) -> Result<&'static Runtime> {
    if let Some(rt) = RUNTIME.get() {
        return Ok(rt);
    }
    let _guard = INIT_LOCK.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(rt) = RUNTIME.get() {
        return Ok(rt);
    }
    let (source, path) = resolve_library(explicit)?;
    let builder = ort::init_from(&path).map_err(|e| Error::OrtLibrary {
        message: e.to_string(),
        tried: format!("{} ({source})", path.display()),
        hint: SETUP_HINT,
    })?;
    // One intra-op pool for every session. With a pool per session, each pool's workers spin for a
    // while after each run (ONNX Runtime's default), and on two cores the next graph — or the plugin
    // code between graphs — competes with the previous graph's spinning workers: a vision run that
    // takes 4.6 ms alone took 24 ms inside the step (bench/README.md). A session whose manifest asks
    // for another thread count keeps a pool of its own (`bundle::open_session`).
    let pool = ort::environment::GlobalThreadPoolOptions::default()
        .with_intra_threads(SHARED_POOL_THREADS)
        .and_then(|p| p.with_inter_threads(1))
        .map_err(|e| Error::ort("creating ONNX Runtime's shared thread pool", e))?;
    let environment = builder
        .with_name("aeronav")
        .with_telemetry(false)
        .with_global_thread_pool(pool)
        .build()
        .map_err(|e| Error::ort("creating the ONNX Runtime environment", e))?;
    register_shared_arena(&environment)?;
    let version = library_version(&path).unwrap_or_else(|| "unknown".into());
    Ok(RUNTIME.get_or_init(|| Runtime {
        environment,
        library: path,
        source,
        version,
    }))
}

/// Gives the environment one CPU arena that every session uses (`session.use_env_allocators`,
/// set in `bundle::open_session`). With an arena per session, each keeps the memory of its own
/// largest run; the graphs of a step run one after another, so one arena can lend the same
/// memory to each in turn. That is what lets the split vision graph's trunk run the map's images
/// as one batch without adding its activations to the stem's (bench/README.md, "Session 18").
fn register_shared_arena(environment: &ort::environment::Environment) -> Result<()> {
    use ort::AsPointer;
    let context = "creating the CPU arena that ONNX Runtime's sessions share";
    let info = ort::memory::MemoryInfo::new(
        ort::memory::AllocationDevice::CPU,
        0,
        ort::memory::AllocatorType::Arena,
        ort::memory::MemoryType::Default,
    )
    .map_err(|e| Error::ort(context, e))?;
    // SAFETY: both pointers are live handles of the ort crate; a null arena configuration asks
    // for ONNX Runtime's default one. The environment keeps the allocator until it is released.
    unsafe {
        ort::Error::result_from_status((ort::api().CreateAndRegisterAllocator)(
            environment.ptr().cast_mut(),
            info.ptr(),
            std::ptr::null(),
        ))
    }
    .map_err(|e| Error::ort(context, e))
}

/// The version of the library [`runtime`] loads (or has loaded), without loading it; `None` when
/// there is none to load, which [`runtime`] then reports.
pub fn library_version_for(explicit: Option<&Path>) -> Option<String> {
    if let Some(rt) = RUNTIME.get() {
        return Some(rt.version.clone());
    }
    let (_, path) = resolve_library(explicit).ok()?;
    library_version(&path)
}

/// The version is the library's own answer when it is loaded; the file name is what we can report
/// otherwise.
fn library_version(path: &Path) -> Option<String> {
    let name = path.file_name()?.to_string_lossy().into_owned();
    name.strip_prefix("libonnxruntime.so.").map(str::to_string)
}
