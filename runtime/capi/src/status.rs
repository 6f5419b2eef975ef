//! Status codes, the thread-local last error and the boundary guard that every exported function
//! runs its body in, so that no panic unwinds into C and every failure leaves a message.

use std::cell::RefCell;
use std::ffi::{c_char, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};

use aeronav_core::Error as CoreError;

/// Result of every fallible call. 0 is success; every other value comes with a message from
/// aeronav_last_error() on the calling thread.
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum aeronav_status {
    /// Success.
    AERONAV_OK = 0,
    /// A null or misaligned pointer, a handle that is not live (freed, or never returned by this
    /// library), a struct_size smaller than this library's structure, or a parameter out of range.
    AERONAV_ERR_INVALID_ARGUMENT = 1,
    /// Data the navigator refuses: an image whose size, stride or buffer length do not agree, a
    /// NaN or infinite pose, text that is not UTF-8, a missing landmark map for CityNav.
    AERONAV_ERR_INVALID_INPUT = 2,
    /// The bundle cannot be used: missing or unreadable files, a malformed manifest, a sha256
    /// mismatch, a graph that breaks its role's contract, a tokenizer that does not load.
    AERONAV_ERR_BUNDLE = 3,
    /// ONNX Runtime could not be loaded, or a graph failed while running.
    AERONAV_ERR_RUNTIME = 4,
    /// A plugin could not be found, loaded, configured, or failed while processing.
    AERONAV_ERR_PLUGIN = 5,
    /// The call is not valid in the episode's current state: a step after STOP, an answer with no
    /// question pending, or an episode poisoned by an earlier AERONAV_ERR_PANIC.
    AERONAV_ERR_STATE = 6,
    /// Another thread is inside a call on the same episode; nothing was done.
    AERONAV_ERR_BUSY = 7,
    /// An internal error (a panic) was caught at the boundary. The navigator is still usable; the
    /// episode it happened in is poisoned and only aeronav_episode_free() is valid on it.
    AERONAV_ERR_PANIC = 8,
}

pub use aeronav_status::*;

impl aeronav_status {
    pub(crate) const ALL: [aeronav_status; 9] = [
        AERONAV_OK,
        AERONAV_ERR_INVALID_ARGUMENT,
        AERONAV_ERR_INVALID_INPUT,
        AERONAV_ERR_BUNDLE,
        AERONAV_ERR_RUNTIME,
        AERONAV_ERR_PLUGIN,
        AERONAV_ERR_STATE,
        AERONAV_ERR_BUSY,
        AERONAV_ERR_PANIC,
    ];

    pub(crate) fn name(self) -> &'static CStr {
        match self {
            AERONAV_OK => c"AERONAV_OK",
            AERONAV_ERR_INVALID_ARGUMENT => c"AERONAV_ERR_INVALID_ARGUMENT",
            AERONAV_ERR_INVALID_INPUT => c"AERONAV_ERR_INVALID_INPUT",
            AERONAV_ERR_BUNDLE => c"AERONAV_ERR_BUNDLE",
            AERONAV_ERR_RUNTIME => c"AERONAV_ERR_RUNTIME",
            AERONAV_ERR_PLUGIN => c"AERONAV_ERR_PLUGIN",
            AERONAV_ERR_STATE => c"AERONAV_ERR_STATE",
            AERONAV_ERR_BUSY => c"AERONAV_ERR_BUSY",
            AERONAV_ERR_PANIC => c"AERONAV_ERR_PANIC",
        }
    }
}

/// A failed call: the status to return and the message for aeronav_last_error().
#[derive(Debug)]
pub(crate) struct Failure {
    pub status: aeronav_status,
    pub message: String,
}

impl Failure {
    pub fn new(status: aeronav_status, message: impl Into<String>) -> Failure {
        Failure {
            status,
            message: message.into(),
        }
    }

    pub fn argument(message: impl Into<String>) -> Failure {
        Failure::new(AERONAV_ERR_INVALID_ARGUMENT, message)
    }

    pub fn input(message: impl Into<String>) -> Failure {
        Failure::new(AERONAV_ERR_INVALID_INPUT, message)
    }

    pub fn state(message: impl Into<String>) -> Failure {
        Failure::new(AERONAV_ERR_STATE, message)
    }
}

impl From<CoreError> for Failure {
    fn from(e: CoreError) -> Failure {
        let status = match &e {
            CoreError::OrtLibrary { .. } | CoreError::Ort { .. } => AERONAV_ERR_RUNTIME,
            CoreError::Io { .. }
            | CoreError::Manifest { .. }
            | CoreError::BundleInvalid { .. }
            | CoreError::Role { .. }
            | CoreError::Tokenizer { .. } => AERONAV_ERR_BUNDLE,
            CoreError::Plugin(_) => AERONAV_ERR_PLUGIN,
            CoreError::InvalidInput { .. } => AERONAV_ERR_INVALID_INPUT,
        };
        Failure::new(status, e.to_string())
    }
}

pub(crate) type CallResult<T = ()> = Result<T, Failure>;

thread_local! {
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
}

/// Interior NULs cannot be represented in a C string; they become U+FFFD so nothing is lost silently.
pub(crate) fn to_cstring(text: &str) -> CString {
    match CString::new(text) {
        Ok(c) => c,
        Err(_) => CString::new(text.replace('\0', "\u{FFFD}")).unwrap_or_default(),
    }
}

pub(crate) fn set_last_error(message: &str) {
    let message = to_cstring(message);
    // During thread teardown the slot may be gone; there is then no caller left to read it.
    let _ = LAST_ERROR.try_with(|slot| *slot.borrow_mut() = message);
}

pub(crate) fn clear_last_error() {
    let _ = LAST_ERROR.try_with(|slot| {
        let mut slot = slot.borrow_mut();
        if !slot.as_bytes().is_empty() {
            *slot = CString::default();
        }
    });
}

pub(crate) fn last_error_ptr() -> *const c_char {
    LAST_ERROR
        .try_with(|slot| slot.borrow().as_ptr())
        .unwrap_or(c"".as_ptr())
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "a panic without a message".to_string()
    }
}

/// Runs an exported function's body: a panic becomes AERONAV_ERR_PANIC, a failure its status, and
/// the thread's last error is set (prefixed with the function's name) or cleared accordingly.
pub(crate) fn guard(function: &str, body: impl FnOnce() -> CallResult) -> aeronav_status {
    match catch_unwind(AssertUnwindSafe(body)) {
        Ok(Ok(())) => {
            clear_last_error();
            AERONAV_OK
        }
        Ok(Err(failure)) => {
            set_last_error(&format!("{function}: {}", failure.message));
            failure.status
        }
        Err(payload) => {
            let text = panic_message(payload.as_ref());
            // Dropping a payload can itself panic; keep that inside the boundary too.
            let _ = catch_unwind(AssertUnwindSafe(move || drop(payload)));
            set_last_error(&format!("{function}: internal error (panic): {text}"));
            AERONAV_ERR_PANIC
        }
    }
}

/// For functions that return a value rather than a status: `fallback` if the body panics.
pub(crate) fn guard_value<T>(fallback: T, body: impl FnOnce() -> T) -> T {
    match catch_unwind(AssertUnwindSafe(body)) {
        Ok(v) => v,
        Err(payload) => {
            let _ = catch_unwind(AssertUnwindSafe(move || drop(payload)));
            fallback
        }
    }
}
