//! Owned tensors that cross between aeronav and ONNX Runtime, and running a loaded graph with inputs
//! checked against its declared contract first — so a wrong shape is reported with the role and tensor
//! name instead of as an ONNX Runtime kernel error.

use std::collections::BTreeMap;

use ort::session::SessionInputValue;
use ort::value::{DynValue, TensorRef, ValueType};

use crate::bundle::{dtype_of, LoadedGraph};
use crate::contract::format_shape;
use crate::error::{Error, Result};
use crate::manifest::{DType, Dim, TensorSpec};

#[derive(Debug, Clone, PartialEq)]
pub enum TensorData {
    F32(Vec<f32>),
    I64(Vec<i64>),
    I32(Vec<i32>),
    U8(Vec<u8>),
    Bool(Vec<bool>),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    pub shape: Vec<usize>,
    pub data: TensorData,
}

impl Tensor {
    pub fn f32(shape: impl Into<Vec<usize>>, data: Vec<f32>) -> Tensor {
        Tensor {
            shape: shape.into(),
            data: TensorData::F32(data),
        }
    }

    pub fn i64(shape: impl Into<Vec<usize>>, data: Vec<i64>) -> Tensor {
        Tensor {
            shape: shape.into(),
            data: TensorData::I64(data),
        }
    }

    /// Makes this an i64 tensor of `shape` holding `data`, reusing its buffer: a tensor refilled
    /// every step allocates only while it grows.
    pub fn set_i64(&mut self, shape: &[usize], data: impl IntoIterator<Item = i64>) {
        match &mut self.data {
            TensorData::I64(v) => {
                v.clear();
                v.extend(data);
            }
            other => *other = TensorData::I64(data.into_iter().collect()),
        }
        self.shape.clear();
        self.shape.extend_from_slice(shape);
    }

    pub fn dtype(&self) -> DType {
        match self.data {
            TensorData::F32(_) => DType::Float32,
            TensorData::I64(_) => DType::Int64,
            TensorData::I32(_) => DType::Int32,
            TensorData::U8(_) => DType::Uint8,
            TensorData::Bool(_) => DType::Bool,
        }
    }

    pub fn len(&self) -> usize {
        match &self.data {
            TensorData::F32(v) => v.len(),
            TensorData::I64(v) => v.len(),
            TensorData::I32(v) => v.len(),
            TensorData::U8(v) => v.len(),
            TensorData::Bool(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn as_f32(&self) -> Option<&[f32]> {
        match &self.data {
            TensorData::F32(v) => Some(v),
            _ => None,
        }
    }

    pub fn as_i64(&self) -> Option<&[i64]> {
        match &self.data {
            TensorData::I64(v) => Some(v),
            _ => None,
        }
    }

    /// A view of the data for ONNX Runtime: no copy of the input (a batch of pixels, a KV cache)
    /// per run.
    fn as_ort_view(&self) -> std::result::Result<SessionInputValue<'_>, ort::Error> {
        let shape = self.shape.clone();
        Ok(match &self.data {
            TensorData::F32(v) => TensorRef::from_array_view((shape, &v[..]))?.into(),
            TensorData::I64(v) => TensorRef::from_array_view((shape, &v[..]))?.into(),
            TensorData::I32(v) => TensorRef::from_array_view((shape, &v[..]))?.into(),
            TensorData::U8(v) => TensorRef::from_array_view((shape, &v[..]))?.into(),
            TensorData::Bool(v) => TensorRef::from_array_view((shape, &v[..]))?.into(),
        })
    }

    fn from_ort(value: &DynValue) -> std::result::Result<Tensor, String> {
        let ValueType::Tensor { ty, .. } = value.dtype() else {
            return Err(format!("expected a tensor, found {}", value.dtype()));
        };
        macro_rules! take {
            ($t:ty, $variant:ident) => {{
                let (shape, data) = value
                    .try_extract_tensor::<$t>()
                    .map_err(|e| e.to_string())?;
                Tensor {
                    shape: shape.iter().map(|d| *d as usize).collect(),
                    data: TensorData::$variant(data.to_vec()),
                }
            }};
        }
        Ok(match dtype_of(*ty) {
            Some(DType::Float32) => take!(f32, F32),
            Some(DType::Int64) => take!(i64, I64),
            Some(DType::Int32) => take!(i32, I32),
            Some(DType::Uint8) => take!(u8, U8),
            Some(DType::Bool) => take!(bool, Bool),
            _ => return Err(format!("unsupported output element type {ty:?}")),
        })
    }
}

/// A graph input: an owned [`Tensor`], or f32 data borrowed from elsewhere (a plugin's outputs,
/// which stay valid until the plugin's next call) so that it reaches ONNX Runtime without a copy.
#[derive(Debug, Clone, Copy)]
pub enum Input<'a> {
    Tensor(&'a Tensor),
    F32 { shape: &'a [usize], data: &'a [f32] },
}

impl Input<'_> {
    fn dtype(&self) -> DType {
        match self {
            Input::Tensor(t) => t.dtype(),
            Input::F32 { .. } => DType::Float32,
        }
    }

    fn shape(&self) -> &[usize] {
        match self {
            Input::Tensor(t) => &t.shape,
            Input::F32 { shape, .. } => shape,
        }
    }

    fn len(&self) -> usize {
        match self {
            Input::Tensor(t) => t.len(),
            Input::F32 { data, .. } => data.len(),
        }
    }

    fn as_ort_view(&self) -> std::result::Result<SessionInputValue<'_>, ort::Error> {
        match self {
            Input::Tensor(t) => t.as_ort_view(),
            Input::F32 { shape, data } => {
                Ok(TensorRef::from_array_view((shape.to_vec(), *data))?.into())
            }
        }
    }
}

/// Checks one input against its declared spec; symbols must agree with other tensors' use of them.
fn check_input(
    role: &str,
    spec: &TensorSpec,
    t: &Input<'_>,
    symbols: &mut BTreeMap<String, usize>,
) -> Result<()> {
    let what = || format!("role {role}: input `{}`", spec.name);
    if t.dtype() != spec.dtype {
        return Err(Error::InvalidInput {
            what: what(),
            expected: format!("dtype {}", spec.dtype),
            found: format!("dtype {}", t.dtype()),
        });
    }
    let expected_len: usize = t.shape().iter().product();
    if expected_len != t.len() {
        return Err(Error::InvalidInput {
            what: what(),
            expected: format!("{expected_len} elements for shape {:?}", t.shape()),
            found: format!("{} elements", t.len()),
        });
    }
    let mismatch = || Error::InvalidInput {
        what: what(),
        expected: format!("shape {}", format_shape(&spec.shape)),
        found: format!("shape {:?}", t.shape()),
    };
    if t.shape().len() != spec.shape.len() {
        return Err(mismatch());
    }
    for (d, n) in spec.shape.iter().zip(t.shape()) {
        match d {
            Dim::Fixed(f) if *f >= 0 && *f as usize != *n => return Err(mismatch()),
            Dim::Symbol(s) => {
                if let Some(prev) = symbols.insert(s.clone(), *n) {
                    if prev != *n {
                        return Err(Error::InvalidInput {
                            what: what(),
                            expected: format!("dimension `{s}` = {prev} as in the other inputs"),
                            found: format!("{n} (shape {:?})", t.shape()),
                        });
                    }
                }
            }
            _ => {}
        }
    }
    Ok(())
}

impl LoadedGraph {
    /// Runs the graph. Every declared input must be given (by name) and match its declared dtype and
    /// shape; all declared outputs are returned by name.
    pub fn run(&self, inputs: &[(&str, &Tensor)]) -> Result<BTreeMap<String, Tensor>> {
        let inputs: Vec<(&str, Input<'_>)> =
            inputs.iter().map(|(n, t)| (*n, Input::Tensor(t))).collect();
        self.run_inputs(&inputs)
    }

    /// [`LoadedGraph::run`] with inputs that may borrow their data.
    pub fn run_inputs(&self, inputs: &[(&str, Input<'_>)]) -> Result<BTreeMap<String, Tensor>> {
        self.run_session(inputs, |outputs, ctx| {
            let mut out = BTreeMap::new();
            for spec in &self.spec.outputs {
                let value = outputs.get(&spec.name).ok_or_else(|| Error::Ort {
                    context: ctx(),
                    message: format!("output `{}` missing from the results", spec.name),
                })?;
                let t = Tensor::from_ort(value).map_err(|m| Error::Ort {
                    context: ctx(),
                    message: format!("output `{}`: {m}", spec.name),
                })?;
                out.insert(spec.name.clone(), t);
            }
            Ok(out)
        })
    }

    /// [`LoadedGraph::run_inputs`], then `then` on the f32 output `name` where ONNX Runtime wrote
    /// it (its shape and data), without copying it out: for an output that is only the next
    /// graph's input. The session stays locked until `then` returns.
    pub fn run_then<R>(
        &self,
        inputs: &[(&str, Input<'_>)],
        name: &str,
        then: impl FnOnce(&[usize], &[f32]) -> Result<R>,
    ) -> Result<R> {
        self.run_session(inputs, |outputs, ctx| {
            let missing = || Error::Ort {
                context: ctx(),
                message: format!("output `{name}` missing from the results"),
            };
            if !self.spec.outputs.iter().any(|o| o.name == name) {
                return Err(missing());
            }
            let value = outputs.get(name).ok_or_else(missing)?;
            let (shape, data) = value.try_extract_tensor::<f32>().map_err(|e| Error::Ort {
                context: ctx(),
                message: format!("output `{name}`: expected f32: {e}"),
            })?;
            let shape: Vec<usize> = shape.iter().map(|&d| d as usize).collect();
            then(&shape, data)
        })
    }

    /// Checks `inputs` against the graph's contract, runs the session on them and hands its
    /// outputs to `use_outputs` (with the error context) while the session is locked.
    fn run_session<R>(
        &self,
        inputs: &[(&str, Input<'_>)],
        use_outputs: impl FnOnce(&ort::session::SessionOutputs<'_>, &dyn Fn() -> String) -> Result<R>,
    ) -> Result<R> {
        let mut symbols = BTreeMap::new();
        for spec in &self.spec.inputs {
            let Some((_, t)) = inputs.iter().find(|(n, _)| *n == spec.name) else {
                return Err(Error::InvalidInput {
                    what: format!("role {}: input `{}`", self.role, spec.name),
                    expected: format!("a {} tensor {}", spec.dtype, format_shape(&spec.shape)),
                    found: "nothing".into(),
                });
            };
            check_input(&self.role, spec, t, &mut symbols)?;
        }
        if let Some((name, _)) = inputs
            .iter()
            .find(|(n, _)| !self.spec.inputs.iter().any(|s| s.name == *n))
        {
            return Err(Error::InvalidInput {
                what: format!("role {}: input `{name}`", self.role),
                expected: format!(
                    "one of [{}]",
                    self.spec
                        .inputs
                        .iter()
                        .map(|s| s.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
                found: "an unknown input name".into(),
            });
        }
        let ctx = || format!("running role {} ({})", self.role, self.path.display());
        let mut values: Vec<(std::borrow::Cow<'_, str>, SessionInputValue<'_>)> =
            Vec::with_capacity(inputs.len());
        for (name, t) in inputs {
            values.push((
                std::borrow::Cow::Borrowed(*name),
                t.as_ort_view().map_err(|e| Error::ort(ctx(), e))?,
            ));
        }
        let mut session = self.session.lock().unwrap_or_else(|p| p.into_inner());
        let outputs = session.run(values).map_err(|e| Error::ort(ctx(), e))?;
        use_outputs(&outputs, &ctx)
    }
}
