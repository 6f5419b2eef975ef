//! SDK for writing aeronav plugins in safe Rust.
//!
//! A plugin author implements [`Plugin`] and exports it with one macro, [`export_plugin!`], which
//! emits the ABI's entry symbol (`aeronav_plugin_entry`), the static descriptor and every
//! `extern "C"` shim. The shims catch panics (a panic becomes `AERONAV_PLUGIN_ERR_PANIC` plus a
//! message and poisons the instance until the next reset; it never unwinds into the host), turn
//! [`PluginError`]s into status codes and messages, validate every raw input tensor before the
//! plugin sees it, and keep the outputs alive until the next call as the ABI requires.
//!
//! ```ignore
//! struct Echo;
//! impl aeronav_plugin_sdk::Plugin for Echo {
//!     const KIND: PluginKind = PluginKind::Decision;
//!     const ID: &'static str = "example.echo";
//!     const VERSION: &'static str = "0.1.0";
//!     fn create(config: &serde_json::Value) -> Result<Self, PluginError> {
//!         Config::new(config)?.finish()?;
//!         Ok(Echo)
//!     }
//!     fn reset(&mut self) {}
//!     fn process(&mut self, inputs: &Inputs<'_>, out: &mut Outputs) -> Result<(), PluginError> {
//!         let x = inputs.vector::<f32>("x", 3)?;
//!         out.put("y", &[3], x)
//!     }
//! }
//! aeronav_plugin_sdk::export_plugin!(Echo);
//! ```
//!
//! Linking: the macro defines the entry symbol in the plugin crate itself, so at most one plugin
//! crate may be linked statically into any one binary (two give a duplicate-symbol link error).
//! Programs that need several plugins load them through aeronav-plugin-host.

mod config;
mod error;
mod inputs;
mod outputs;

#[doc(hidden)]
pub mod __private;

pub use aeronav_plugin_abi as abi;
pub use aeronav_plugin_abi::{DType, Dim, Element, PluginKind, Shape, Status, TensorView};
pub use config::Config;
pub use error::PluginError;
pub use inputs::{require_finite, FloatElement, Inputs, Tensor};
pub use outputs::{CallId, OutputElement, Outputs};
pub use serde_json;

/// Asks the CPU to start loading every cache line that `data` spans, so that the lines arrive
/// while other work runs. When the host calls a plugin, its graphs have usually just pushed the
/// plugin's buffers out of the caches; a store to a line that is not cached waits for the line
/// to be read first, so output buffers about to be written gain from this as much as inputs. Only
/// a hint: it never faults and changes no value.
#[inline]
pub fn prefetch<T>(data: &[T]) {
    #[cfg(target_arch = "x86_64")]
    {
        let start = data.as_ptr() as usize;
        let end = start + std::mem::size_of_val(data);
        let mut line = start & !63;
        while line < end {
            // SAFETY: a prefetch is only a hint and never faults, whatever the address.
            unsafe {
                std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                    line as *const i8,
                )
            };
            line += 64;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = data;
}

/// A plugin: one configured instance per [`Plugin::create`], one episode per [`Plugin::reset`],
/// one step per [`Plugin::process`].
pub trait Plugin: Sized + Send + 'static {
    /// What the plugin does; the host checks it against the kind the manifest asks for.
    const KIND: PluginKind;
    /// Stable identifier, ASCII without NUL, e.g. `"aeronav.hstf"` (checked at compile time).
    const ID: &'static str;
    /// Version string without NUL (checked at compile time).
    const VERSION: &'static str;

    /// Builds an instance from its JSON configuration (`null` when the manifest gives none).
    /// Invalid configuration should be a [`PluginError::Config`] naming the field; [`Config`]
    /// produces those.
    fn create(config: &serde_json::Value) -> Result<Self, PluginError>;

    /// Forgets all per-episode state, keeps the configuration.
    fn reset(&mut self);

    /// One step. `out` arrives empty but keeps the buffers of the previous call, so writing the
    /// same outputs in the same order every step allocates nothing.
    fn process(&mut self, inputs: &Inputs<'_>, out: &mut Outputs) -> Result<(), PluginError>;
}
