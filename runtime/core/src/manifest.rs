//! The bundle manifest (`manifest.json`): which graph plays which role, with its file, checksum and IO
//! contract; tokenizers; plugins chosen by id per kind with their configuration; generation settings
//! and pipeline parameters. Unknown fields are errors so that a typo never silently changes behaviour.
//! The format is documented in `models/README.md`.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The manifest schema this runtime reads.
pub const SCHEMA_VERSION: u32 = 1;

/// The variant name that picks a role's own graph (`graphs.<role>`), for a caller who wants it
/// where the manifest's `select` chooses a variant. No manifest may give a variant this name.
pub const BASE_VARIANT: &str = "base";

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub schema_version: u32,
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Role → graph.
    pub graphs: BTreeMap<String, GraphSpec>,
    /// Role → variant name → graph that may replace the role's graph (e.g. another vision backbone).
    #[serde(default)]
    pub variants: BTreeMap<String, BTreeMap<String, GraphSpec>>,
    /// Role → variant chosen by the manifest itself (the "manifest switch").
    #[serde(default)]
    pub select: BTreeMap<String, String>,
    #[serde(default)]
    pub tokenizers: BTreeMap<String, TokenizerSpec>,
    #[serde(default)]
    pub generation: Option<GenerationSpec>,
    /// Plugin kind → the plugin picked by id for that kind (Nav2-style) and its configuration. Kept as
    /// JSON here; the plugin host validates each entry when it loads the plugin.
    #[serde(default)]
    pub plugins: BTreeMap<String, serde_json::Value>,
    /// Pipeline name → its parameters (read by the pipeline that has that name).
    #[serde(default)]
    pub pipelines: BTreeMap<String, serde_json::Value>,
    /// Other files the bundle ships (training reports, licences), pinned like the graphs.
    #[serde(default)]
    pub files: Vec<FileSpec>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraphSpec {
    pub file: String,
    pub sha256: String,
    /// External-data files the graph reads (large weights live next to the graph).
    #[serde(default)]
    pub data_files: Vec<FileSpec>,
    #[serde(default)]
    pub optimization_level: Option<OptimizationLevel>,
    #[serde(default)]
    pub intra_threads: Option<usize>,
    pub inputs: Vec<TensorSpec>,
    pub outputs: Vec<TensorSpec>,
    /// Image preprocessing, for graphs that take pixels.
    #[serde(default)]
    pub preprocess: Option<ImagePreprocess>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileSpec {
    pub file: String,
    pub sha256: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OptimizationLevel {
    Disable,
    Basic,
    Extended,
    All,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TensorSpec {
    pub name: String,
    pub dtype: DType,
    pub shape: Vec<Dim>,
}

/// A dimension: a fixed size, or a symbol (`"batch"`, `"seq"`) that matches any size.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Dim {
    Fixed(i64),
    Symbol(String),
}

impl std::fmt::Display for Dim {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Dim::Fixed(n) => write!(f, "{n}"),
            Dim::Symbol(s) => f.write_str(s),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DType {
    Float32,
    Float16,
    Float64,
    Int64,
    Int32,
    Int8,
    Uint8,
    Bool,
}

impl std::fmt::Display for DType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = serde_json::to_value(self).ok();
        f.write_str(s.as_ref().and_then(|v| v.as_str()).unwrap_or("?"))
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImagePreprocess {
    pub width: u32,
    pub height: u32,
    /// Per-channel (RGB) mean and standard deviation in 0..255 pixel units: x' = (x − mean) / std.
    pub mean: [f32; 3],
    pub std: [f32; 3],
    #[serde(default)]
    pub resize_filter: ResizeFilter,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ResizeFilter {
    Nearest,
    #[default]
    Bilinear,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TokenizerSpec {
    pub file: String,
    pub sha256: String,
    #[serde(default)]
    pub max_length: Option<usize>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GenerationSpec {
    /// Jinja-style chat template as shipped with the language model.
    #[serde(default)]
    pub chat_template: Option<String>,
    #[serde(default)]
    pub bos_token_id: Option<u32>,
    #[serde(default)]
    pub eos_token_ids: Vec<u32>,
    #[serde(default)]
    pub context_length: Option<usize>,
    /// The prompt with which the navigator asks its commander a question.
    #[serde(default)]
    pub question_prompt: Option<String>,
    /// The first words of the drone's reply: the chat prompt ends with them and the decoder
    /// continues them, so a small model writes a question instead of echoing the transcript.
    #[serde(default)]
    pub question_prefix: Option<String>,
    /// Every decoder graph of the bundle writes a token's key and value into its `past` buffer
    /// when `present` is bound to the same memory (`com.microsoft.GroupQueryAttention` does), so
    /// decoding keeps one cache in place instead of a new `present` per token
    /// (`aeronav_core::generate`). A decoder whose `present` is its own tensor (a `Concat`) must
    /// leave this false, the default.
    #[serde(default)]
    pub cache_in_place: bool,
}

impl Manifest {
    /// Parses `manifest.json` text; errors name the JSON path of the offending field.
    pub fn parse(bundle: &Path, text: &str) -> Result<Manifest> {
        let de = &mut serde_json::Deserializer::from_str(text);
        let manifest: Manifest = serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            let inner = e.into_inner();
            let at = if path.is_empty() || path == "." {
                String::new()
            } else {
                format!("field `{path}`: ")
            };
            Error::Manifest {
                bundle: bundle.to_path_buf(),
                message: format!("{at}{inner}"),
            }
        })?;
        if manifest.schema_version != SCHEMA_VERSION {
            return Err(Error::Manifest {
                bundle: bundle.to_path_buf(),
                message: format!(
                    "field `schema_version`: expected {SCHEMA_VERSION}, found {}",
                    manifest.schema_version
                ),
            });
        }
        if let Some(role) = manifest
            .variants
            .iter()
            .find_map(|(role, v)| v.contains_key(BASE_VARIANT).then_some(role))
        {
            return Err(Error::Manifest {
                bundle: bundle.to_path_buf(),
                message: format!(
                    "field `variants.{role}.{BASE_VARIANT}`: expected another variant name, found \
                     `{BASE_VARIANT}`, which names the role's own graph in `graphs`"
                ),
            });
        }
        Ok(manifest)
    }

    /// Reads and parses `DIR/manifest.json`.
    pub fn read(bundle: &Path) -> Result<Manifest> {
        let path = bundle.join("manifest.json");
        let text = std::fs::read_to_string(&path)
            .map_err(|e| Error::io(&path, "cannot read the bundle manifest", e))?;
        Manifest::parse(bundle, &text)
    }

    /// The graph for `role`, after applying `select` and the caller's overrides. Choosing a variant
    /// name for one role chooses it for every role that has a variant of that name (a DINOv2 vision
    /// graph brings its own projector), unless that role is chosen explicitly.
    pub fn graph_for<'a>(
        &'a self,
        role: &str,
        overrides: &'a BTreeMap<String, String>,
    ) -> Option<(Option<&'a str>, &'a GraphSpec)> {
        let variants = self.variants.get(role);
        let chosen = overrides
            .get(role)
            .or_else(|| self.select.get(role))
            .or_else(|| {
                overrides
                    .values()
                    .chain(self.select.values())
                    .find(|name| variants.is_some_and(|v| v.contains_key(*name)))
            });
        match chosen {
            Some(variant) if variant == BASE_VARIANT => self.graphs.get(role).map(|g| (None, g)),
            Some(variant) => self
                .variants
                .get(role)
                .and_then(|v| v.get(variant))
                .map(|g| (Some(variant.as_str()), g)),
            None => self.graphs.get(role).map(|g| (None, g)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest() -> Manifest {
        let graph = |file: &str| serde_json::json!({"file": file, "sha256": "0".repeat(64), "inputs": [], "outputs": []});
        let text = serde_json::json!({
            "schema_version": 1,
            "name": "m",
            "graphs": {"vision": graph("v.onnx"), "projector": graph("p.onnx"), "decoder": graph("d.onnx")},
            "variants": {
                "vision": {"dino": graph("v_dino.onnx")},
                "projector": {"dino": graph("p_dino.onnx")},
                "decoder": {"q4": graph("d_q4.onnx")}
            }
        })
        .to_string();
        Manifest::parse(Path::new("b"), &text).unwrap()
    }

    #[test]
    fn a_variant_name_selects_that_variant_for_every_role_that_has_it() {
        let m = manifest();
        let none = BTreeMap::new();
        assert_eq!(m.graph_for("projector", &none).unwrap().1.file, "p.onnx");
        let dino = BTreeMap::from([("vision".to_string(), "dino".to_string())]);
        assert_eq!(m.graph_for("vision", &dino).unwrap().1.file, "v_dino.onnx");
        let (variant, spec) = m.graph_for("projector", &dino).unwrap();
        assert_eq!((variant, spec.file.as_str()), (Some("dino"), "p_dino.onnx"));
        assert_eq!(m.graph_for("decoder", &dino).unwrap().1.file, "d.onnx");
        let explicit = BTreeMap::from([
            ("vision".to_string(), "dino".to_string()),
            ("decoder".to_string(), "q4".to_string()),
        ]);
        assert_eq!(
            m.graph_for("decoder", &explicit).unwrap().1.file,
            "d_q4.onnx"
        );
        assert_eq!(
            m.graph_for("projector", &explicit).unwrap().1.file,
            "p_dino.onnx"
        );
    }

    #[test]
    fn the_base_name_picks_the_role_s_own_graph_over_the_manifest_s_select() {
        let mut m = manifest();
        m.select.insert("decoder".into(), "q4".into());
        let none = BTreeMap::new();
        assert_eq!(m.graph_for("decoder", &none).unwrap().1.file, "d_q4.onnx");
        let base = BTreeMap::from([("decoder".to_string(), BASE_VARIANT.to_string())]);
        let (variant, spec) = m.graph_for("decoder", &base).unwrap();
        assert_eq!((variant, spec.file.as_str()), (None, "d.onnx"));
        // Asking for one role's base graph chooses nothing for the other roles.
        assert_eq!(m.graph_for("vision", &base).unwrap().1.file, "v.onnx");
    }

    #[test]
    fn a_variant_may_not_be_called_by_the_base_name() {
        let graph = serde_json::json!({"file": "d.onnx", "sha256": "0".repeat(64), "inputs": [], "outputs": []});
        let text = serde_json::json!({
            "schema_version": 1,
            "name": "m",
            "graphs": {"decoder": graph},
            "variants": {"decoder": {BASE_VARIANT: graph}}
        })
        .to_string();
        let e = Manifest::parse(Path::new("b"), &text)
            .unwrap_err()
            .to_string();
        assert!(e.contains("field `variants.decoder.base`"), "{e}");
    }

    #[test]
    fn unknown_fields_are_rejected_with_their_path() {
        let text = r#"{"schema_version": 1, "name": "m", "graphs": {}, "plugin": {}}"#;
        let e = Manifest::parse(Path::new("b"), text)
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown field `plugin`"), "{e}");
        let text = r#"{"schema_version": 1, "name": "m", "graphs": {"vision": {"file": "v", "sha256": "x", "inputs": [], "outputs": [], "threads": 2}}}"#;
        let e = Manifest::parse(Path::new("b"), text)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("field `graphs.vision.threads`") || e.contains("field `graphs.vision`"),
            "{e}"
        );
    }
}
