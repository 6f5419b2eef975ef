//! Running the Python reference (`bench/python/aeronav_reference.py`, embedded in this crate so
//! the benchmark works from any directory) as a child process and reading its JSON.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use serde::Deserialize;

use crate::error::{BenchError, Result};
use crate::stats::StepTiming;

/// The reference script's source.
pub const REFERENCE_SOURCE: &str = include_str!("../python/aeronav_reference.py");

/// The set-up's Python (`<cache>/venv/bin/python`), when it exists.
pub fn default_python() -> Option<PathBuf> {
    let p = aeronav_core::paths::cache_dir().join("venv/bin/python");
    p.is_file().then_some(p)
}

/// A Python interpreter and the reference script written next to the benchmark's outputs.
#[derive(Debug, Clone)]
pub struct Reference {
    pub python: PathBuf,
    pub script: PathBuf,
}

/// One step as the reference timed it.
#[derive(Debug, Clone, Deserialize)]
pub struct RefStep {
    pub step: usize,
    pub stages: Vec<(String, f64)>,
    pub total_ms: f64,
    pub ran_model: bool,
}

impl RefStep {
    pub fn timing(&self) -> StepTiming {
        StepTiming {
            step: self.step,
            stages: self.stages.clone(),
            total_ms: self.total_ms,
        }
    }
}

#[derive(Debug, Clone, Deserialize, serde::Serialize)]
pub struct Parity {
    pub checked: usize,
    pub mismatches: Vec<String>,
    pub max_target_diff_m: f64,
    pub max_progress_diff: f64,
}

#[derive(Debug, Clone, Deserialize)]
pub struct ReplayReport {
    pub pipeline: String,
    pub steps: usize,
    pub reps: usize,
    /// Per repetition, per step.
    pub timings: Vec<Vec<RefStep>>,
    pub parity: Parity,
    pub versions: serde_json::Value,
}

impl ReplayReport {
    /// One report of several replays of the same dump: their repetitions in order, and their
    /// parity checks together (each replay checks the same decisions). `None` for none.
    pub fn merge(reports: Vec<ReplayReport>) -> Option<ReplayReport> {
        let mut reports = reports.into_iter();
        let mut all = reports.next()?;
        for r in reports {
            all.reps += r.reps;
            all.timings.extend(r.timings);
            all.parity.checked = all.parity.checked.max(r.parity.checked);
            for m in r.parity.mismatches {
                if !all.parity.mismatches.contains(&m) {
                    all.parity.mismatches.push(m);
                }
            }
            all.parity.max_target_diff_m =
                all.parity.max_target_diff_m.max(r.parity.max_target_diff_m);
            all.parity.max_progress_diff =
                all.parity.max_progress_diff.max(r.parity.max_progress_diff);
        }
        Some(all)
    }
}

impl Reference {
    /// Writes the embedded script into `dir` (so a run uses exactly the source it was built with).
    pub fn install(python: &Path, dir: &Path) -> Result<Reference> {
        std::fs::create_dir_all(dir).map_err(|e| BenchError::io(dir, "cannot create", e))?;
        let script = dir.join("aeronav_reference.py");
        std::fs::write(&script, REFERENCE_SOURCE)
            .map_err(|e| BenchError::io(&script, "cannot write", e))?;
        Ok(Reference {
            python: python.to_path_buf(),
            script,
        })
    }

    pub fn command(&self, args: &[&str]) -> Command {
        let mut c = Command::new(&self.python);
        c.arg(&self.script).args(args);
        c
    }

    fn describe(&self, args: &[&str]) -> String {
        format!(
            "{} {} {}",
            self.python.display(),
            self.script.display(),
            args.join(" ")
        )
    }

    /// Runs `args`; returns stdout when the exit status is 0 (or `accept_failure`).
    pub fn run(&self, args: &[&str], accept_failure: bool) -> Result<(bool, String)> {
        let out = self
            .command(args)
            .stdin(Stdio::null())
            .output()
            .map_err(|e| BenchError::Child {
                command: self.describe(args),
                message: format!("cannot start: {e}"),
            })?;
        let ok = out.status.success();
        if !ok && !accept_failure {
            return Err(BenchError::Child {
                command: self.describe(args),
                message: format!(
                    "exited with {}: {}",
                    out.status,
                    String::from_utf8_lossy(&out.stderr).trim()
                ),
            });
        }
        Ok((ok, String::from_utf8_lossy(&out.stdout).into_owned()))
    }

    fn json<T: for<'de> Deserialize<'de>>(&self, args: &[&str], text: &str) -> Result<T> {
        serde_json::from_str(text.trim()).map_err(|e| BenchError::Child {
            command: self.describe(args),
            message: format!("expected its JSON report on stdout: {e}; found {text:?}"),
        })
    }

    /// `Python X, numpy Y, onnxruntime Z` of the interpreter.
    pub fn versions(&self) -> Result<String> {
        let code = "import sys, numpy, onnxruntime; print(f'Python {sys.version.split()[0]}, numpy {numpy.__version__}, onnxruntime {onnxruntime.__version__}')";
        let out = Command::new(&self.python)
            .args(["-c", code])
            .stdin(Stdio::null())
            .output()
            .map_err(|e| BenchError::Child {
                command: self.python.display().to_string(),
                message: format!("cannot start: {e}"),
            })?;
        if !out.status.success() {
            return Err(BenchError::Child {
                command: format!("{} -c …", self.python.display()),
                message: format!(
                    "cannot import numpy and onnxruntime: {}",
                    String::from_utf8_lossy(&out.stderr).trim()
                ),
            });
        }
        Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
    }

    /// Replays a dump `reps` times; the parity result is in the report (a mismatch is not an error
    /// here: the caller decides).
    pub fn replay(&self, dump: &Path, reps: usize, json_out: &Path) -> Result<ReplayReport> {
        let (d, j, r) = (
            dump.display().to_string(),
            json_out.display().to_string(),
            reps.to_string(),
        );
        let args = ["replay", "--dump", &d, "--reps", &r, "--json", &j];
        let out = self
            .command(&args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .output()
            .map_err(|e| BenchError::Child {
                command: self.describe(&args),
                message: format!("cannot start: {e}"),
            })?;
        let text = std::fs::read_to_string(json_out).map_err(|e| BenchError::Child {
            command: self.describe(&args),
            message: format!(
                "no report in {} ({e}); exit {}: {}",
                json_out.display(),
                out.status,
                String::from_utf8_lossy(&out.stderr).trim()
            ),
        })?;
        self.json(&args, &text)
    }

    /// FLOPs (2 · MACs of Conv/MatMul/Gemm) of a graph at the given symbolic input sizes.
    pub fn flops(&self, model: &Path, dims: &[(&str, usize)]) -> Result<f64> {
        let m = model.display().to_string();
        let dims: Vec<String> = dims.iter().map(|(k, v)| format!("{k}={v}")).collect();
        let mut args = vec!["flops", "--model", &m, "--dims"];
        args.extend(dims.iter().map(String::as_str));
        let (_, out) = self.run(&args, false)?;
        let v: serde_json::Value = self.json(&args, &out)?;
        v["flops"].as_f64().ok_or_else(|| BenchError::Child {
            command: self.describe(&args),
            message: format!("expected a numeric `flops` field, found {v}"),
        })
    }

    /// Peak fp32 matmul GFLOP/s on 2 threads: (ONNX Runtime, numpy).
    pub fn peak(&self, n: usize, reps: usize) -> Result<(f64, f64, String)> {
        let (n, r) = (n.to_string(), reps.to_string());
        let args = ["peak", "--n", &n, "--reps", &r];
        let (_, out) = self.run(&args, false)?;
        let v: serde_json::Value = self.json(&args, &out)?;
        let num = |k: &str| {
            v[k].as_f64().ok_or_else(|| BenchError::Child {
                command: self.describe(&args),
                message: format!("expected a numeric `{k}` field, found {v}"),
            })
        };
        Ok((
            num("ort_matmul_gflops")?,
            num("numpy_matmul_gflops")?,
            v["what"].as_str().unwrap_or_default().to_string(),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(total_ms: f64, mismatches: &[&str], diff: f64) -> ReplayReport {
        ReplayReport {
            pipeline: "aerialvla".into(),
            steps: 1,
            reps: 1,
            timings: vec![vec![RefStep {
                step: 0,
                stages: vec![("vision".into(), total_ms)],
                total_ms,
                ran_model: true,
            }]],
            parity: Parity {
                checked: 1,
                mismatches: mismatches.iter().map(|m| m.to_string()).collect(),
                max_target_diff_m: diff,
                max_progress_diff: 0.0,
            },
            versions: serde_json::Value::Null,
        }
    }

    #[test]
    fn merged_replays_keep_every_repetition_and_every_mismatch_once() {
        assert!(ReplayReport::merge(Vec::new()).is_none());
        let merged = ReplayReport::merge(vec![
            report(10.0, &["step 3"], 0.0),
            report(12.0, &["step 3", "step 7"], 2e-4),
        ])
        .unwrap();
        assert_eq!(merged.reps, 2);
        let totals: Vec<f64> = merged.timings.iter().map(|r| r[0].total_ms).collect();
        assert_eq!(totals, [10.0, 12.0]);
        assert_eq!(merged.parity.checked, 1);
        assert_eq!(merged.parity.mismatches, ["step 3", "step 7"]);
        assert_eq!(merged.parity.max_target_diff_m, 2e-4);
    }
}
