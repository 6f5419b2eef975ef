//! Finds, verifies, loads and drives aeronav plugins through the versioned C plugin ABI
//! (`plugins/abi/include/aeronav_plugin.h`).
//!
//! - [`PluginSearchPath`]: where plugins may come from — the bundle directory, the directory of
//!   the running binary, then `AERONAV_PLUGIN_PATH`; only those directories' own `lib*.so` files.
//! - [`PluginSearchPath::discover`]: what is there (kind, id, version, ABI version, path, sha256),
//!   and which files were rejected and why.
//! - [`PluginSpec`]: the manifest's choice for one kind (Nav2-style, by id) with its configuration
//!   and an optional sha256 pin, checked *before* the library is loaded.
//! - [`PluginSearchPath::load`] → [`PluginInstance`]: created at load, [`PluginInstance::reset`]
//!   per episode, destroyed on drop; [`PluginInstance::process`] takes borrowed [`TensorRef`]s and
//!   returns validated, borrowed [`Outputs`].
//!
//! A plugin's ABI version, descriptor size and kind are checked at load. A plugin that panics
//! returns `AERONAV_PLUGIN_ERR_PANIC` with a message (the SDK catches it at the boundary); the host
//! keeps running and the instance refuses further steps until it is reset.

mod error;
mod instance;
mod library;
mod search;
mod spec;

pub use aeronav_plugin_abi::{DType, Dim, Element, PluginKind, Shape, Status, TensorView};
pub use error::{PluginError, StatusCode};
pub use instance::{Outputs, OwnedTensor, PluginInstance, TensorRef};
pub use search::{
    Discovery, PluginInfo, PluginLibrary, PluginSearchPath, Rejected, PLUGIN_PATH_ENV,
};
pub use spec::PluginSpec;
