//! aeronav-bench: how fast aeronav is on a 2-core computer, and against what.
//!
//! - [`suite::run_suite`] is `aeronav bench`: per-stage step latency of both pipelines in the
//!   built-in world, latency against the episode's history length (JSON, markdown, PNG chart),
//!   question generation (prefill, decode tokens/s; fp32 and 4-bit), vision graphs against a
//!   measured fp32 matmul peak, 4-bit decoding against a measured memory bandwidth, cold start and
//!   peak memory of child processes — side by side with the Python reference.
//! - [`drive`] runs benchmark episodes and [`dump`] writes what the navigator saw and decided, so
//!   that `bench/python/aeronav_reference.py` (numpy + Python onnxruntime, the same bundle) can
//!   replay it and must reach the same decisions.
//! - `src/bin/plugin_steps.rs` times the hstf, sta and pnaq plugins alone through the C ABI;
//!   `src/bin/plugin_ab.rs` runs two builds of the plugins inside navigators, side by side.

pub mod chart;
pub mod child;
pub mod drive;
pub mod dump;
pub mod error;
pub mod graphs;
pub mod hardware;
pub mod python;
pub mod replay;
pub mod report;
pub mod stats;
pub mod suite;
pub mod summary;

pub use error::{BenchError, Result};
