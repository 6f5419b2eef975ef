//! Test fixture written against the raw ABI (no SDK): a plugin whose `process` returns malformed
//! outputs, chosen by its configuration (`{"bad": "byte_len" | "dtype" | "null_list" |
//! "duplicate" | "null_name" | "status" | "nan" | "infinity"}`), to show that the host validates
//! what plugins return.

use aeronav_plugin_sdk::abi::ffi;
use std::ffi::{c_char, c_void};

struct Instance {
    bad: &'static str,
    shape: [i64; 1],
    data: [f32; 2],
    outputs: [ffi::Tensor; 2],
}

const MODES: [&str; 8] = [
    "byte_len",
    "dtype",
    "null_list",
    "duplicate",
    "null_name",
    "status",
    "nan",
    "infinity",
];

unsafe extern "C" fn create(
    config: *const c_char,
    len: usize,
    out: *mut *mut ffi::PluginInstance,
    _err: *mut c_char,
    _err_len: usize,
) -> ffi::Status {
    let text = std::slice::from_raw_parts(config as *const u8, len);
    let text = std::str::from_utf8(text).unwrap_or("");
    let bad = MODES
        .iter()
        .copied()
        .find(|m| text.contains(m))
        .unwrap_or("byte_len");
    let empty = ffi::Tensor {
        name: std::ptr::null(),
        dtype: 0,
        ndim: 0,
        shape: std::ptr::null(),
        data: std::ptr::null(),
        byte_len: 0,
    };
    let inst = Box::new(Instance {
        bad,
        shape: [2],
        data: [1.0, 2.0],
        outputs: [empty, empty],
    });
    *out = Box::into_raw(inst) as *mut ffi::PluginInstance;
    0
}

unsafe extern "C" fn destroy(instance: *mut ffi::PluginInstance) {
    if !instance.is_null() {
        drop(Box::from_raw(instance as *mut Instance));
    }
}

unsafe extern "C" fn reset(_: *mut ffi::PluginInstance) -> ffi::Status {
    0
}

unsafe extern "C" fn process(
    instance: *mut ffi::PluginInstance,
    _inputs: *const ffi::Tensor,
    _n: usize,
    outputs: *mut *const ffi::Tensor,
    n_outputs: *mut usize,
) -> ffi::Status {
    let inst = &mut *(instance as *mut Instance);
    let good = ffi::Tensor {
        name: c"values".as_ptr(),
        dtype: 2,
        ndim: 1,
        shape: inst.shape.as_ptr(),
        data: inst.data.as_ptr() as *const c_void,
        byte_len: 8,
    };
    inst.outputs = [good, good];
    let mut n = 1;
    match inst.bad {
        "byte_len" => inst.outputs[0].byte_len = 12,
        "dtype" => inst.outputs[0].dtype = 42,
        "null_name" => inst.outputs[0].name = std::ptr::null(),
        "duplicate" => n = 2,
        "nan" => inst.data[1] = f32::NAN,
        "infinity" => inst.data[0] = f32::NEG_INFINITY,
        "null_list" => {
            *outputs = std::ptr::null();
            *n_outputs = 1;
            return 0;
        }
        _ => return 77, // a status code the ABI does not define
    }
    *outputs = inst.outputs.as_ptr();
    *n_outputs = n;
    0
}

unsafe extern "C" fn last_error(_: *const ffi::PluginInstance) -> *const c_char {
    c"something odd happened".as_ptr()
}

static DESCRIPTOR: ffi::PluginDescriptor = ffi::PluginDescriptor {
    abi_version: 1,
    struct_size: std::mem::size_of::<ffi::PluginDescriptor>() as u32,
    kind: 1,
    reserved0: 0,
    id: c"test.bad_output".as_ptr(),
    version: c"0.0.1".as_ptr(),
    create: Some(create),
    destroy: Some(destroy),
    reset: Some(reset),
    process: Some(process),
    last_error: Some(last_error),
};

#[no_mangle]
pub extern "C" fn aeronav_plugin_entry() -> *const ffi::PluginDescriptor {
    &DESCRIPTOR
}
