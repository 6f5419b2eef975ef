//! Plugin-owned output tensors, kept alive between calls and reused to avoid allocation.

use crate::PluginError;
use aeronav_plugin_abi::{ffi, Element, Shape, TensorView, MAX_NDIM};
use std::ffi::CString;

#[doc(hidden)]
pub enum OutputBuffer {
    U8(Vec<u8>),
    F32(Vec<f32>),
    F64(Vec<f64>),
    I32(Vec<i32>),
    I64(Vec<i64>),
}

/// Element types a plugin can output.
pub trait OutputElement: Element + Default {
    #[doc(hidden)]
    fn vec_mut(buffer: &mut OutputBuffer) -> Option<&mut Vec<Self>>;
    #[doc(hidden)]
    fn slice(buffer: &OutputBuffer) -> Option<&[Self]>;
    #[doc(hidden)]
    fn new_buffer() -> OutputBuffer;
}

macro_rules! output_element {
    ($t:ty, $variant:ident) => {
        impl OutputElement for $t {
            fn vec_mut(buffer: &mut OutputBuffer) -> Option<&mut Vec<Self>> {
                match buffer {
                    OutputBuffer::$variant(v) => Some(v),
                    _ => None,
                }
            }
            fn slice(buffer: &OutputBuffer) -> Option<&[Self]> {
                match buffer {
                    OutputBuffer::$variant(v) => Some(v),
                    _ => None,
                }
            }
            fn new_buffer() -> OutputBuffer {
                OutputBuffer::$variant(Vec::new())
            }
        }
    };
}
output_element!(u8, U8);
output_element!(f32, F32);
output_element!(f64, F64);
output_element!(i32, I32);
output_element!(i64, I64);

struct Slot {
    name: CString,
    shape: Shape,
    shape_i64: [i64; MAX_NDIM],
    buffer: OutputBuffer,
}

impl Slot {
    fn view(&self) -> TensorView<'_> {
        let name = self.name.to_str().expect("slot names are checked UTF-8");
        let dims = self.shape.dims();
        let view = match &self.buffer {
            OutputBuffer::U8(v) => TensorView::from_slice(name, dims, v),
            OutputBuffer::F32(v) => TensorView::from_slice(name, dims, v),
            OutputBuffer::F64(v) => TensorView::from_slice(name, dims, v),
            OutputBuffer::I32(v) => TensorView::from_slice(name, dims, v),
            OutputBuffer::I64(v) => TensorView::from_slice(name, dims, v),
        };
        view.expect("slot shape and length agree by construction")
    }

    fn raw(&self) -> ffi::Tensor {
        let (dtype, data, bytes) = match &self.buffer {
            OutputBuffer::U8(v) => (u8::DTYPE, v.as_ptr(), v.len()),
            OutputBuffer::F32(v) => (f32::DTYPE, v.as_ptr() as *const u8, v.len() * 4),
            OutputBuffer::F64(v) => (f64::DTYPE, v.as_ptr() as *const u8, v.len() * 8),
            OutputBuffer::I32(v) => (i32::DTYPE, v.as_ptr() as *const u8, v.len() * 4),
            OutputBuffer::I64(v) => (i64::DTYPE, v.as_ptr() as *const u8, v.len() * 8),
        };
        ffi::Tensor {
            name: self.name.as_ptr(),
            dtype: dtype.code(),
            ndim: self.shape.ndim() as u32,
            shape: self.shape_i64.as_ptr(),
            data: data as *const std::ffi::c_void,
            byte_len: bytes as u64,
        }
    }
}

/// The outputs of one `process` call. Writing the same names in the same order every call reuses
/// the previous buffers.
pub struct Outputs {
    slots: Vec<Slot>,
    used: usize,
    call: CallId,
}

/// One call's use of one [`Outputs`]: a buffer that call `c` got from
/// [`Outputs::alloc_for_overwrite`] comes back unchanged in call `c.next()` when the plugin asks
/// for the same name with the same element count. No two `Outputs` share an id, so a plugin that
/// keeps a `CallId` can tell whether the buffer it is given is the one it wrote last.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CallId {
    outputs: u64,
    call: u64,
}

impl CallId {
    /// The call after this one.
    pub fn next(self) -> CallId {
        CallId {
            call: self.call + 1,
            ..self
        }
    }
}

impl Default for Outputs {
    fn default() -> Outputs {
        static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        Outputs {
            slots: Vec::new(),
            used: 0,
            call: CallId {
                outputs: NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
                call: 0,
            },
        }
    }
}

impl Outputs {
    pub fn new() -> Outputs {
        Outputs::default()
    }

    /// Forgets the written outputs but keeps their buffers (the SDK calls this before `process`),
    /// and starts the next call.
    pub fn clear(&mut self) {
        self.used = 0;
        self.call = self.call.next();
    }

    /// The call being written.
    pub fn call(&self) -> CallId {
        self.call
    }

    /// Adds an output `name` of shape `shape`, zero-filled, and returns its elements to fill in.
    pub fn alloc<T: OutputElement>(
        &mut self,
        name: &str,
        shape: &[usize],
    ) -> Result<&mut [T], PluginError> {
        self.slot_buffer(name, shape, true)
    }

    /// [`Outputs::alloc`] without the zero fill, for an output the plugin then writes in full:
    /// the elements hold what an earlier call left in this output's buffer (zeros where it grew).
    /// It saves a pass over outputs of megabytes written every call.
    pub fn alloc_for_overwrite<T: OutputElement>(
        &mut self,
        name: &str,
        shape: &[usize],
    ) -> Result<&mut [T], PluginError> {
        self.slot_buffer(name, shape, false)
    }

    /// The buffer of output `name`, resized to `shape`: all zeros with `zeroed`, otherwise the
    /// elements it kept from an earlier call and zeros where it grew.
    fn slot_buffer<T: OutputElement>(
        &mut self,
        name: &str,
        shape: &[usize],
        zeroed: bool,
    ) -> Result<&mut [T], PluginError> {
        let bug = |m: String| PluginError::failed(format!("plugin bug: output `{name}`: {m}"));
        if name.is_empty() || name.as_bytes().contains(&0) {
            return Err(bug(
                "the name must be non-empty and free of NUL bytes".into()
            ));
        }
        if self.slots[..self.used]
            .iter()
            .any(|s| s.name.as_bytes() == name.as_bytes())
        {
            return Err(bug("written twice in one call".into()));
        }
        let shape = Shape::new(shape).map_err(|e| bug(e.to_string()))?;
        let count = shape
            .element_count()
            .filter(|n| n.checked_mul(T::DTYPE.size()).is_some())
            .ok_or_else(|| bug(format!("shape {shape} is too large")))?;
        let idx = self.used;
        // Reuse a slot of the same name when the plugin writes its outputs in a stable order.
        if let Some(pos) = self.slots[idx..]
            .iter()
            .position(|s| s.name.as_bytes() == name.as_bytes())
        {
            self.slots.swap(idx, idx + pos);
        } else {
            let slot = Slot {
                name: CString::new(name).expect("checked for NUL above"),
                shape,
                shape_i64: [0; MAX_NDIM],
                buffer: T::new_buffer(),
            };
            if idx < self.slots.len() {
                self.slots.push(slot);
                let last = self.slots.len() - 1;
                self.slots.swap(idx, last);
            } else {
                self.slots.push(slot);
            }
        }
        let slot = &mut self.slots[idx];
        if T::vec_mut(&mut slot.buffer).is_none() {
            slot.buffer = T::new_buffer();
        }
        slot.shape = shape;
        slot.shape_i64 = [0; MAX_NDIM];
        for (dst, &d) in slot.shape_i64.iter_mut().zip(shape.dims()) {
            *dst = d as i64;
        }
        self.used += 1;
        let vec = T::vec_mut(&mut slot.buffer).expect("buffer type set above");
        if zeroed {
            vec.clear();
        } else {
            vec.truncate(count);
        }
        vec.resize(count, T::default());
        Ok(vec.as_mut_slice())
    }

    /// Adds an output with a copy of `data`.
    pub fn put<T: OutputElement>(
        &mut self,
        name: &str,
        shape: &[usize],
        data: &[T],
    ) -> Result<(), PluginError> {
        let expected: usize = shape.iter().product();
        if expected != data.len() {
            return Err(PluginError::failed(format!(
                "plugin bug: output `{name}`: shape {shape:?} needs {expected} elements, {} given",
                data.len()
            )));
        }
        self.alloc_for_overwrite::<T>(name, shape)?
            .copy_from_slice(data);
        Ok(())
    }

    /// Adds a zero-dimensional output.
    pub fn scalar<T: OutputElement>(&mut self, name: &str, value: T) -> Result<(), PluginError> {
        self.alloc::<T>(name, &[])?[0] = value;
        Ok(())
    }

    /// Adds a UTF-8 string as a `u8 [n]` output.
    pub fn text(&mut self, name: &str, text: &str) -> Result<(), PluginError> {
        self.put::<u8>(name, &[text.len()], text.as_bytes())
    }

    /// Number of outputs written in this call.
    pub fn len(&self) -> usize {
        self.used
    }

    pub fn is_empty(&self) -> bool {
        self.used == 0
    }

    /// The written outputs, in order.
    pub fn views(&self) -> Vec<TensorView<'_>> {
        self.slots[..self.used].iter().map(Slot::view).collect()
    }

    /// One written output by name, with its elements typed.
    pub fn get<T: OutputElement>(&self, name: &str) -> Option<(Shape, &[T])> {
        self.slots[..self.used]
            .iter()
            .find(|s| s.name.as_bytes() == name.as_bytes())
            .and_then(|s| T::slice(&s.buffer).map(|d| (s.shape, d)))
    }

    /// The raw views the ABI hands to the host; valid while `self` is neither mutated nor dropped.
    pub(crate) fn raw_views(&self, out: &mut Vec<ffi::Tensor>) {
        out.clear();
        out.extend(self.slots[..self.used].iter().map(Slot::raw));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buffers_are_reused_and_checked() {
        let mut out = Outputs::new();
        out.alloc::<f32>("a", &[2, 2]).unwrap()[3] = 7.0;
        out.scalar::<i64>("b", 5).unwrap();
        let ptr = out.get::<f32>("a").unwrap().1.as_ptr();
        assert_eq!(out.get::<f32>("a").unwrap().1, &[0.0, 0.0, 0.0, 7.0]);
        assert_eq!(out.get::<i64>("b").unwrap().0.ndim(), 0);

        out.clear();
        let again = out.alloc::<f32>("a", &[2, 2]).unwrap();
        assert_eq!(again, &[0.0; 4], "a reused buffer is zeroed");
        assert_eq!(again.as_ptr(), ptr, "same allocation");
        assert_eq!(out.len(), 1);
        assert!(out.get::<i64>("b").is_none(), "b was not written this call");

        assert!(out.alloc::<u8>("a", &[1]).is_err(), "duplicate name");
        assert!(
            out.put::<u8>("c", &[3], &[1, 2]).is_err(),
            "length mismatch"
        );
        assert!(out.alloc::<u8>("", &[1]).is_err());
        out.text("t", "héllo").unwrap();
        let views = out.views();
        assert_eq!(views[1].describe(), "u8 [6]");
        let mut raw = Vec::new();
        out.raw_views(&mut raw);
        assert_eq!(raw.len(), 2);
        let checked = unsafe { TensorView::from_raw(&raw[1]) }.unwrap();
        assert_eq!(checked.bytes(), "héllo".as_bytes());
    }

    #[test]
    fn overwrite_allocations_keep_old_elements_and_zero_new_ones() {
        let mut out = Outputs::new();
        out.put::<f32>("a", &[3], &[1.0, 2.0, 3.0]).unwrap();
        out.clear();
        assert_eq!(
            out.alloc_for_overwrite::<f32>("a", &[2]).unwrap(),
            &[1.0, 2.0]
        );
        out.clear();
        let grown = out.alloc_for_overwrite::<f32>("a", &[4]).unwrap();
        assert_eq!(
            grown,
            &[1.0, 2.0, 0.0, 0.0],
            "kept, then zeros where it grew"
        );
        out.clear();
        assert_eq!(
            out.alloc::<f32>("a", &[4]).unwrap(),
            &[0.0; 4],
            "alloc still zeroes"
        );
    }

    #[test]
    fn call_ids_tell_outputs_and_calls_apart() {
        let mut a = Outputs::new();
        let b = Outputs::new();
        let first = a.call();
        assert_ne!(first, b.call(), "two Outputs never share an id");
        a.clear();
        assert_eq!(a.call(), first.next());
        assert_ne!(a.call(), first);
        assert_ne!(b.call().next(), a.call());
    }

    #[test]
    fn order_changes_keep_the_right_buffers() {
        let mut out = Outputs::new();
        out.put::<f64>("x", &[1], &[1.0]).unwrap();
        out.put::<f64>("y", &[1], &[2.0]).unwrap();
        out.clear();
        out.put::<f64>("y", &[1], &[3.0]).unwrap();
        out.put::<i32>("x", &[2], &[4, 5]).unwrap();
        assert_eq!(out.get::<f64>("y").unwrap().1, &[3.0]);
        assert_eq!(out.get::<i32>("x").unwrap().1, &[4, 5]);
    }
}
