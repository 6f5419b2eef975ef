//! Shared by the fixture libraries: a trivial SDK plugin whose shims the hand-made (deliberately
//! broken) descriptors point at.

use aeronav_plugin_sdk::{Inputs, Outputs, Plugin, PluginError, PluginKind};

pub struct Echo;

impl Plugin for Echo {
    const KIND: PluginKind = PluginKind::Decision;
    const ID: &'static str = "test.echo";
    const VERSION: &'static str = "0.0.1";
    fn create(_: &serde_json::Value) -> Result<Self, PluginError> {
        Ok(Echo)
    }
    fn reset(&mut self) {}
    fn process(&mut self, _: &Inputs<'_>, out: &mut Outputs) -> Result<(), PluginError> {
        out.scalar::<i64>("ok", 1)
    }
}

/// A valid v1 descriptor for `Echo`, to be altered by each fixture.
pub const fn echo_descriptor(
    id: &'static std::ffi::CStr,
) -> aeronav_plugin_sdk::abi::ffi::PluginDescriptor {
    use aeronav_plugin_sdk::__private as p;
    p::PluginDescriptor {
        abi_version: 1,
        struct_size: std::mem::size_of::<p::PluginDescriptor>() as u32,
        kind: 3,
        reserved0: 0,
        id: id.as_ptr(),
        version: c"0.0.1".as_ptr(),
        create: Some(p::create::<Echo>),
        destroy: Some(p::destroy::<Echo>),
        reset: Some(p::reset::<Echo>),
        process: Some(p::process::<Echo>),
        last_error: Some(p::last_error::<Echo>),
    }
}
