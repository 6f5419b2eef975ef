//! Test fixture: a descriptor with an unknown plugin kind (99); otherwise a working plugin.

#[path = "common/mod.rs"]
mod common;

use aeronav_plugin_sdk::__private::PluginDescriptor;

static DESCRIPTOR: PluginDescriptor = PluginDescriptor {
    kind: 99,
    ..common::echo_descriptor(c"test.bad_kind")
};

#[no_mangle]
pub extern "C" fn aeronav_plugin_entry() -> *const PluginDescriptor {
    &DESCRIPTOR
}
