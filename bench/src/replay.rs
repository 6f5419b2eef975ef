//! Replaying a dump through aeronav (the cold-start child), comparing decisions, and reading a
//! process's own memory high-water mark.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use aeronav_core::image::ImageView;
use aeronav_core::navigator::{Action, Decision, Observation};
use serde_json::json;

use crate::drive::open_navigator;
use crate::dump::{read_rgb_npy, Dump};
use crate::error::{BenchError, Result};

/// Tolerance on MOVE targets (metres; degrees for the yaw).
pub const TARGET_TOLERANCE: f64 = 1e-3;

/// Why two decisions differ, or `None` when they agree: same kind, same action token, MOVE targets
/// within `tol` on x, y, z and yaw.
pub fn decision_mismatch(expected: &Decision, found: &Decision, tol: f64) -> Option<String> {
    let kind = |a: &Action| match a {
        Action::Move { .. } => "MOVE",
        Action::Ask { .. } => "ASK",
        Action::Stop { .. } => "STOP",
    };
    let (ke, kf) = (kind(&expected.action), kind(&found.action));
    if ke != kf {
        return Some(format!("expected {ke}, found {kf}"));
    }
    if expected.token != found.token {
        return Some(format!(
            "expected token {:?}, found {:?}",
            expected.token, found.token
        ));
    }
    if let (Action::Move { target: a }, Action::Move { target: b }) =
        (&expected.action, &found.action)
    {
        let yaw_diff = ((a.yaw_deg - b.yaw_deg + 180.0).rem_euclid(360.0) - 180.0).abs();
        let diffs = [
            (a.x - b.x).abs(),
            (a.y - b.y).abs(),
            (a.z - b.z).abs(),
            yaw_diff,
        ];
        // `f64::max` would skip a NaN: a NaN coordinate never agrees.
        let worst = diffs.iter().fold(0.0f64, |m, d| {
            if d.is_nan() || m.is_nan() {
                f64::NAN
            } else {
                m.max(*d)
            }
        });
        if worst.is_nan() || worst > tol {
            return Some(format!(
                "MOVE targets differ by {worst:.2e} (> {tol:.0e}): expected {a:?}, found {b:?}"
            ));
        }
    }
    None
}

/// `VmHWM` (peak resident set) and `VmRSS` of this process in KiB, from `/proc/self/status`.
pub fn memory_kib() -> (Option<u64>, Option<u64>) {
    let Ok(text) = std::fs::read_to_string("/proc/self/status") else {
        return (None, None);
    };
    let field = |name: &str| {
        text.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse().ok())
    };
    (field("VmHWM:"), field("VmRSS:"))
}

fn emit(line: serde_json::Value) {
    let mut out = std::io::stdout().lock();
    // A closed pipe only loses the report; the parent then reports the missing line.
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

/// The cold-start child: opens the navigator of the dump (bundle from `bundle` or the dump),
/// replays up to `steps` of its observations and prints JSON lines: `{"event": "first_decision"}`
/// as soon as the first decision is made, then `{"event": "done", ...}` with the replay's results
/// and this process's peak memory.
pub fn cold_start_child(
    dump_dir: &Path,
    bundle: Option<&Path>,
    steps: usize,
    ort_lib: Option<&Path>,
) -> Result<bool> {
    let started = Instant::now();
    let dump = Dump::read(dump_dir)?;
    let bundle = bundle.unwrap_or(&dump.meta.bundle);
    let nav = open_navigator(
        bundle,
        dump.meta.pipeline,
        &dump.meta.plugin_overrides,
        ort_lib,
    )?;
    let opened_ms = started.elapsed().as_secs_f64() * 1e3;
    let mut ep = nav.begin(&dump.meta.instruction, dump.meta.start)?;
    let mut mismatches = Vec::new();
    let n = steps.min(dump.steps.len());
    for (i, s) in dump.steps.iter().take(n).enumerate() {
        let (w, h, pixels) = read_rgb_npy(&dump.dir.join(&s.view))?;
        let map = match &s.landmark_map {
            Some(m) => Some(read_rgb_npy(&dump.dir.join(m))?),
            None => None,
        };
        let obs = Observation {
            view: ImageView::packed(w, h, &pixels)?,
            pose: s.pose,
            landmark_map: match &map {
                Some((mw, mh, data)) => Some(ImageView::packed(*mw, *mh, data)?),
                None => None,
            },
        };
        let d = ep.step(&obs)?;
        if i == 0 {
            emit(json!({
                "event": "first_decision",
                "ms_since_main": started.elapsed().as_secs_f64() * 1e3,
                "navigator_open_ms": opened_ms,
            }));
        }
        if let Some(m) = decision_mismatch(&s.decision, &d, TARGET_TOLERANCE) {
            mismatches.push(format!("step {i}: {m}"));
        }
        if ep.is_finished() {
            break;
        }
    }
    let (hwm, rss) = memory_kib();
    emit(json!({
        "event": "done",
        "steps": n,
        "mismatches": mismatches,
        "vm_hwm_kib": hwm,
        "vm_rss_kib": rss,
    }));
    Ok(mismatches.is_empty())
}

/// Fails with the list of mismatches, if any.
pub fn require_no_mismatch(what: &str, mismatches: &[String]) -> Result<()> {
    if mismatches.is_empty() {
        Ok(())
    } else {
        Err(BenchError::invalid(
            what,
            "the decisions of the dump",
            mismatches.join("; "),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use aeronav_core::navigator::{Pose, Timings};

    fn decision(action: Action, token: Option<&str>) -> Decision {
        Decision {
            action,
            step: 0,
            progress: None,
            stop_probability: None,
            token: token.map(str::to_string),
            ran_model: true,
            timings: Timings::default(),
        }
    }

    fn mv(x: f64, yaw: f64) -> Action {
        Action::Move {
            target: Pose::new(x, 2.0, 30.0, yaw),
        }
    }

    #[test]
    fn decisions_agree_within_the_tolerance_only() {
        let a = decision(mv(1.0, 359.9996), None);
        assert_eq!(
            decision_mismatch(&a, &decision(mv(1.0009, 0.0), None), 1e-3),
            None,
            "yaw wraps around 360"
        );
        let far = decision_mismatch(&a, &decision(mv(1.002, 359.9996), None), 1e-3).unwrap();
        assert!(far.contains("2.00e-3"), "{far}");
        let stop = decision(
            Action::Stop {
                reason: "stop head".into(),
            },
            None,
        );
        assert_eq!(
            decision_mismatch(&a, &stop, 1e-3).unwrap(),
            "expected MOVE, found STOP"
        );
        let t = decision_mismatch(
            &decision(mv(1.0, 0.0), Some("[Up]")),
            &decision(mv(1.0, 0.0), Some("[Down]")),
            1e-3,
        )
        .unwrap();
        assert!(t.contains("[Up]") && t.contains("[Down]"), "{t}");
        let nan = decision(mv(f64::NAN, 0.0), None);
        assert!(
            decision_mismatch(&a, &nan, 1e-3).is_some(),
            "NaN never agrees"
        );
    }
}
