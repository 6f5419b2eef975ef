//! Cold start and peak memory, measured on child processes: the time from spawning the process to
//! its first decision (read as a JSON line on its stdout), and the peak resident set (`VmHWM`) the
//! child reports when it has replayed its steps.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::error::{BenchError, Result};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ColdSample {
    /// Spawn → the first decision's line on stdout.
    pub first_decision_ms: f64,
    /// What the child itself measured from its `main` to the first decision.
    pub child_ms_since_main: Option<f64>,
    /// Of that, opening the navigator (bundle, sessions, plugins).
    pub child_open_ms: Option<f64>,
    pub peak_rss_kib: Option<u64>,
    pub steps: usize,
    pub mismatches: Vec<String>,
}

/// Spawns `cmd` (stdout piped, stderr to `stderr_file`) and reads the child protocol of
/// [`crate::replay::cold_start_child`].
pub fn measure(mut cmd: Command, stderr_file: &Path) -> Result<ColdSample> {
    let describe = format!("{cmd:?}");
    let err = |message: String| BenchError::Child {
        command: describe.clone(),
        message,
    };
    let stderr = std::fs::File::create(stderr_file)
        .map_err(|e| BenchError::io(stderr_file, "cannot create", e))?;
    let t0 = Instant::now();
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(stderr)
        .spawn()
        .map_err(|e| err(format!("cannot start: {e}")))?;
    let stdout = child.stdout.take().expect("stdout is piped");
    let mut first = None;
    let mut done = None;
    for line in BufReader::new(stdout).lines() {
        let line = line.map_err(|e| err(format!("reading stdout: {e}")))?;
        let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) else {
            continue;
        };
        match v["event"].as_str() {
            Some("first_decision") if first.is_none() => {
                first = Some((t0.elapsed().as_secs_f64() * 1e3, v));
            }
            Some("done") => done = Some(v),
            _ => {}
        }
    }
    let status = child
        .wait()
        .map_err(|e| err(format!("waiting for it: {e}")))?;
    let tail = || {
        std::fs::read_to_string(stderr_file)
            .unwrap_or_default()
            .lines()
            .rev()
            .take(5)
            .collect::<Vec<_>>()
            .join(" | ")
    };
    let (Some((first_ms, first)), Some(done)) = (first, done) else {
        return Err(err(format!(
            "expected `first_decision` and `done` lines on stdout; exit {status}; stderr: {}",
            tail()
        )));
    };
    let mismatches: Vec<String> = done["mismatches"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|m| m.as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default();
    if !status.success() && mismatches.is_empty() {
        return Err(err(format!("exited with {status}; stderr: {}", tail())));
    }
    Ok(ColdSample {
        first_decision_ms: first_ms,
        child_ms_since_main: first["ms_since_main"].as_f64(),
        child_open_ms: first["navigator_open_ms"].as_f64(),
        peak_rss_kib: done["vm_hwm_kib"].as_u64(),
        steps: done["steps"].as_u64().unwrap_or(0) as usize,
        mismatches,
    })
}
