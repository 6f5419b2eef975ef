//! Test fixture: a descriptor with ABI version 2 (this host knows version 1); otherwise a working plugin.

#[path = "common/mod.rs"]
mod common;

use aeronav_plugin_sdk::__private::PluginDescriptor;

static DESCRIPTOR: PluginDescriptor = PluginDescriptor {
    abi_version: 2,
    ..common::echo_descriptor(c"test.wrong_abi")
};

#[no_mangle]
pub extern "C" fn aeronav_plugin_entry() -> *const PluginDescriptor {
    &DESCRIPTOR
}
