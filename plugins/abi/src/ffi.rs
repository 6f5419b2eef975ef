//! `#[repr(C)]` mirror of `include/aeronav_plugin.h`, field for field. The comments on the C
//! header are normative; they are summarised here. The test `tests/c_header.rs` compiles the header
//! and checks that every size and offset agrees with these definitions.

use std::ffi::{c_char, c_void};

/// `aeronav_plugin_status`.
pub type Status = i32;
/// `aeronav_plugin_kind`.
pub type Kind = u32;
/// `aeronav_dtype`.
pub type DType = u32;

/// `aeronav_tensor`: a borrowed view of one named tensor.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct Tensor {
    /// NUL-terminated UTF-8, unique among the tensors of one call.
    pub name: *const c_char,
    /// One of the `AERONAV_DTYPE_*` codes.
    pub dtype: DType,
    /// `0 ..= AERONAV_TENSOR_MAX_NDIM`.
    pub ndim: u32,
    /// `ndim` non-negative extents; may be null when `ndim` is 0.
    pub shape: *const i64,
    /// Row-major elements aligned to the element size; may be null when `byte_len` is 0.
    pub data: *const c_void,
    /// `product(shape) * element size`.
    pub byte_len: u64,
}

/// `aeronav_plugin_instance`: opaque to the host.
#[repr(C)]
pub struct PluginInstance {
    _opaque: [u8; 0],
    // Not Send/Sync/Unpin by itself: only the plugin knows what is behind the pointer.
    _marker: std::marker::PhantomData<(*mut u8, std::marker::PhantomPinned)>,
}

/// `create`: see the header. Host-owned `error_buf` receives the message of a failure.
pub type CreateFn = unsafe extern "C" fn(
    config_json: *const c_char,
    config_len: usize,
    out_instance: *mut *mut PluginInstance,
    error_buf: *mut c_char,
    error_buf_len: usize,
) -> Status;

/// `destroy`: releases the instance; null is ignored.
pub type DestroyFn = unsafe extern "C" fn(instance: *mut PluginInstance);

/// `reset`: new episode; invalidates previous outputs; clears the poisoned state.
pub type ResetFn = unsafe extern "C" fn(instance: *mut PluginInstance) -> Status;

/// `process`: inputs are host-owned for this call; outputs are instance-owned until the next
/// process / reset / destroy on the same instance.
pub type ProcessFn = unsafe extern "C" fn(
    instance: *mut PluginInstance,
    inputs: *const Tensor,
    n_inputs: usize,
    outputs: *mut *const Tensor,
    n_outputs: *mut usize,
) -> Status;

/// `last_error`: instance-owned message of the last failed call, `""` after a success; never null.
pub type LastErrorFn = unsafe extern "C" fn(instance: *const PluginInstance) -> *const c_char;

/// `aeronav_plugin_entry_fn`: the type of the one exported symbol.
pub type EntryFn = unsafe extern "C" fn() -> *const PluginDescriptor;

/// The leading fields every descriptor version shares. A host reads these first, before it knows
/// how large the plugin's descriptor really is.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct DescriptorHeader {
    pub abi_version: u32,
    pub struct_size: u32,
}

/// `aeronav_plugin_descriptor`, version 1. Function pointers are `Option`s so that a host can
/// detect a null pointer without undefined behaviour (`Option<extern fn>` has the C pointer layout).
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct PluginDescriptor {
    pub abi_version: u32,
    pub struct_size: u32,
    pub kind: Kind,
    pub reserved0: u32,
    pub id: *const c_char,
    pub version: *const c_char,
    pub create: Option<CreateFn>,
    pub destroy: Option<DestroyFn>,
    pub reset: Option<ResetFn>,
    pub process: Option<ProcessFn>,
    pub last_error: Option<LastErrorFn>,
}

// A descriptor is immutable data in static storage that points at static strings and functions;
// sharing it between threads is what the ABI promises.
unsafe impl Sync for PluginDescriptor {}
unsafe impl Send for PluginDescriptor {}
