//! Test fixture: a shared library that is not an aeronav plugin (no `aeronav_plugin_entry`).

#[no_mangle]
pub extern "C" fn aeronav_plugin_entry_misspelt() -> i32 {
    0
}
