//! Helpers shared by the workspace-level integration tests: where the repository, the bundles and the
//! set-up's Python environment are. Tests fail (never skip) when set-up has not run, with the command
//! that fixes it.

use std::path::{Path, PathBuf};
use std::process::Command;

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .canonicalize()
        .unwrap()
}

fn bundle(name: &str, setup: &str) -> PathBuf {
    let dir = repo_root().join("models").join(name);
    assert!(
        dir.join("manifest.json").is_file(),
        "{} is missing: run `{setup}`",
        dir.display()
    );
    dir
}

pub fn tiny_bundle() -> PathBuf {
    bundle("tiny", "bash models/setup.sh --tiny-only")
}

/// A copy of the tiny bundle in `into`, with its manifest changed by `edit`.
pub fn tiny_copy(into: &Path, edit: impl FnOnce(&mut serde_json::Value)) -> PathBuf {
    let src = tiny_bundle();
    for entry in std::fs::read_dir(&src).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), into.join(entry.file_name())).unwrap();
    }
    let path = into.join("manifest.json");
    let mut manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut manifest);
    std::fs::write(&path, serde_json::to_string_pretty(&manifest).unwrap()).unwrap();
    into.to_path_buf()
}

pub fn default_bundle() -> PathBuf {
    bundle("default", "bash models/setup.sh")
}

/// The set-up's Python (with onnxruntime, numpy, gguf) for reference computations.
pub fn venv_python() -> PathBuf {
    let py = aeronav_core::paths::cache_dir().join("venv/bin/python");
    assert!(
        py.is_file(),
        "{} is missing: run `bash models/setup.sh`",
        py.display()
    );
    py
}

/// Runs a Python script of the repository with the set-up's Python; panics with its stderr on failure.
pub fn run_python(script: &str, args: &[&str]) -> String {
    let out = Command::new(venv_python())
        .arg(repo_root().join(script))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{script} failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// The shape and the bit patterns of an f32 tensor: for comparing tokens bit for bit.
pub fn f32_bits(t: &aeronav_core::tensor::Tensor) -> (Vec<usize>, Vec<u32>) {
    let data = t.as_f32().expect("f32 tokens");
    (t.shape.clone(), data.iter().map(|v| v.to_bits()).collect())
}

/// Runs up to `limit` decisions of `nav` on synthetic images (`view_at`: a view of
/// `view_side`² pixels and a landmark map of `map_side`²), flying to each MOVE target and
/// answering each question "go north"; returns the decisions. The episode starts at (500, 500),
/// 50 m up, with "fly to the red roof past the pond" (`fly_from` takes others).
pub fn fly(
    nav: &std::sync::Arc<aeronav_core::navigator::Navigator>,
    limit: usize,
    view_side: usize,
    map_side: usize,
) -> Vec<aeronav_core::navigator::Decision> {
    let start = aeronav_core::navigator::Pose::new(500.0, 500.0, 50.0, 0.0);
    let instruction = "fly to the red roof past the pond";
    fly_from(nav, instruction, start, limit, view_side, map_side)
}

/// `fly` from the pose `start` with `instruction`.
pub fn fly_from(
    nav: &std::sync::Arc<aeronav_core::navigator::Navigator>,
    instruction: &str,
    start: aeronav_core::navigator::Pose,
    limit: usize,
    view_side: usize,
    map_side: usize,
) -> Vec<aeronav_core::navigator::Decision> {
    use aeronav_core::image::ImageView;
    use aeronav_core::navigator::{Action, Observation, Pose};
    let mut pose = start;
    let mut ep = nav.begin(instruction, pose).unwrap();
    let mut out = Vec::new();
    for _ in 0..limit {
        let pixels = view_at(&pose, view_side);
        let map = view_at(&Pose::new(pose.y, pose.x, 0.0, 0.0), map_side);
        let obs = Observation {
            view: ImageView::packed(view_side, view_side, &pixels).unwrap(),
            pose,
            landmark_map: Some(ImageView::packed(map_side, map_side, &map).unwrap()),
        };
        let d = ep.step(&obs).unwrap();
        out.push(d.clone());
        match d.action {
            Action::Move { target } => pose = target,
            Action::Stop { .. } => break,
            Action::Ask { .. } => ep.answer("go north").unwrap(),
        }
    }
    out
}

/// A synthetic camera view that depends on the pose, so that moving changes what the drone sees.
pub fn view_at(pose: &aeronav_core::navigator::Pose, size: usize) -> Vec<u8> {
    let mut v = Vec::with_capacity(size * size * 3);
    for r in 0..size {
        for c in 0..size {
            let x = pose.x + c as f64 - size as f64 / 2.0;
            let y = pose.y - r as f64 + size as f64 / 2.0;
            let a = ((x / 17.0).sin() * 127.0 + 128.0) as u8;
            let b = ((y / 23.0).cos() * 127.0 + 128.0) as u8;
            v.extend_from_slice(&[a, b, a / 2 + b / 2]);
        }
    }
    v
}

/// A navigator for `pipeline` of `bundle` with these plugin overrides (the default options else).
pub fn open_navigator(
    bundle: &Path,
    pipeline: aeronav_core::navigator::PipelineKind,
    overrides: std::collections::BTreeMap<String, serde_json::Value>,
) -> std::sync::Arc<aeronav_core::navigator::Navigator> {
    use aeronav_core::navigator::{Navigator, NavigatorOptions};
    let options = NavigatorOptions {
        pipeline: Some(pipeline),
        plugin_overrides: overrides,
        ..NavigatorOptions::default()
    };
    std::sync::Arc::new(Navigator::open(bundle, options).unwrap())
}

/// The error `Navigator::open` gives for `pipeline` of `bundle`, with the default options; the
/// test fails if the navigator opens.
pub fn open_error(bundle: &Path, pipeline: aeronav_core::navigator::PipelineKind) -> String {
    use aeronav_core::navigator::{Navigator, NavigatorOptions};
    let options = NavigatorOptions {
        pipeline: Some(pipeline),
        ..NavigatorOptions::default()
    };
    match Navigator::open(bundle, options) {
        Ok(_) => panic!("{}: the navigator opened", bundle.display()),
        Err(e) => e.to_string(),
    }
}
