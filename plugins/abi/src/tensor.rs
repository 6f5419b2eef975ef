//! Checked tensor views shared by both sides of the boundary.

use crate::{ffi, DType, MAX_NDIM};
use std::ffi::CStr;
use std::fmt;

/// A tensor shape of at most [`MAX_NDIM`] extents, stored inline (no allocation per tensor).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Shape {
    dims: [usize; MAX_NDIM],
    ndim: u8,
}

/// A shape that this ABI cannot describe.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ShapeError {
    #[error("{ndim} dimensions, at most {MAX_NDIM} are allowed")]
    TooManyDims { ndim: usize },
    #[error("shape {shape:?} has more elements than fit in memory")]
    Overflow { shape: Vec<usize> },
}

impl Shape {
    pub fn new(dims: &[usize]) -> Result<Shape, ShapeError> {
        if dims.len() > MAX_NDIM {
            return Err(ShapeError::TooManyDims { ndim: dims.len() });
        }
        let mut inline = [0usize; MAX_NDIM];
        inline[..dims.len()].copy_from_slice(dims);
        let shape = Shape {
            dims: inline,
            ndim: dims.len() as u8,
        };
        if shape.element_count().is_none() {
            return Err(ShapeError::Overflow {
                shape: dims.to_vec(),
            });
        }
        Ok(shape)
    }

    /// The shape of a zero-dimensional tensor (one element).
    pub const fn scalar() -> Shape {
        Shape {
            dims: [0; MAX_NDIM],
            ndim: 0,
        }
    }

    pub fn dims(&self) -> &[usize] {
        &self.dims[..self.ndim as usize]
    }

    pub fn ndim(&self) -> usize {
        self.ndim as usize
    }

    /// Product of the extents (1 for a scalar); `None` on overflow.
    pub fn element_count(&self) -> Option<usize> {
        self.dims()
            .iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(d))
    }

    /// Whether the shape fits `spec` (same rank, every exact extent equal).
    pub fn matches(&self, spec: &[Dim]) -> bool {
        self.ndim() == spec.len()
            && self.dims().iter().zip(spec).all(|(&d, s)| match s {
                Dim::Exact(n) => d == *n,
                Dim::Any => true,
            })
    }
}

impl fmt::Debug for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

impl fmt::Display for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("[")?;
        for (i, d) in self.dims().iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            write!(f, "{d}")?;
        }
        f.write_str("]")
    }
}

/// One extent of an expected shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dim {
    Exact(usize),
    /// Any extent, written `?` in messages.
    Any,
}

impl Dim {
    /// Formats an expected shape the way messages show it, e.g. `[?, 3]`.
    pub fn format_spec(spec: &[Dim]) -> String {
        let parts: Vec<String> = spec
            .iter()
            .map(|d| match d {
                Dim::Exact(n) => n.to_string(),
                Dim::Any => "?".to_string(),
            })
            .collect();
        format!("[{}]", parts.join(", "))
    }
}

/// Element types that may cross the boundary.
///
/// # Safety
/// `DTYPE.size()` must equal `size_of::<Self>()` and alignment, and every bit pattern of that size
/// must be a valid value of the type.
pub unsafe trait Element: Copy + Send + Sync + 'static {
    const DTYPE: DType;
}

unsafe impl Element for u8 {
    const DTYPE: DType = DType::U8;
}
unsafe impl Element for f32 {
    const DTYPE: DType = DType::F32;
}
unsafe impl Element for f64 {
    const DTYPE: DType = DType::F64;
}
unsafe impl Element for i32 {
    const DTYPE: DType = DType::I32;
}
unsafe impl Element for i64 {
    const DTYPE: DType = DType::I64;
}

/// What is wrong with one tensor. The tensor's name is added by whoever reports it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TensorProblem {
    #[error("the name pointer is null")]
    NullName,
    #[error("the name is not valid UTF-8")]
    NameNotUtf8,
    #[error("the name is empty")]
    EmptyName,
    #[error("the name contains a NUL byte")]
    NameHasNul,
    #[error("unknown dtype code {0} (known: 1=u8, 2=f32, 3=f64, 4=i32, 5=i64)")]
    UnknownDType(u32),
    #[error("{0} dimensions, at most {MAX_NDIM} are allowed")]
    TooManyDims(u64),
    #[error("the shape pointer is null but ndim is {0}")]
    NullShape(u32),
    #[error("dimension {axis} is negative ({value})")]
    NegativeDim { axis: usize, value: i64 },
    #[error("shape {0} has more elements than fit in memory")]
    SizeOverflow(Shape),
    #[error("byte_len is {found} but a {dtype} tensor of shape {shape} needs {expected} bytes")]
    ByteLen {
        dtype: DType,
        shape: Shape,
        expected: u64,
        found: u64,
    },
    #[error("the data pointer is null but byte_len is {0}")]
    NullData(u64),
    #[error("the data pointer {addr:#x} is not aligned to {align} bytes")]
    Misaligned { addr: usize, align: usize },
    #[error("expected {expected}, found {found}")]
    Mismatch { expected: String, found: String },
    #[error("element {index} is {value}, a finite number is required")]
    NotFinite { index: usize, value: String },
}

/// A validated, borrowed tensor: the name is UTF-8, the dtype known, the byte length consistent
/// with the shape and the data aligned, so typed slices can be taken safely.
#[derive(Clone, Copy)]
pub struct TensorView<'a> {
    pub name: &'a str,
    pub dtype: DType,
    pub shape: Shape,
    bytes: &'a [u8],
}

impl fmt::Debug for TensorView<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "`{}` {} {}", self.name, self.dtype, self.shape)
    }
}

impl<'a> TensorView<'a> {
    /// Checks a raw view. On error returns the name if it could be read, and the problem.
    ///
    /// # Safety
    /// `raw.name`, `raw.shape` and `raw.data`, where non-null, must point to memory that is valid
    /// for `'a` in the extent the other fields claim (a NUL-terminated string, `ndim` extents,
    /// `byte_len` bytes) and is not mutated during `'a`.
    pub unsafe fn from_raw(
        raw: &'a ffi::Tensor,
    ) -> Result<TensorView<'a>, (Option<String>, TensorProblem)> {
        if raw.name.is_null() {
            return Err((None, TensorProblem::NullName));
        }
        let name = match CStr::from_ptr(raw.name).to_str() {
            Ok(n) => n,
            Err(_) => {
                let lossy = CStr::from_ptr(raw.name).to_string_lossy().into_owned();
                return Err((Some(lossy), TensorProblem::NameNotUtf8));
            }
        };
        let fail = |p: TensorProblem| Err((Some(name.to_string()), p));
        if name.is_empty() {
            return fail(TensorProblem::EmptyName);
        }
        let Some(dtype) = DType::from_code(raw.dtype) else {
            return fail(TensorProblem::UnknownDType(raw.dtype));
        };
        let ndim = raw.ndim as usize;
        if ndim > MAX_NDIM {
            return fail(TensorProblem::TooManyDims(raw.ndim as u64));
        }
        if ndim > 0 && raw.shape.is_null() {
            return fail(TensorProblem::NullShape(raw.ndim));
        }
        let mut dims = [0usize; MAX_NDIM];
        for (axis, slot) in dims.iter_mut().enumerate().take(ndim) {
            let value = *raw.shape.add(axis);
            if value < 0 {
                return fail(TensorProblem::NegativeDim { axis, value });
            }
            *slot = match usize::try_from(value) {
                Ok(v) => v,
                Err(_) => {
                    return fail(TensorProblem::SizeOverflow(Shape {
                        dims,
                        ndim: ndim as u8,
                    }))
                }
            };
        }
        let shape = Shape {
            dims,
            ndim: ndim as u8,
        };
        let expected = shape
            .element_count()
            .and_then(|n| n.checked_mul(dtype.size()))
            .filter(|&n| n <= isize::MAX as usize);
        let Some(expected) = expected else {
            return fail(TensorProblem::SizeOverflow(shape));
        };
        if raw.byte_len != expected as u64 {
            return fail(TensorProblem::ByteLen {
                dtype,
                shape,
                expected: expected as u64,
                found: raw.byte_len,
            });
        }
        let bytes: &'a [u8] = if expected == 0 {
            &[]
        } else {
            if raw.data.is_null() {
                return fail(TensorProblem::NullData(raw.byte_len));
            }
            let addr = raw.data as usize;
            if addr & (dtype.size() - 1) != 0 {
                return fail(TensorProblem::Misaligned {
                    addr,
                    align: dtype.size(),
                });
            }
            std::slice::from_raw_parts(raw.data as *const u8, expected)
        };
        Ok(TensorView {
            name,
            dtype,
            shape,
            bytes,
        })
    }

    /// A view of a typed slice (the host builds its inputs this way).
    pub fn from_slice<T: Element>(
        name: &'a str,
        shape: &[usize],
        data: &'a [T],
    ) -> Result<TensorView<'a>, TensorProblem> {
        if name.is_empty() {
            return Err(TensorProblem::EmptyName);
        }
        if name.as_bytes().contains(&0) {
            return Err(TensorProblem::NameHasNul);
        }
        let shape = Shape::new(shape).map_err(|e| match e {
            ShapeError::TooManyDims { ndim } => TensorProblem::TooManyDims(ndim as u64),
            ShapeError::Overflow { .. } => TensorProblem::SizeOverflow(Shape::scalar()),
        })?;
        let count = shape
            .element_count()
            .ok_or(TensorProblem::SizeOverflow(shape))?;
        if count != data.len() {
            // A shape whose byte size overflows fits no slice: say so rather than report a
            // wrapped byte count.
            let Some(expected) = count.checked_mul(T::DTYPE.size()) else {
                return Err(TensorProblem::SizeOverflow(shape));
            };
            return Err(TensorProblem::ByteLen {
                dtype: T::DTYPE,
                shape,
                expected: expected as u64,
                found: std::mem::size_of_val(data) as u64,
            });
        }
        // SAFETY: `T: Element` is plain old data; reading its bytes is always valid.
        let bytes = unsafe {
            std::slice::from_raw_parts(data.as_ptr() as *const u8, std::mem::size_of_val(data))
        };
        Ok(TensorView {
            name,
            dtype: T::DTYPE,
            shape,
            bytes,
        })
    }

    /// The raw bytes (native-endian elements).
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }

    pub fn element_count(&self) -> usize {
        self.bytes.len() / self.dtype.size()
    }

    /// `f32 [2, 3]`: how messages describe this tensor.
    pub fn describe(&self) -> String {
        format!("{} {}", self.dtype, self.shape)
    }

    /// The elements as a typed slice; the dtype must be `T`'s.
    pub fn as_slice<T: Element>(&self) -> Result<&'a [T], TensorProblem> {
        if self.dtype != T::DTYPE {
            return Err(TensorProblem::Mismatch {
                expected: format!("dtype {}", T::DTYPE),
                found: self.describe(),
            });
        }
        // An empty tensor's bytes may be the dangling `&[]` of from_raw, aligned only to 1: a
        // typed slice must not be made from that pointer (undefined behaviour, an abort where UB
        // checks are on).
        if self.bytes.is_empty() {
            return Ok(&[]);
        }
        // SAFETY: dtype equals T's, so size and alignment were checked against T when the view was
        // made (from_raw checks alignment; from_slice starts from a &[T]); every bit pattern is a
        // valid T (Element's contract).
        Ok(unsafe {
            std::slice::from_raw_parts(self.bytes.as_ptr() as *const T, self.element_count())
        })
    }

    /// The elements as a typed slice after checking dtype and shape against `spec`.
    pub fn expect<T: Element>(&self, spec: &[Dim]) -> Result<&'a [T], TensorProblem> {
        if self.dtype != T::DTYPE || !self.shape.matches(spec) {
            return Err(TensorProblem::Mismatch {
                expected: format!("{} {}", T::DTYPE, Dim::format_spec(spec)),
                found: self.describe(),
            });
        }
        self.as_slice()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::ffi::CString;

    fn raw(name: &CString, dtype: DType, shape: &[i64], data: *const u8, len: u64) -> ffi::Tensor {
        ffi::Tensor {
            name: name.as_ptr(),
            dtype: dtype.code(),
            ndim: shape.len() as u32,
            shape: shape.as_ptr(),
            data: data as *const std::ffi::c_void,
            byte_len: len,
        }
    }

    #[test]
    fn valid_view_reads_typed_elements() {
        let name = CString::new("pose").unwrap();
        let values = [1.0f64, 2.0, 3.0, 4.0];
        let shape = [2i64, 2];
        let t = raw(&name, DType::F64, &shape, values.as_ptr() as *const u8, 32);
        let view = unsafe { TensorView::from_raw(&t) }.unwrap();
        assert_eq!(view.name, "pose");
        assert_eq!(view.shape.dims(), &[2, 2]);
        assert_eq!(
            view.expect::<f64>(&[Dim::Any, Dim::Exact(2)]).unwrap(),
            &values
        );
        let err = view.expect::<f32>(&[Dim::Exact(4)]).unwrap_err();
        assert_eq!(err.to_string(), "expected f32 [4], found f64 [2, 2]");
    }

    #[test]
    fn each_malformation_is_named() {
        let name = CString::new("x").unwrap();
        let data = [0u32; 4];
        let p = data.as_ptr() as *const u8;
        let cases: Vec<(ffi::Tensor, TensorProblem)> = vec![
            (
                raw(&name, DType::F32, &[3], p, 16),
                TensorProblem::ByteLen {
                    dtype: DType::F32,
                    shape: Shape::new(&[3]).unwrap(),
                    expected: 12,
                    found: 16,
                },
            ),
            (
                raw(&name, DType::F32, &[-1], p, 0),
                TensorProblem::NegativeDim { axis: 0, value: -1 },
            ),
            (
                raw(&name, DType::F32, &[1], std::ptr::null(), 4),
                TensorProblem::NullData(4),
            ),
            (
                raw(&name, DType::F32, &[1], unsafe { p.add(1) }, 4),
                TensorProblem::Misaligned {
                    addr: p as usize + 1,
                    align: 4,
                },
            ),
        ];
        for (t, problem) in cases {
            let (n, got) = unsafe { TensorView::from_raw(&t) }.unwrap_err();
            assert_eq!(n.as_deref(), Some("x"));
            assert_eq!(got, problem);
        }
        let mut t = raw(&name, DType::F32, &[1], p, 4);
        t.dtype = 9;
        assert_eq!(
            unsafe { TensorView::from_raw(&t) }.unwrap_err().1,
            TensorProblem::UnknownDType(9)
        );
        t.dtype = DType::F32.code();
        t.ndim = 9;
        assert_eq!(
            unsafe { TensorView::from_raw(&t) }.unwrap_err().1,
            TensorProblem::TooManyDims(9)
        );
        t.name = std::ptr::null();
        assert_eq!(
            unsafe { TensorView::from_raw(&t) }.unwrap_err(),
            (None, TensorProblem::NullName)
        );
    }

    #[test]
    fn scalars_and_empty_tensors() {
        let name = CString::new("s").unwrap();
        let v = 7i64;
        let t = raw(&name, DType::I64, &[], &v as *const i64 as *const u8, 8);
        let view = unsafe { TensorView::from_raw(&t) }.unwrap();
        assert_eq!(view.expect::<i64>(&[]).unwrap(), &[7]);
        let empty = raw(&name, DType::F32, &[0, 5], std::ptr::null(), 0);
        let view = unsafe { TensorView::from_raw(&empty) }.unwrap();
        assert_eq!(view.as_slice::<f32>().unwrap().len(), 0);
    }

    /// Found by the tensor_view fuzz target (tests/fuzz/regressions/tensor_view/): an empty i32
    /// tensor with a null data pointer gave a typed slice over a pointer aligned only to 1.
    #[test]
    fn empty_tensors_give_aligned_empty_slices_for_every_dtype() {
        fn check<T: Element>(name: &CString, shape: &[i64], data: *const u8) {
            let t = raw(name, T::DTYPE, shape, data, 0);
            let view = unsafe { TensorView::from_raw(&t) }.unwrap();
            let slice = view.as_slice::<T>().unwrap();
            assert!(slice.is_empty());
            assert_eq!(slice.as_ptr() as usize % std::mem::align_of::<T>(), 0);
            let any = vec![Dim::Any; shape.len()];
            assert!(view.expect::<T>(&any).unwrap().is_empty());
        }
        let name = CString::new("empty").unwrap();
        let storage = [0u64; 2];
        let odd = unsafe { (storage.as_ptr() as *const u8).add(1) };
        for data in [std::ptr::null(), odd] {
            for shape in [&[0i64, 5][..], &[3, 0], &[0]] {
                check::<u8>(&name, shape, data);
                check::<f32>(&name, shape, data);
                check::<f64>(&name, shape, data);
                check::<i32>(&name, shape, data);
                check::<i64>(&name, shape, data);
            }
        }
    }

    #[test]
    fn from_slice_checks_the_element_count() {
        let data = [1.0f32; 6];
        let ok = TensorView::from_slice("a", &[2, 3], &data).unwrap();
        assert_eq!(ok.describe(), "f32 [2, 3]");
        let bad = TensorView::from_slice("a", &[4, 2], &data).unwrap_err();
        assert!(bad.to_string().contains("needs 32 bytes"), "{bad}");
        assert_eq!(
            TensorView::from_slice("a\0b", &[6], &data).unwrap_err(),
            TensorProblem::NameHasNul
        );
    }

    /// Found by the tensor_view fuzz target (tests/fuzz/regressions/tensor_view/): an element
    /// count that fits usize but whose byte size does not overflowed computing the message.
    #[test]
    fn from_slice_reports_a_byte_size_overflow_as_such() {
        let data = [0.0f32; 2];
        let huge = usize::MAX / 2;
        assert_eq!(
            TensorView::from_slice("a", &[huge], &data).unwrap_err(),
            TensorProblem::SizeOverflow(Shape::new(&[huge]).unwrap())
        );
        let bytes = [0u8; 3];
        let err = TensorView::from_slice("b", &[huge], &bytes).unwrap_err();
        assert!(
            err.to_string().contains("needs 9223372036854775807 bytes"),
            "{err}"
        );
    }

    proptest::proptest! {
        #[test]
        fn shape_element_count_is_the_product(dims in proptest::collection::vec(0usize..6, 0..=8)) {
            let shape = Shape::new(&dims).unwrap();
            proptest::prop_assert_eq!(shape.element_count().unwrap(), dims.iter().product::<usize>());
            proptest::prop_assert_eq!(shape.dims(), &dims[..]);
        }
    }
}
