//! The `extern "C"` shims behind [`crate::export_plugin!`]. Not a public API: the macro is.
//!
//! Every shim runs the plugin's code inside `catch_unwind`, so a panic becomes a status code and a
//! message, never an unwind into the host (which would abort the process).

use crate::{Inputs, Outputs, Plugin, PluginError};
use aeronav_plugin_abi::{ffi, Status, TensorView};
use std::any::Any;
use std::ffi::{c_char, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};

pub use aeronav_plugin_abi::ffi::PluginDescriptor;

/// What a host's instance pointer really points at.
struct Instance<P> {
    plugin: P,
    outputs: Outputs,
    raw_outputs: Vec<ffi::Tensor>,
    last_error: CString,
    /// Set by a panic in `process`: the plugin's state is unknown until `reset` succeeds.
    poisoned: Option<String>,
}

/// Copies `s` into a fixed array with a trailing NUL, at compile time. Rejects NUL and non-ASCII
/// bytes when `ascii_only`, NUL bytes otherwise.
pub const fn nul_terminated<const N: usize>(s: &str, ascii_only: bool) -> [u8; N] {
    let bytes = s.as_bytes();
    assert!(bytes.len() + 1 == N, "length mismatch");
    let mut out = [0u8; N];
    let mut i = 0;
    while i < bytes.len() {
        assert!(
            bytes[i] != 0,
            "plugin ID and VERSION must not contain NUL bytes"
        );
        assert!(!ascii_only || bytes[i] < 0x80, "plugin ID must be ASCII");
        out[i] = bytes[i];
        i += 1;
    }
    out
}

fn panic_message(payload: &(dyn Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "(a panic payload that is not a string)".to_string()
    }
}

/// A C string for any message: interior NUL bytes become U+FFFD.
fn c_message(message: &str) -> CString {
    CString::new(message.replace('\0', "\u{fffd}")).expect("NUL bytes replaced")
}

/// Writes `message` NUL-terminated into the host's buffer, cut on a character boundary.
unsafe fn write_error_buf(buf: *mut c_char, len: usize, message: &str) {
    if buf.is_null() || len == 0 {
        return;
    }
    let clean = message.replace('\0', "\u{fffd}");
    let mut end = clean.len().min(len - 1);
    while !clean.is_char_boundary(end) {
        end -= 1;
    }
    std::ptr::copy_nonoverlapping(clean.as_ptr(), buf as *mut u8, end);
    *buf.add(end) = 0;
}

/// Runs `f`, turning a panic into an `Err` carrying its message.
fn guarded<R>(f: impl FnOnce() -> R) -> Result<R, String> {
    catch_unwind(AssertUnwindSafe(f)).map_err(|p| {
        // Dropping the payload could itself panic; leak it rather than risk an abort.
        let message = panic_message(&*p);
        std::mem::forget(p);
        message
    })
}

/// `create` for plugin type `P`.
///
/// # Safety
/// The pointers must follow the ABI: `config_json` valid for `config_len` bytes (or null with 0),
/// `out_instance` writable, `error_buf` writable for `error_buf_len` bytes (or null with 0).
pub unsafe extern "C" fn create<P: Plugin>(
    config_json: *const c_char,
    config_len: usize,
    out_instance: *mut *mut ffi::PluginInstance,
    error_buf: *mut c_char,
    error_buf_len: usize,
) -> ffi::Status {
    let outcome = guarded(|| -> Result<Box<Instance<P>>, PluginError> {
        if out_instance.is_null() {
            return Err(PluginError::InvalidArgument("out_instance is null".into()));
        }
        *out_instance = std::ptr::null_mut();
        let config = if config_len == 0 {
            serde_json::Value::Null
        } else {
            if config_json.is_null() {
                return Err(PluginError::InvalidArgument(format!(
                    "config_json is null but config_len is {config_len}"
                )));
            }
            let bytes = std::slice::from_raw_parts(config_json as *const u8, config_len);
            serde_json::from_slice(bytes).map_err(|e| PluginError::ConfigSyntax(e.to_string()))?
        };
        let plugin = P::create(&config)?;
        Ok(Box::new(Instance {
            plugin,
            outputs: Outputs::new(),
            raw_outputs: Vec::new(),
            last_error: CString::default(),
            poisoned: None,
        }))
    });
    let (status, message) = match outcome {
        Ok(Ok(instance)) => {
            *out_instance = Box::into_raw(instance) as *mut ffi::PluginInstance;
            return Status::Ok.code();
        }
        Ok(Err(e)) => (e.status(), e.to_string()),
        Err(panic) => (
            Status::Panic,
            format!("plugin `{}` panicked in create: {panic}", P::ID),
        ),
    };
    write_error_buf(error_buf, error_buf_len, &message);
    status.code()
}

/// `destroy` for plugin type `P`.
///
/// # Safety
/// `instance` must be null or come from `create::<P>` and not have been destroyed.
pub unsafe extern "C" fn destroy<P: Plugin>(instance: *mut ffi::PluginInstance) {
    if instance.is_null() {
        return;
    }
    let boxed = Box::from_raw(instance as *mut Instance<P>);
    // A panicking Drop cannot be reported (destroy returns nothing); the rest of the instance is
    // leaked in that case, which is better than aborting the host.
    let _ = guarded(move || drop(boxed));
}

/// `reset` for plugin type `P`.
///
/// # Safety
/// `instance` must be null or a live instance of `P`, not used concurrently.
pub unsafe extern "C" fn reset<P: Plugin>(instance: *mut ffi::PluginInstance) -> ffi::Status {
    if instance.is_null() {
        return Status::InvalidArgument.code();
    }
    let inst = &mut *(instance as *mut Instance<P>);
    inst.outputs.clear();
    inst.raw_outputs.clear();
    match guarded(|| inst.plugin.reset()) {
        Ok(()) => {
            inst.poisoned = None;
            inst.last_error = CString::default();
            Status::Ok.code()
        }
        Err(panic) => {
            let message = format!("plugin `{}` panicked in reset: {panic}", P::ID);
            inst.poisoned = Some(message.clone());
            inst.last_error = c_message(&message);
            Status::Panic.code()
        }
    }
}

/// `process` for plugin type `P`.
///
/// # Safety
/// `instance` must be a live instance of `P`, not used concurrently; `inputs` must point to
/// `n_inputs` valid tensors (or be null with 0); `outputs` and `n_outputs` must be writable.
pub unsafe extern "C" fn process<P: Plugin>(
    instance: *mut ffi::PluginInstance,
    inputs: *const ffi::Tensor,
    n_inputs: usize,
    outputs: *mut *const ffi::Tensor,
    n_outputs: *mut usize,
) -> ffi::Status {
    if instance.is_null() {
        return Status::InvalidArgument.code();
    }
    let inst = &mut *(instance as *mut Instance<P>);
    inst.outputs.clear();
    inst.raw_outputs.clear();
    let fail = |inst: &mut Instance<P>, status: Status, message: &str| {
        inst.last_error = c_message(message);
        status.code()
    };
    if outputs.is_null() || n_outputs.is_null() {
        return fail(
            inst,
            Status::InvalidArgument,
            "invalid argument: outputs and n_outputs must not be null",
        );
    }
    *outputs = std::ptr::null();
    *n_outputs = 0;
    if let Some(why) = &inst.poisoned {
        let message = format!("instance is poisoned (call reset first): {why}");
        return fail(inst, Status::Poisoned, &message);
    }
    if n_inputs > 0 && inputs.is_null() {
        return fail(
            inst,
            Status::InvalidArgument,
            &format!("invalid argument: inputs is null but n_inputs is {n_inputs}"),
        );
    }
    let Instance {
        plugin,
        outputs: out,
        ..
    } = inst;
    let outcome = guarded(|| -> Result<(), PluginError> {
        let raw = if n_inputs == 0 {
            &[][..]
        } else {
            std::slice::from_raw_parts(inputs, n_inputs)
        };
        let mut views = Vec::with_capacity(raw.len());
        for (i, t) in raw.iter().enumerate() {
            match TensorView::from_raw(t) {
                Ok(v) => views.push(v),
                Err((name, problem)) => {
                    let tensor = name.unwrap_or_else(|| format!("#{i} (unnamed)"));
                    return Err(PluginError::input(tensor, problem.to_string()));
                }
            }
        }
        let inputs = Inputs::new(views)?;
        plugin.process(&inputs, out)
    });
    match outcome {
        Ok(Ok(())) => {
            inst.outputs.raw_views(&mut inst.raw_outputs);
            inst.last_error = CString::default();
            *outputs = if inst.raw_outputs.is_empty() {
                std::ptr::null()
            } else {
                inst.raw_outputs.as_ptr()
            };
            *n_outputs = inst.raw_outputs.len();
            Status::Ok.code()
        }
        Ok(Err(e)) => {
            inst.outputs.clear();
            fail(inst, e.status(), &e.to_string())
        }
        Err(panic) => {
            let message = format!("plugin `{}` panicked in process: {panic}", P::ID);
            inst.outputs.clear();
            inst.poisoned = Some(message.clone());
            fail(inst, Status::Panic, &message)
        }
    }
}

/// `last_error` for plugin type `P`.
///
/// # Safety
/// `instance` must be null or a live instance of `P`.
pub unsafe extern "C" fn last_error<P: Plugin>(
    instance: *const ffi::PluginInstance,
) -> *const c_char {
    if instance.is_null() {
        return c"invalid argument: the instance pointer is null".as_ptr();
    }
    (*(instance as *const Instance<P>)).last_error.as_ptr()
}

/// Exports a [`Plugin`](crate::Plugin) type through the ABI: emits the static descriptor and the
/// `aeronav_plugin_entry` symbol. Use once per plugin crate, at the crate root.
#[macro_export]
macro_rules! export_plugin {
    ($plugin:ty) => {
        const _: () = {
            const ID_LEN: usize = <$plugin as $crate::Plugin>::ID.len() + 1;
            const VERSION_LEN: usize = <$plugin as $crate::Plugin>::VERSION.len() + 1;
            static ID: [u8; ID_LEN] =
                $crate::__private::nul_terminated::<ID_LEN>(<$plugin as $crate::Plugin>::ID, true);
            static VERSION: [u8; VERSION_LEN] = $crate::__private::nul_terminated::<VERSION_LEN>(
                <$plugin as $crate::Plugin>::VERSION,
                false,
            );
            static DESCRIPTOR: $crate::__private::PluginDescriptor =
                $crate::__private::PluginDescriptor {
                    abi_version: $crate::abi::ABI_VERSION,
                    struct_size: ::core::mem::size_of::<$crate::__private::PluginDescriptor>()
                        as u32,
                    kind: <$plugin as $crate::Plugin>::KIND.code(),
                    reserved0: 0,
                    id: &ID as *const [u8; ID_LEN] as *const ::core::ffi::c_char,
                    version: &VERSION as *const [u8; VERSION_LEN] as *const ::core::ffi::c_char,
                    create: Some($crate::__private::create::<$plugin>),
                    destroy: Some($crate::__private::destroy::<$plugin>),
                    reset: Some($crate::__private::reset::<$plugin>),
                    process: Some($crate::__private::process::<$plugin>),
                    last_error: Some($crate::__private::last_error::<$plugin>),
                };

            /// The plugin ABI's entry point: returns this plugin's static descriptor.
            #[no_mangle]
            pub extern "C" fn aeronav_plugin_entry() -> *const $crate::__private::PluginDescriptor {
                &DESCRIPTOR
            }
        };
    };
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Config, Dim, PluginKind};
    use std::ffi::CStr;

    /// Doubles `x`; panics when asked to; counts calls per episode.
    struct Doubler {
        calls: i64,
        limit: usize,
    }

    impl Plugin for Doubler {
        const KIND: PluginKind = PluginKind::Decision;
        const ID: &'static str = "test.doubler";
        const VERSION: &'static str = "1.2.3";
        fn create(config: &serde_json::Value) -> Result<Self, PluginError> {
            let c = Config::new(config)?;
            let limit = c.usize_in("limit", 4, 1, 8)?;
            c.finish()?;
            Ok(Doubler { calls: 0, limit })
        }
        fn reset(&mut self) {
            self.calls = 0;
        }
        fn process(&mut self, inputs: &Inputs<'_>, out: &mut Outputs) -> Result<(), PluginError> {
            if inputs.get("boom").is_some() {
                panic!("asked to panic");
            }
            let x = inputs.tensor::<f32>("x", &[Dim::Any])?;
            if x.data.len() > self.limit {
                return Err(PluginError::input(
                    "x",
                    format!("more than {} elements", self.limit),
                ));
            }
            self.calls += 1;
            let y = out.alloc::<f32>("y", &[x.data.len()])?;
            for (d, s) in y.iter_mut().zip(x.data) {
                *d = 2.0 * s;
            }
            out.scalar("calls", self.calls)
        }
    }

    crate::export_plugin!(Doubler);

    extern "C" {
        // The symbol the macro emitted above, looked up the way a C host would declare it.
        fn aeronav_plugin_entry() -> *const PluginDescriptor;
    }

    fn descriptor() -> &'static PluginDescriptor {
        unsafe { &*aeronav_plugin_entry() }
    }

    unsafe fn new_instance(config: &str) -> Result<*mut ffi::PluginInstance, (Status, String)> {
        let d = descriptor();
        let mut inst = std::ptr::null_mut();
        let mut buf = [0 as c_char; 128];
        let status = (d.create.unwrap())(
            config.as_ptr() as *const c_char,
            config.len(),
            &mut inst,
            buf.as_mut_ptr(),
            buf.len(),
        );
        if status == 0 {
            Ok(inst)
        } else {
            let msg = CStr::from_ptr(buf.as_ptr()).to_str().unwrap().to_string();
            Err((Status::from_code(status).unwrap(), msg))
        }
    }

    unsafe fn run(
        inst: *mut ffi::PluginInstance,
        tensors: &[ffi::Tensor],
    ) -> Result<Vec<TensorView<'static>>, (Status, String)> {
        let d = descriptor();
        let mut out = std::ptr::null();
        let mut n = 0;
        let status = (d.process.unwrap())(inst, tensors.as_ptr(), tensors.len(), &mut out, &mut n);
        if status != 0 {
            let msg = CStr::from_ptr((d.last_error.unwrap())(inst))
                .to_str()
                .unwrap()
                .to_string();
            assert!(out.is_null() && n == 0);
            return Err((Status::from_code(status).unwrap(), msg));
        }
        let raw = std::slice::from_raw_parts(out, n);
        Ok(raw
            .iter()
            .map(|t| TensorView::from_raw(t).unwrap())
            .collect())
    }

    fn tensor(name: &CStr, shape: &[i64], data: &[f32]) -> ffi::Tensor {
        ffi::Tensor {
            name: name.as_ptr(),
            dtype: 2,
            ndim: shape.len() as u32,
            shape: shape.as_ptr(),
            data: data.as_ptr() as *const std::ffi::c_void,
            byte_len: (data.len() * 4) as u64,
        }
    }

    #[test]
    fn descriptor_fields() {
        let d = descriptor();
        assert_eq!(d.abi_version, 1);
        assert_eq!(d.struct_size, aeronav_plugin_abi::DESCRIPTOR_V1_SIZE);
        assert_eq!(d.kind, 3);
        let id = unsafe { CStr::from_ptr(d.id) };
        assert_eq!(id.to_str().unwrap(), "test.doubler");
        assert_eq!(
            unsafe { CStr::from_ptr(d.version) }.to_str().unwrap(),
            "1.2.3"
        );
    }

    #[test]
    fn full_life_cycle_through_the_shims() {
        unsafe {
            let inst = new_instance(r#"{"limit": 3}"#).unwrap();
            let x = c"x";
            let shape = [3i64];
            let data = [1.0f32, 2.0, 3.5];
            let outs = run(inst, &[tensor(x, &shape, &data)]).unwrap();
            assert_eq!(outs[0].name, "y");
            assert_eq!(outs[0].as_slice::<f32>().unwrap(), &[2.0, 4.0, 7.0]);
            assert_eq!(outs[1].as_slice::<i64>().unwrap(), &[1]);
            let outs = run(inst, &[tensor(x, &shape, &data)]).unwrap();
            assert_eq!(outs[1].as_slice::<i64>().unwrap(), &[2]);

            let long = [0.0f32; 4];
            let (status, msg) = run(inst, &[tensor(x, &[4], &long)]).unwrap_err();
            assert_eq!(status, Status::InvalidInput);
            assert_eq!(msg, "input tensor `x`: more than 3 elements");

            let mut bad = tensor(x, &shape, &data);
            bad.byte_len = 8;
            let (status, msg) = run(inst, &[bad]).unwrap_err();
            assert_eq!(status, Status::InvalidInput);
            assert!(msg.contains("byte_len is 8"), "{msg}");

            assert_eq!((descriptor().reset.unwrap())(inst), 0);
            let outs = run(inst, &[tensor(x, &shape, &data)]).unwrap();
            assert_eq!(
                outs[1].as_slice::<i64>().unwrap(),
                &[1],
                "reset restarts the count"
            );
            (descriptor().destroy.unwrap())(inst);
        }
    }

    #[test]
    fn a_panic_becomes_a_status_and_poisons_until_reset() {
        unsafe {
            let inst = new_instance("").unwrap();
            let boom = c"boom";
            let d = [0.0f32];
            let (status, msg) = run(inst, &[tensor(boom, &[1], &d)]).unwrap_err();
            assert_eq!(status, Status::Panic);
            assert_eq!(
                msg,
                "plugin `test.doubler` panicked in process: asked to panic"
            );
            let x = c"x";
            let (status, msg) = run(inst, &[tensor(x, &[1], &d)]).unwrap_err();
            assert_eq!(status, Status::Poisoned);
            assert!(
                msg.starts_with("instance is poisoned (call reset first)"),
                "{msg}"
            );
            assert_eq!((descriptor().reset.unwrap())(inst), 0);
            assert!(run(inst, &[tensor(x, &[1], &d)]).is_ok());
            (descriptor().destroy.unwrap())(inst);
        }
    }

    #[test]
    fn create_errors_land_in_the_host_buffer() {
        unsafe {
            let (status, msg) = new_instance(r#"{"limit": 0}"#).unwrap_err();
            assert_eq!(status, Status::InvalidConfig);
            assert_eq!(
                msg,
                "invalid configuration: field `limit`: must be in 1..=8, found 0"
            );
            let (status, msg) = new_instance("{nope").unwrap_err();
            assert_eq!(status, Status::InvalidConfig);
            assert!(
                msg.starts_with("invalid configuration: the JSON text does not parse"),
                "{msg}"
            );
            // A tiny buffer truncates on a character boundary and stays NUL-terminated.
            let mut small = [0x7f as c_char; 5];
            let mut inst = std::ptr::null_mut();
            let cfg = r#"{"lïmit": 1}"#;
            let status = (descriptor().create.unwrap())(
                cfg.as_ptr() as *const c_char,
                cfg.len(),
                &mut inst,
                small.as_mut_ptr(),
                small.len(),
            );
            assert_eq!(status, Status::InvalidConfig.code());
            assert!(inst.is_null());
            assert_eq!(CStr::from_ptr(small.as_ptr()).to_str().unwrap(), "inva");
        }
    }

    #[test]
    fn null_arguments_are_errors_not_crashes() {
        unsafe {
            let d = descriptor();
            assert_eq!(
                (d.reset.unwrap())(std::ptr::null_mut()),
                Status::InvalidArgument.code()
            );
            let mut out = std::ptr::null();
            let mut n = 0;
            assert_eq!(
                (d.process.unwrap())(std::ptr::null_mut(), std::ptr::null(), 0, &mut out, &mut n),
                Status::InvalidArgument.code()
            );
            assert!(!(d.last_error.unwrap())(std::ptr::null()).is_null());
            (d.destroy.unwrap())(std::ptr::null_mut());
            let inst = new_instance("{}").unwrap();
            assert_eq!(
                (d.process.unwrap())(inst, std::ptr::null(), 2, &mut out, &mut n),
                Status::InvalidArgument.code()
            );
            let s = (d.create.unwrap())(
                std::ptr::null(),
                3,
                &mut std::ptr::null_mut(),
                std::ptr::null_mut(),
                0,
            );
            assert_eq!(s, Status::InvalidArgument.code());
            (d.destroy.unwrap())(inst);
        }
    }

    #[test]
    fn truncation_respects_utf8() {
        let mut buf = [1 as c_char; 4];
        unsafe { write_error_buf(buf.as_mut_ptr(), buf.len(), "aé€") };
        let s = unsafe { CStr::from_ptr(buf.as_ptr()) };
        assert_eq!(s.to_str().unwrap(), "aé");
    }
}
