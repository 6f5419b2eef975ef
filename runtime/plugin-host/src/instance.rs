//! A configured plugin instance and the tensors that go in and come out of it.

use crate::library::Loaded;
use crate::search::PluginInfo;
use crate::{PluginError, StatusCode};
use aeronav_plugin_abi::{ffi, DType, Dim, Element, Shape, Status, TensorView};
use std::ffi::{c_char, CStr};
use std::ptr::NonNull;
use std::sync::Arc;

/// A borrowed, host-owned input tensor.
#[derive(Debug, Clone, Copy)]
pub struct TensorRef<'a> {
    view: TensorView<'a>,
}

impl<'a> TensorRef<'a> {
    /// `data` laid out row-major in `shape`; the element count must match.
    pub fn new<T: Element>(
        name: &'a str,
        shape: &[usize],
        data: &'a [T],
    ) -> Result<Self, PluginError> {
        TensorView::from_slice(name, shape, data)
            .map(|view| TensorRef { view })
            .map_err(|p| PluginError::Input {
                tensor: name.to_string(),
                problem: p.to_string(),
            })
    }

    /// A zero-dimensional tensor holding `*value`.
    pub fn scalar<T: Element>(name: &'a str, value: &'a T) -> Result<Self, PluginError> {
        TensorRef::new(name, &[], std::slice::from_ref(value))
    }

    /// UTF-8 text as a `u8 [n]` tensor.
    pub fn text(name: &'a str, text: &'a str) -> Result<Self, PluginError> {
        TensorRef::new(name, &[text.len()], text.as_bytes())
    }

    pub fn name(&self) -> &'a str {
        self.view.name
    }
}

/// An output tensor copied out of the plugin, independent of the instance.
#[derive(Debug, Clone, PartialEq)]
pub struct OwnedTensor {
    pub name: String,
    pub dtype: DType,
    pub shape: Vec<usize>,
    // u64 words keep every element type aligned.
    words: Vec<u64>,
    byte_len: usize,
}

impl OwnedTensor {
    fn from_view(v: &TensorView<'_>) -> OwnedTensor {
        let bytes = v.bytes();
        let mut words = vec![0u64; bytes.len().div_ceil(8)];
        // SAFETY: `words` has at least `bytes.len()` bytes; u64 has no invalid bit patterns.
        unsafe {
            std::ptr::copy_nonoverlapping(
                bytes.as_ptr(),
                words.as_mut_ptr() as *mut u8,
                bytes.len(),
            );
        }
        OwnedTensor {
            name: v.name.to_string(),
            dtype: v.dtype,
            shape: v.shape.dims().to_vec(),
            words,
            byte_len: bytes.len(),
        }
    }

    /// The elements, if the dtype is `T`'s.
    pub fn as_slice<T: Element>(&self) -> Option<&[T]> {
        (self.dtype == T::DTYPE).then(|| {
            // SAFETY: the words are 8-byte aligned (≥ any element's alignment) and hold
            // `byte_len` bytes copied from a validated tensor of dtype T.
            unsafe {
                std::slice::from_raw_parts(
                    self.words.as_ptr() as *const T,
                    self.byte_len / T::DTYPE.size(),
                )
            }
        })
    }
}

/// The outputs of one `process` call, borrowed from the plugin instance: valid until the next
/// call on it (the borrow checker enforces this). Use [`Outputs::to_owned`] to keep them longer.
pub struct Outputs<'a> {
    views: Vec<TensorView<'a>>,
    info: &'a PluginInfo,
}

impl<'a> Outputs<'a> {
    pub fn len(&self) -> usize {
        self.views.len()
    }

    pub fn is_empty(&self) -> bool {
        self.views.is_empty()
    }

    pub fn iter(&self) -> impl Iterator<Item = &TensorView<'a>> {
        self.views.iter()
    }

    pub fn get(&self, name: &str) -> Option<&TensorView<'a>> {
        self.views.iter().find(|v| v.name == name)
    }

    fn problem(&self, tensor: &str, problem: String) -> PluginError {
        PluginError::Output {
            kind: self.info.kind,
            id: self.info.id.clone(),
            tensor: tensor.to_string(),
            problem,
        }
    }

    /// The output `name`; an error listing the outputs present if it is missing.
    pub fn view(&self, name: &str) -> Result<&TensorView<'a>, PluginError> {
        self.get(name).ok_or_else(|| {
            let names: Vec<&str> = self.views.iter().map(|v| v.name).collect();
            self.problem(
                name,
                format!("missing; the plugin returned: {}", names.join(", ")),
            )
        })
    }

    /// The elements of output `name`, checked against dtype `T` and shape `spec`.
    pub fn tensor<T: Element>(&self, name: &str, spec: &[Dim]) -> Result<&'a [T], PluginError> {
        let v = self.view(name)?;
        v.expect::<T>(spec)
            .map_err(|p| self.problem(name, p.to_string()))
    }

    /// The elements and shape of output `name`, any shape, dtype `T`.
    pub fn array<T: Element>(&self, name: &str) -> Result<(Shape, &'a [T]), PluginError> {
        let v = self.view(name)?;
        let data = v
            .as_slice::<T>()
            .map_err(|p| self.problem(name, p.to_string()))?;
        Ok((v.shape, data))
    }

    /// A one-element output (shape `[]` or `[1]`).
    pub fn scalar<T: Element>(&self, name: &str) -> Result<T, PluginError> {
        let v = self.view(name)?;
        let data = v
            .as_slice::<T>()
            .map_err(|p| self.problem(name, p.to_string()))?;
        match data {
            [x] => Ok(*x),
            _ => Err(self.problem(
                name,
                format!("expected one element, found {}", v.describe()),
            )),
        }
    }

    /// A `u8 [n]` output as UTF-8 text.
    pub fn text(&self, name: &str) -> Result<&'a str, PluginError> {
        let bytes = self.tensor::<u8>(name, &[Dim::Any])?;
        std::str::from_utf8(bytes).map_err(|e| self.problem(name, format!("not valid UTF-8: {e}")))
    }

    /// Copies every output out of the plugin.
    pub fn to_owned(&self) -> Vec<OwnedTensor> {
        self.views.iter().map(OwnedTensor::from_view).collect()
    }
}

/// One configured plugin instance: created by `create` at load, `reset` per episode, `destroy`ed
/// when dropped. It may move between threads; calls on it are serialised by `&mut self`.
pub struct PluginInstance {
    lib: Arc<Loaded>,
    handle: NonNull<ffi::PluginInstance>,
    // Reused between calls so that building the raw inputs allocates nothing once warm.
    name_buf: Vec<u8>,
    shape_buf: Vec<i64>,
    raw: Vec<ffi::Tensor>,
}

// SAFETY: the ABI allows an instance to be moved between threads between calls; `&mut self`
// prevents overlapping calls. The library handle and function pointers are thread-safe.
unsafe impl Send for PluginInstance {}

/// How much of a failed `create`'s message the host keeps.
const CREATE_ERROR_BUF: usize = 4096;

impl PluginInstance {
    pub(crate) fn create(
        lib: Arc<Loaded>,
        config: &serde_json::Value,
    ) -> Result<PluginInstance, PluginError> {
        let json = if config.is_null() {
            Vec::new()
        } else {
            serde_json::to_vec(config).expect("a JSON value serialises")
        };
        let mut handle: *mut ffi::PluginInstance = std::ptr::null_mut();
        let mut buf = vec![0 as c_char; CREATE_ERROR_BUF];
        // SAFETY: the arguments follow the ABI: JSON bytes with their length, a writable out
        // pointer, a writable message buffer with its length.
        let status = unsafe {
            (lib.fns.create)(
                json.as_ptr() as *const c_char,
                json.len(),
                &mut handle,
                buf.as_mut_ptr(),
                buf.len(),
            )
        };
        let fail = |status: i32, message: String| PluginError::Create {
            path: lib.info.path.clone(),
            kind: lib.info.kind,
            id: lib.info.id.clone(),
            status: StatusCode(status),
            message,
        };
        if status != Status::Ok.code() {
            buf[CREATE_ERROR_BUF - 1] = 0;
            // SAFETY: NUL-terminated by the line above at the latest.
            let message = unsafe { CStr::from_ptr(buf.as_ptr()) }
                .to_string_lossy()
                .into_owned();
            return Err(fail(status, message));
        }
        let handle = NonNull::new(handle)
            .ok_or_else(|| fail(status, "returned AERONAV_PLUGIN_OK but no instance".into()))?;
        Ok(PluginInstance {
            lib,
            handle,
            name_buf: Vec::new(),
            shape_buf: Vec::new(),
            raw: Vec::new(),
        })
    }

    pub fn info(&self) -> &PluginInfo {
        &self.lib.info
    }

    fn last_error(&self) -> String {
        // SAFETY: the handle is live; the ABI says the result is a NUL-terminated string owned by
        // the instance (a null result, which breaks the ABI, is reported as such).
        unsafe {
            let p = (self.lib.fns.last_error)(self.handle.as_ptr());
            if p.is_null() {
                "(no message: last_error returned a null pointer)".to_string()
            } else {
                CStr::from_ptr(p).to_string_lossy().into_owned()
            }
        }
    }

    fn call_error(&self, call: &'static str, status: i32) -> PluginError {
        PluginError::Call {
            path: self.lib.info.path.clone(),
            kind: self.lib.info.kind,
            id: self.lib.info.id.clone(),
            call,
            status: StatusCode(status),
            message: self.last_error(),
        }
    }

    /// Starts a new episode (and clears the poisoned state a panic leaves behind).
    pub fn reset(&mut self) -> Result<(), PluginError> {
        // SAFETY: live handle, no concurrent call (&mut self).
        let status = unsafe { (self.lib.fns.reset)(self.handle.as_ptr()) };
        if status == Status::Ok.code() {
            Ok(())
        } else {
            Err(self.call_error("reset", status))
        }
    }

    /// Runs one step. The inputs are borrowed for the call only; the outputs are borrowed from the
    /// instance until the next call, and are validated (names, dtypes, sizes, alignment) first.
    pub fn process(&mut self, inputs: &[TensorRef<'_>]) -> Result<Outputs<'_>, PluginError> {
        self.name_buf.clear();
        self.shape_buf.clear();
        for t in inputs {
            self.name_buf.extend_from_slice(t.view.name.as_bytes());
            self.name_buf.push(0);
            self.shape_buf
                .extend(t.view.shape.dims().iter().map(|&d| d as i64));
        }
        self.raw.clear();
        let (mut name_at, mut shape_at) = (0, 0);
        for t in inputs {
            let ndim = t.view.shape.ndim();
            let bytes = t.view.bytes();
            self.raw.push(ffi::Tensor {
                // SAFETY (pointer arithmetic): offsets lie within the buffers filled above,
                // which are not modified again before the call.
                name: unsafe { self.name_buf.as_ptr().add(name_at) } as *const c_char,
                dtype: t.view.dtype.code(),
                ndim: ndim as u32,
                shape: unsafe { self.shape_buf.as_ptr().add(shape_at) },
                data: bytes.as_ptr() as *const std::ffi::c_void,
                byte_len: bytes.len() as u64,
            });
            name_at += t.view.name.len() + 1;
            shape_at += ndim;
        }
        let mut out_ptr: *const ffi::Tensor = std::ptr::null();
        let mut n_out: usize = 0;
        // SAFETY: live handle, no concurrent call; the raw inputs point into buffers and slices
        // that outlive the call.
        let status = unsafe {
            (self.lib.fns.process)(
                self.handle.as_ptr(),
                if self.raw.is_empty() {
                    std::ptr::null()
                } else {
                    self.raw.as_ptr()
                },
                self.raw.len(),
                &mut out_ptr,
                &mut n_out,
            )
        };
        if status != Status::Ok.code() {
            return Err(self.call_error("process", status));
        }
        let info = &self.lib.info;
        let malformed = |tensor: String, problem: String| PluginError::MalformedOutput {
            path: info.path.clone(),
            kind: info.kind,
            id: info.id.clone(),
            tensor,
            problem,
        };
        if n_out > 0 && out_ptr.is_null() {
            return Err(malformed(
                "list".into(),
                format!("the outputs pointer is null but n_outputs is {n_out}"),
            ));
        }
        let raw_out: &[ffi::Tensor] = if n_out == 0 {
            &[]
        } else {
            // SAFETY: the ABI promises n_out tensors at out_ptr, valid until the next call.
            unsafe { std::slice::from_raw_parts(out_ptr, n_out) }
        };
        let mut views = Vec::with_capacity(n_out);
        for (i, t) in raw_out.iter().enumerate() {
            // SAFETY: as above; each view is checked before any slice is formed.
            let v = unsafe { TensorView::from_raw(t) }.map_err(|(name, problem)| {
                let tensor = name.map_or_else(|| format!("#{i}"), |n| format!("`{n}`"));
                malformed(tensor, problem.to_string())
            })?;
            if views.iter().any(|w: &TensorView<'_>| w.name == v.name) {
                return Err(malformed(format!("`{}`", v.name), "returned twice".into()));
            }
            if let Some(problem) = non_finite(&v) {
                return Err(malformed(format!("`{}`", v.name), problem));
            }
            views.push(v);
        }
        Ok(Outputs { views, info })
    }
}

/// The first NaN or infinite element of a floating-point output, described. A plugin's floats feed
/// graphs and flight targets, where a NaN would travel silently (a NaN waypoint, a NaN feature that
/// poisons every later attention score), so the host refuses them at the boundary, naming the
/// tensor and the element.
fn non_finite(v: &TensorView<'_>) -> Option<String> {
    let (index, value) = match v.dtype {
        DType::F32 => v.as_slice::<f32>().ok().and_then(first_non_finite_f32),
        DType::F64 => v.as_slice::<f64>().ok().and_then(|d| {
            let i = d.iter().position(|x| !x.is_finite())?;
            Some((i, d[i]))
        }),
        _ => None,
    }?;
    Some(format!(
        "element {index} of {} is {value}; plugin outputs must be finite",
        v.describe()
    ))
}

/// The first f32 that is NaN or infinite. f32 outputs are scanned on every call (a crop tensor is
/// a megabyte), so blocks are checked branch-free, which vectorises, and only a bad block is
/// searched for the element. (f64 outputs are transforms and poses: a few elements.)
fn first_non_finite_f32(data: &[f32]) -> Option<(usize, f64)> {
    const BLOCK: usize = 4096;
    for (b, block) in data.chunks(BLOCK).enumerate() {
        if !all_finite_f32(block) {
            let i = block.iter().position(|x| !x.is_finite())?;
            return Some((b * BLOCK + i, block[i].into()));
        }
    }
    None
}

fn all_finite_f32(block: &[f32]) -> bool {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 is present.
        return unsafe { all_finite_f32_avx2(block) };
    }
    all_finite_f32_portable(block)
}

/// The same loop compiled for AVX2: eight floats per instruction instead of SSE2's four.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn all_finite_f32_avx2(block: &[f32]) -> bool {
    all_finite_f32_portable(block)
}

/// A float is NaN or infinite exactly when all its exponent bits are set.
#[inline(always)]
fn all_finite_f32_portable(block: &[f32]) -> bool {
    const EXPONENT: u32 = 0x7f80_0000;
    let bad = block.iter().fold(0u32, |bad, x| {
        bad | u32::from(x.to_bits() & EXPONENT == EXPONENT)
    });
    bad == 0
}

impl Drop for PluginInstance {
    fn drop(&mut self) {
        // SAFETY: the handle came from create and is destroyed exactly once; the library is kept
        // loaded by `self.lib` until after this returns.
        unsafe { (self.lib.fns.destroy)(self.handle.as_ptr()) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every kind of non-finite value is found wherever it sits (the first block, a later one,
    /// the short last block), and no finite value is taken for one.
    #[test]
    fn the_first_non_finite_f32_is_found_in_any_block() {
        let finite = [
            0.0,
            -0.0,
            f32::MIN_POSITIVE / 2.0,
            f32::MAX,
            f32::MIN,
            1.5e-40,
        ];
        let mut data: Vec<f32> = (0..10_000).map(|i| finite[i % finite.len()]).collect();
        assert_eq!(first_non_finite_f32(&data), None);
        assert!(all_finite_f32_portable(&data));
        for (at, bad) in [
            (0, f32::NAN),
            (4095, f32::INFINITY),
            (4096, f32::NEG_INFINITY),
            (9_999, -f32::NAN),
        ] {
            let kept = data[at];
            data[at] = bad;
            let later = (at + 1..data.len()).find(|i| i % 7 == 3);
            if let Some(l) = later {
                data[l] = f32::NAN;
            }
            let (index, value) = first_non_finite_f32(&data).expect("found");
            assert_eq!(index, at, "{bad} at {at}");
            assert_eq!(value.is_nan(), bad.is_nan());
            assert!(!all_finite_f32_portable(&data));
            data[at] = kept;
            if let Some(l) = later {
                data[l] = finite[l % finite.len()];
            }
        }
    }
}
