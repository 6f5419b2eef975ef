//! Test fixture: a descriptor with a struct_size (16) smaller than the v1 descriptor; otherwise a working plugin.

#[path = "common/mod.rs"]
mod common;

use aeronav_plugin_sdk::__private::PluginDescriptor;

static DESCRIPTOR: PluginDescriptor = PluginDescriptor {
    struct_size: 16,
    ..common::echo_descriptor(c"test.short_struct")
};

#[no_mangle]
pub extern "C" fn aeronav_plugin_entry() -> *const PluginDescriptor {
    &DESCRIPTOR
}
