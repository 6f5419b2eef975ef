//! Compiles `include/aeronav_plugin.h` with the system C compiler and checks that every size,
//! offset and constant of the header agrees with the Rust mirror. A C compiler is required (the
//! project's C example needs one too); its absence fails the test rather than skipping it.

use aeronav_plugin_abi::{
    ffi, DType, PluginKind, Status, ABI_VERSION, DESCRIPTOR_V1_SIZE, MAX_NDIM,
};
use std::collections::BTreeMap;
use std::mem::{offset_of, size_of};
use std::path::PathBuf;
use std::process::Command;

const PROBE: &str = r#"
#include <stdio.h>
#include "aeronav_plugin.h"
#define P(name, value) printf("%s=%lld\n", name, (long long)(value))
int main(void) {
    P("abi_version", AERONAV_PLUGIN_ABI_VERSION);
    P("max_ndim", AERONAV_TENSOR_MAX_NDIM);
    P("v1_size", AERONAV_PLUGIN_DESCRIPTOR_V1_SIZE);
    P("sizeof_descriptor", sizeof(aeronav_plugin_descriptor));
    P("sizeof_tensor", sizeof(aeronav_tensor));
    P("sizeof_status", sizeof(aeronav_plugin_status));
    P("tensor.name", offsetof(aeronav_tensor, name));
    P("tensor.dtype", offsetof(aeronav_tensor, dtype));
    P("tensor.ndim", offsetof(aeronav_tensor, ndim));
    P("tensor.shape", offsetof(aeronav_tensor, shape));
    P("tensor.data", offsetof(aeronav_tensor, data));
    P("tensor.byte_len", offsetof(aeronav_tensor, byte_len));
    P("desc.abi_version", offsetof(aeronav_plugin_descriptor, abi_version));
    P("desc.struct_size", offsetof(aeronav_plugin_descriptor, struct_size));
    P("desc.kind", offsetof(aeronav_plugin_descriptor, kind));
    P("desc.reserved0", offsetof(aeronav_plugin_descriptor, reserved0));
    P("desc.id", offsetof(aeronav_plugin_descriptor, id));
    P("desc.version", offsetof(aeronav_plugin_descriptor, version));
    P("desc.create", offsetof(aeronav_plugin_descriptor, create));
    P("desc.destroy", offsetof(aeronav_plugin_descriptor, destroy));
    P("desc.reset", offsetof(aeronav_plugin_descriptor, reset));
    P("desc.process", offsetof(aeronav_plugin_descriptor, process));
    P("desc.last_error", offsetof(aeronav_plugin_descriptor, last_error));
    P("status.ok", AERONAV_PLUGIN_OK);
    P("status.invalid_argument", AERONAV_PLUGIN_ERR_INVALID_ARGUMENT);
    P("status.invalid_config", AERONAV_PLUGIN_ERR_INVALID_CONFIG);
    P("status.invalid_input", AERONAV_PLUGIN_ERR_INVALID_INPUT);
    P("status.failed", AERONAV_PLUGIN_ERR_FAILED);
    P("status.panic", AERONAV_PLUGIN_ERR_PANIC);
    P("status.poisoned", AERONAV_PLUGIN_ERR_POISONED);
    P("kind.map_builder", AERONAV_PLUGIN_KIND_MAP_BUILDER);
    P("kind.history_cropper", AERONAV_PLUGIN_KIND_HISTORY_CROPPER);
    P("kind.decision", AERONAV_PLUGIN_KIND_DECISION);
    P("kind.action_grouping", AERONAV_PLUGIN_KIND_ACTION_GROUPING);
    P("dtype.u8", AERONAV_DTYPE_U8);
    P("dtype.f32", AERONAV_DTYPE_F32);
    P("dtype.f64", AERONAV_DTYPE_F64);
    P("dtype.i32", AERONAV_DTYPE_I32);
    P("dtype.i64", AERONAV_DTYPE_I64);
    return 0;
}
"#;

fn c_values() -> BTreeMap<String, i64> {
    let dir = tempfile::tempdir().expect("temp dir");
    let src = dir.path().join("probe.c");
    let exe = dir.path().join("probe");
    std::fs::write(&src, PROBE).unwrap();
    let include = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("include");
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".to_string());
    let out = Command::new(&cc)
        .args(["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I"])
        .arg(&include)
        .arg(&src)
        .arg("-o")
        .arg(&exe)
        .output()
        .unwrap_or_else(|e| panic!("cannot run the C compiler `{cc}`: {e}"));
    assert!(
        out.status.success(),
        "the header does not compile cleanly:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = Command::new(&exe).output().unwrap();
    assert!(run.status.success());
    String::from_utf8(run.stdout)
        .unwrap()
        .lines()
        .map(|l| {
            let (k, v) = l.split_once('=').unwrap();
            (k.to_string(), v.parse().unwrap())
        })
        .collect()
}

#[test]
fn header_and_rust_mirror_agree() {
    let c = c_values();
    let rust: Vec<(&str, i64)> = vec![
        ("abi_version", ABI_VERSION as i64),
        ("max_ndim", MAX_NDIM as i64),
        ("v1_size", DESCRIPTOR_V1_SIZE as i64),
        (
            "sizeof_descriptor",
            size_of::<ffi::PluginDescriptor>() as i64,
        ),
        ("sizeof_tensor", size_of::<ffi::Tensor>() as i64),
        ("sizeof_status", size_of::<ffi::Status>() as i64),
        ("tensor.name", offset_of!(ffi::Tensor, name) as i64),
        ("tensor.dtype", offset_of!(ffi::Tensor, dtype) as i64),
        ("tensor.ndim", offset_of!(ffi::Tensor, ndim) as i64),
        ("tensor.shape", offset_of!(ffi::Tensor, shape) as i64),
        ("tensor.data", offset_of!(ffi::Tensor, data) as i64),
        ("tensor.byte_len", offset_of!(ffi::Tensor, byte_len) as i64),
        (
            "desc.abi_version",
            offset_of!(ffi::PluginDescriptor, abi_version) as i64,
        ),
        (
            "desc.struct_size",
            offset_of!(ffi::PluginDescriptor, struct_size) as i64,
        ),
        ("desc.kind", offset_of!(ffi::PluginDescriptor, kind) as i64),
        (
            "desc.reserved0",
            offset_of!(ffi::PluginDescriptor, reserved0) as i64,
        ),
        ("desc.id", offset_of!(ffi::PluginDescriptor, id) as i64),
        (
            "desc.version",
            offset_of!(ffi::PluginDescriptor, version) as i64,
        ),
        (
            "desc.create",
            offset_of!(ffi::PluginDescriptor, create) as i64,
        ),
        (
            "desc.destroy",
            offset_of!(ffi::PluginDescriptor, destroy) as i64,
        ),
        (
            "desc.reset",
            offset_of!(ffi::PluginDescriptor, reset) as i64,
        ),
        (
            "desc.process",
            offset_of!(ffi::PluginDescriptor, process) as i64,
        ),
        (
            "desc.last_error",
            offset_of!(ffi::PluginDescriptor, last_error) as i64,
        ),
        ("status.ok", Status::Ok.code() as i64),
        (
            "status.invalid_argument",
            Status::InvalidArgument.code() as i64,
        ),
        ("status.invalid_config", Status::InvalidConfig.code() as i64),
        ("status.invalid_input", Status::InvalidInput.code() as i64),
        ("status.failed", Status::Failed.code() as i64),
        ("status.panic", Status::Panic.code() as i64),
        ("status.poisoned", Status::Poisoned.code() as i64),
        ("kind.map_builder", PluginKind::MapBuilder.code() as i64),
        (
            "kind.history_cropper",
            PluginKind::HistoryCropper.code() as i64,
        ),
        ("kind.decision", PluginKind::Decision.code() as i64),
        (
            "kind.action_grouping",
            PluginKind::ActionGrouping.code() as i64,
        ),
        ("dtype.u8", DType::U8.code() as i64),
        ("dtype.f32", DType::F32.code() as i64),
        ("dtype.f64", DType::F64.code() as i64),
        ("dtype.i32", DType::I32.code() as i64),
        ("dtype.i64", DType::I64.code() as i64),
    ];
    assert_eq!(c.len(), rust.len(), "probe prints every checked item");
    for (key, value) in rust {
        assert_eq!(c.get(key), Some(&value), "`{key}`: C header vs Rust mirror");
    }
}
