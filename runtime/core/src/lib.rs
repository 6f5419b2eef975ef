//! aeronav's runtime core.
//!
//! It opens model bundles (a directory with `manifest.json`, ONNX graphs, tokenizers and plugin
//! configuration), verifies every pinned file, loads ONNX Runtime once per process, opens one session
//! per graph and checks each graph against the contract of its role. Pipelines and generation build on
//! the [`bundle::LoadedBundle`] this crate produces. Every session can run aeronav's own GGUF block
//! operators ([`gguf_kernels`]) and its attention operator ([`attention`]), which the default bundle's
//! `q4_aeronav` decoders use.

pub mod attention;
pub mod bundle;
pub mod contract;
pub mod dialogue;
pub mod encoders;
pub mod error;
pub mod generate;
pub mod gguf_kernels;
pub mod graph_cache;
pub mod image;
pub mod manifest;
pub mod navigator;
pub mod npy;
pub mod ort_env;
pub mod paths;
pub mod tensor;

pub use bundle::{Bundle, LoadOptions, LoadedBundle, Problem};
pub use error::{Error, Result};
pub use manifest::Manifest;
pub use tensor::{Tensor, TensorData};
