//! Typed access to the named input tensors of one `process` call.

use crate::PluginError;
use aeronav_plugin_abi::{DType, Dim, Element, Shape, TensorView};

/// The validated inputs of one call. Names are unique.
pub struct Inputs<'a> {
    tensors: Vec<TensorView<'a>>,
}

/// A typed, shape-checked input.
#[derive(Debug, Clone, Copy)]
pub struct Tensor<'a, T> {
    pub name: &'a str,
    pub shape: Shape,
    pub data: &'a [T],
}

/// `f32` and `f64`, for finiteness checks.
pub trait FloatElement: Element {
    fn to_f64(self) -> f64;
}
impl FloatElement for f32 {
    fn to_f64(self) -> f64 {
        self as f64
    }
}
impl FloatElement for f64 {
    fn to_f64(self) -> f64 {
        self
    }
}

impl<'a, T: FloatElement> Tensor<'a, T> {
    /// Errors on the first NaN or infinity, naming the tensor and the element's index.
    pub fn require_finite(&self) -> Result<&'a [T], PluginError> {
        require_finite(self.name, self.data)?;
        Ok(self.data)
    }
}

/// Errors on the first non-finite element of `data`, naming `tensor` and the flat index.
pub fn require_finite<T: FloatElement>(tensor: &str, data: &[T]) -> Result<(), PluginError> {
    match data.iter().position(|v| !v.to_f64().is_finite()) {
        None => Ok(()),
        Some(i) => Err(PluginError::input(
            tensor,
            format!(
                "element {i} is {}, a finite number is required",
                data[i].to_f64()
            ),
        )),
    }
}

impl<'a> Inputs<'a> {
    /// Wraps validated views; a repeated name is an error.
    pub fn new(tensors: Vec<TensorView<'a>>) -> Result<Inputs<'a>, PluginError> {
        for (i, t) in tensors.iter().enumerate() {
            if tensors[..i].iter().any(|u| u.name == t.name) {
                return Err(PluginError::input(
                    t.name,
                    "given more than once; input names must be unique",
                ));
            }
        }
        Ok(Inputs { tensors })
    }

    pub fn len(&self) -> usize {
        self.tensors.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }

    pub fn names(&self) -> impl Iterator<Item = &'a str> + '_ {
        self.tensors.iter().map(|t| t.name)
    }

    pub fn get(&self, name: &str) -> Option<&TensorView<'a>> {
        self.tensors.iter().find(|t| t.name == name)
    }

    fn missing(&self, name: &str, expected: &str) -> PluginError {
        let given: Vec<&str> = self.names().collect();
        PluginError::input(
            name,
            format!(
                "missing (expected {expected}); inputs given: {}",
                if given.is_empty() {
                    "none".to_string()
                } else {
                    given.join(", ")
                }
            ),
        )
    }

    /// A required tensor of element type `T` and shape `spec`.
    pub fn tensor<T: Element>(
        &self,
        name: &str,
        spec: &[Dim],
    ) -> Result<Tensor<'a, T>, PluginError> {
        match self.optional_tensor(name, spec)? {
            Some(t) => Ok(t),
            None => Err(self.missing(name, &format!("{} {}", T::DTYPE, Dim::format_spec(spec)))),
        }
    }

    /// Like [`Inputs::tensor`], `None` when absent.
    pub fn optional_tensor<T: Element>(
        &self,
        name: &str,
        spec: &[Dim],
    ) -> Result<Option<Tensor<'a, T>>, PluginError> {
        let Some(view) = self.get(name) else {
            return Ok(None);
        };
        let data = view
            .expect::<T>(spec)
            .map_err(|p| PluginError::input(name, p.to_string()))?;
        Ok(Some(Tensor {
            name: view.name,
            shape: view.shape,
            data,
        }))
    }

    /// A vector of `len` elements. Extra extents of 1 are accepted (`[2]`, `[1, 2]`, `[2, 1]`), so
    /// batch-1 graph outputs can be passed straight through.
    pub fn vector<T: Element>(&self, name: &str, len: usize) -> Result<&'a [T], PluginError> {
        match self.optional_vector(name, len)? {
            Some(v) => Ok(v),
            None => Err(self.missing(name, &vector_spec(T::DTYPE, len))),
        }
    }

    pub fn optional_vector<T: Element>(
        &self,
        name: &str,
        len: usize,
    ) -> Result<Option<&'a [T]>, PluginError> {
        let Some(view) = self.get(name) else {
            return Ok(None);
        };
        let squeezed: Vec<usize> = view
            .shape
            .dims()
            .iter()
            .copied()
            .filter(|&d| d != 1)
            .collect();
        let fits = view.dtype == T::DTYPE
            && view.element_count() == len
            && (squeezed.is_empty() || squeezed == [len]);
        if !fits {
            return Err(PluginError::input(
                name,
                format!(
                    "expected {}, found {}",
                    vector_spec(T::DTYPE, len),
                    view.describe()
                ),
            ));
        }
        view.as_slice::<T>()
            .map(Some)
            .map_err(|p| PluginError::input(name, p.to_string()))
    }

    /// A single value: shape `[]`, `[1]`, `[1, 1]`, ….
    pub fn scalar<T: Element>(&self, name: &str) -> Result<T, PluginError> {
        Ok(self.vector::<T>(name, 1)?[0])
    }

    pub fn optional_scalar<T: Element>(&self, name: &str) -> Result<Option<T>, PluginError> {
        Ok(self.optional_vector::<T>(name, 1)?.map(|v| v[0]))
    }

    /// A UTF-8 string carried as a `u8 [n]` tensor.
    pub fn text(&self, name: &str) -> Result<&'a str, PluginError> {
        match self.optional_text(name)? {
            Some(t) => Ok(t),
            None => Err(self.missing(name, "u8 [n], UTF-8 text")),
        }
    }

    pub fn optional_text(&self, name: &str) -> Result<Option<&'a str>, PluginError> {
        let Some(t) = self.optional_tensor::<u8>(name, &[Dim::Any])? else {
            return Ok(None);
        };
        std::str::from_utf8(t.data).map(Some).map_err(|e| {
            PluginError::input(
                name,
                format!("not valid UTF-8 (error at byte {})", e.valid_up_to()),
            )
        })
    }

    /// The operation a multi-operation plugin is asked for: the text input `op`, or `default`.
    /// Anything not in `ops` is an error listing the valid ones.
    pub fn op<'o>(&self, ops: &[&'o str], default: &'o str) -> Result<&'o str, PluginError> {
        match self.optional_text("op")? {
            None => Ok(default),
            Some(op) => ops.iter().copied().find(|o| *o == op).ok_or_else(|| {
                PluginError::input(
                    "op",
                    format!("unknown operation \"{op}\"; known: {}", ops.join(", ")),
                )
            }),
        }
    }

    /// Errors on inputs that the operation does not read, so a misspelt name is not ignored.
    pub fn reject_unknown(&self, known: &[&str]) -> Result<(), PluginError> {
        match self.names().find(|n| *n != "op" && !known.contains(n)) {
            None => Ok(()),
            Some(n) => Err(PluginError::input(
                n,
                format!(
                    "not an input of this operation; known inputs: {}",
                    known.join(", ")
                ),
            )),
        }
    }
}

fn vector_spec(dtype: DType, len: usize) -> String {
    if len == 1 {
        format!("{dtype} scalar (shape [] or [1])")
    } else {
        format!("{dtype} [{len}] (extra extents of 1 allowed)")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn typed_access_and_precise_errors() {
        let pose = [1.0f64, 2.0, 3.0, 4.0];
        let head = [0.5f32, -0.5];
        let text = "[Forward]";
        let inputs = Inputs::new(vec![
            TensorView::from_slice("pose", &[4], &pose).unwrap(),
            TensorView::from_slice("head", &[1, 2], &head).unwrap(),
            TensorView::from_slice("text", &[text.len()], text.as_bytes()).unwrap(),
        ])
        .unwrap();
        assert_eq!(inputs.vector::<f64>("pose", 4).unwrap(), &pose);
        assert_eq!(inputs.vector::<f32>("head", 2).unwrap(), &head);
        assert_eq!(inputs.text("text").unwrap(), "[Forward]");
        assert_eq!(
            inputs.vector::<f32>("pose", 4).unwrap_err().to_string(),
            "input tensor `pose`: expected f32 [4] (extra extents of 1 allowed), found f64 [4]"
        );
        assert_eq!(
            inputs
                .tensor::<f32>("view", &[Dim::Any, Dim::Any, Dim::Exact(3)])
                .unwrap_err()
                .to_string(),
            "input tensor `view`: missing (expected f32 [?, ?, 3]); inputs given: pose, head, text"
        );
        assert!(inputs.scalar::<f32>("head").is_err());
        assert!(inputs.reject_unknown(&["pose", "head"]).is_err());
        inputs.reject_unknown(&["pose", "head", "text"]).unwrap();
    }

    #[test]
    fn duplicate_names_and_non_finite_values_are_rejected() {
        let a = [1.0f32];
        let dup = Inputs::new(vec![
            TensorView::from_slice("a", &[1], &a).unwrap(),
            TensorView::from_slice("a", &[1], &a).unwrap(),
        ]);
        assert!(dup.is_err());
        let bad = [1.0f32, f32::NAN];
        let inputs = Inputs::new(vec![TensorView::from_slice("x", &[2], &bad).unwrap()]).unwrap();
        let t = inputs.tensor::<f32>("x", &[Dim::Exact(2)]).unwrap();
        assert_eq!(
            t.require_finite().unwrap_err().to_string(),
            "input tensor `x`: element 1 is NaN, a finite number is required"
        );
    }

    #[test]
    fn op_selection() {
        let op = "label";
        let inputs = Inputs::new(vec![TensorView::from_slice(
            "op",
            &[op.len()],
            op.as_bytes(),
        )
        .unwrap()])
        .unwrap();
        assert_eq!(inputs.op(&["decide", "label"], "decide").unwrap(), "label");
        assert!(inputs.op(&["decide"], "decide").is_err());
        let none = Inputs::new(vec![]).unwrap();
        assert_eq!(none.op(&["decide", "label"], "decide").unwrap(), "decide");
    }
}
