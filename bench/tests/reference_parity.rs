//! The Python reference (`bench/python/aeronav_reference.py`: numpy + Python onnxruntime) replays
//! episodes that aeronav ran in the built-in world and must reach the same decisions: same
//! MOVE/STOP, same action token, MOVE targets within 1e-3 m. A deliberately altered dump must make
//! it fail, so the check can fail.
//!
//! Needs the default bundle and the set-up's Python (`bash models/setup.sh`); fails, never skips,
//! without them.

use std::path::{Path, PathBuf};
use std::process::Command;

use aeronav_bench::drive::{dump_episode, open_navigator, BenchWorld};
use aeronav_bench::dump::Dump;
use aeronav_core::navigator::{Action, PipelineKind};
use serde_json::json;

fn default_bundle() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/default");
    assert!(
        dir.join("manifest.json").is_file(),
        "{} is missing: run `bash models/setup.sh`",
        dir.display()
    );
    dir.canonicalize().unwrap()
}

fn python() -> PathBuf {
    aeronav_bench::python::default_python()
        .expect("the set-up's venv Python is missing: run `bash models/setup.sh`")
}

fn reference_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("python/aeronav_reference.py")
}

/// Runs the reference's replay on `dump`; returns (success, stderr).
fn replay(dump: &Path) -> (bool, String) {
    let out = Command::new(python())
        .arg(reference_script())
        .args(["replay", "--dump"])
        .arg(dump)
        .args(["--warmup", "0"])
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn dump(pipeline: PipelineKind, steps: usize, overrides: serde_json::Value, dir: &Path) -> Dump {
    let overrides = serde_json::from_value(overrides).unwrap();
    let nav = open_navigator(&default_bundle(), pipeline, &overrides, None).unwrap();
    let world = BenchWorld::new(2000, 0).unwrap();
    dump_episode(&nav, &world, steps, &overrides, dir)
        .unwrap()
        .0
}

#[test]
fn the_python_reference_reaches_aeronavs_decisions_and_notices_a_difference() {
    let tmp = tempfile::tempdir().unwrap();

    // AerialVLA: six MOVEs (the map grows, the crops see up to five past steps), then STOP at the
    // step budget.
    let aerial_dir = tmp.path().join("aerialvla");
    let aerial = dump(
        PipelineKind::AerialVla,
        8,
        json!({"decision": {"ask": false, "max_steps": 6, "stop_threshold": 1.0}}),
        &aerial_dir,
    );
    let kinds: Vec<&str> = aerial
        .steps
        .iter()
        .map(|s| match s.decision.action {
            Action::Move { .. } => "MOVE",
            Action::Stop { .. } => "STOP",
            Action::Ask { .. } => "ASK",
        })
        .collect();
    assert_eq!(
        kinds,
        ["MOVE", "MOVE", "MOVE", "MOVE", "MOVE", "MOVE", "STOP"]
    );
    let (ok, stderr) = replay(&aerial_dir);
    assert!(ok, "AerialVLA decisions differ:\n{stderr}");
    assert!(
        stderr.contains("7 decisions checked, 0 mismatches"),
        "{stderr}"
    );

    // CityNav: grouped action tokens, the landmark map, the history.
    let city_dir = tmp.path().join("citynav");
    let city = dump(PipelineKind::CityNav, 10, json!({}), &city_dir);
    assert_eq!(city.steps.len(), 10);
    assert!(city.steps.iter().all(|s| s.decision.token.is_some()));
    let (ok, stderr) = replay(&city_dir);
    assert!(ok, "CityNav decisions differ:\n{stderr}");

    // The same AerialVLA dump with one target moved by 2 mm must fail, naming the step.
    let mut altered = Dump::read(&aerial_dir).unwrap();
    let Action::Move { target } = &mut altered.steps[2].decision.action else {
        panic!("step 2 is a MOVE");
    };
    target.x += 2e-3;
    altered.rewrite_steps().unwrap();
    let (ok, stderr) = replay(&aerial_dir);
    assert!(!ok, "a 2 mm difference went unnoticed:\n{stderr}");
    assert!(
        stderr.contains("step 2: MOVE targets differ by 2.00e-03"),
        "{stderr}"
    );

    // A STOP where aeronav moved must fail too.
    let mut altered = Dump::read(&city_dir).unwrap();
    altered.steps[4].decision.action = Action::Stop {
        reason: "altered".into(),
    };
    altered.rewrite_steps().unwrap();
    let (ok, stderr) = replay(&city_dir);
    assert!(!ok, "a changed decision kind went unnoticed:\n{stderr}");
    assert!(
        stderr.contains("step 4: expected STOP, found MOVE"),
        "{stderr}"
    );
}
