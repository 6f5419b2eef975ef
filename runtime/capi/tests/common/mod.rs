//! Shared by the integration tests: where the bundles and the built libraries are, derived bundles
//! with a changed decision rule, and small helpers over the C ABI.
#![allow(dead_code)]

use std::ffi::{CStr, CString};
use std::path::{Path, PathBuf};

use aeronav::*;

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A bundle under models/, or a failure that says how to create it.
pub fn bundle(name: &str) -> PathBuf {
    let dir = repo_root().join("models").join(name);
    assert!(
        dir.join("manifest.json").is_file(),
        "{}: no manifest.json; create the bundle with `bash models/setup.sh{}` first",
        dir.display(),
        if name == "tiny" { " --tiny-only" } else { "" }
    );
    dir
}

/// target/<profile>/deps: the test executables run from there, and cargo builds libaeronav.so,
/// libaeronav.a and the plugin cdylibs (dev-dependencies) into it.
pub fn deps_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    exe.parent()
        .expect("test executable directory")
        .to_path_buf()
}

/// A copy of `source` in `into` whose files are symbolic links to the original's, except for the
/// manifest, which `edit` changes (e.g. a decision rule that never stops early, or always asks).
pub fn derived_bundle(
    source: &Path,
    into: &Path,
    edit: impl FnOnce(&mut serde_json::Value),
) -> PathBuf {
    std::fs::create_dir_all(into).unwrap();
    for entry in std::fs::read_dir(source).unwrap() {
        let entry = entry.unwrap();
        if entry.file_name() == "manifest.json" {
            continue;
        }
        std::os::unix::fs::symlink(entry.path(), into.join(entry.file_name())).unwrap();
    }
    let text = std::fs::read_to_string(source.join("manifest.json")).unwrap();
    let mut manifest: serde_json::Value = serde_json::from_str(&text).unwrap();
    edit(&mut manifest);
    std::fs::write(
        into.join("manifest.json"),
        serde_json::to_string_pretty(&manifest).unwrap(),
    )
    .unwrap();
    into.to_path_buf()
}

/// The decision plugin's configuration in a manifest.
pub fn pnaq_config(
    manifest: &mut serde_json::Value,
) -> &mut serde_json::Map<String, serde_json::Value> {
    manifest["plugins"]["decision"]["config"]
        .as_object_mut()
        .expect("plugins.decision.config is an object")
}

/// The untrained stop head of the tiny and default bundles stops at the first step; with the
/// threshold at 1 (never exceeded by a probability) episodes run to the step limit.
pub fn never_stop_early(manifest: &mut serde_json::Value, max_steps: u64) {
    let c = pnaq_config(manifest);
    c.insert("stop_threshold".into(), 1.0.into());
    c.insert("max_steps".into(), max_steps.into());
}

pub fn last_error() -> String {
    unsafe { CStr::from_ptr(aeronav_last_error()) }
        .to_str()
        .expect("last error is UTF-8")
        .to_string()
}

pub fn cstring(s: &str) -> CString {
    CString::new(s).unwrap()
}

pub fn path_cstring(p: &Path) -> CString {
    CString::new(p.as_os_str().as_encoded_bytes()).unwrap()
}

/// Asserts the status, and for errors that the message mentions every fragment.
#[track_caller]
pub fn expect_status(got: aeronav_status, want: aeronav_status, fragments: &[&str]) {
    let message = last_error();
    assert_eq!(got, want, "last error: {message}");
    if want == AERONAV_OK {
        assert_eq!(message, "", "a successful call clears the last error");
    }
    for f in fragments {
        assert!(message.contains(f), "expected `{f}` in: {message}");
    }
}

pub fn open_navigator(
    bundle: &Path,
    configure: impl FnOnce(&mut aeronav_params),
) -> *mut aeronav_navigator {
    let mut params = aeronav_default_params();
    params.intra_op_threads = 1;
    configure(&mut params);
    let dir = path_cstring(bundle);
    let mut nav = std::ptr::null_mut();
    let s = unsafe { aeronav_navigator_new(dir.as_ptr(), &params, &mut nav) };
    expect_status(s, AERONAV_OK, &[]);
    assert!(!nav.is_null());
    nav
}

pub fn begin(
    nav: *mut aeronav_navigator,
    instruction: &str,
    start: aeronav_pose,
) -> *mut aeronav_episode {
    let text = cstring(instruction);
    let mut ep = std::ptr::null_mut();
    let s = unsafe { aeronav_episode_begin(nav, text.as_ptr(), &start, &mut ep) };
    expect_status(s, AERONAV_OK, &[]);
    assert!(!ep.is_null());
    ep
}

pub fn pose(x: f64, y: f64, z: f64, yaw_deg: f64) -> aeronav_pose {
    aeronav_pose { x, y, z, yaw_deg }
}

/// A test image whose pixels depend on `seed`, stored with `pad` bytes after each row.
pub struct TestImage {
    pub pixels: Vec<u8>,
    pub width: usize,
    pub height: usize,
    pub stride: usize,
}

impl TestImage {
    pub fn new(width: usize, height: usize, pad: usize, seed: u32) -> TestImage {
        let stride = width * 3 + pad;
        let mut pixels = vec![0u8; stride * height];
        for y in 0..height {
            for x in 0..width {
                for c in 0..3 {
                    let v = (x as u32 * 7 + y as u32 * 13 + c as u32 * 61 + seed * 97) % 251;
                    pixels[y * stride + x * 3 + c] = v as u8;
                }
            }
        }
        TestImage {
            pixels,
            width,
            height,
            stride,
        }
    }

    pub fn view(&self) -> aeronav_image {
        aeronav_image {
            data: self.pixels.as_ptr(),
            size: self.pixels.len(),
            width: self.width,
            height: self.height,
            stride: self.stride,
        }
    }
}

pub fn empty_decision() -> aeronav_decision {
    aeronav_decision {
        struct_size: std::mem::size_of::<aeronav_decision>() as u32,
        action: AERONAV_ACTION_NONE,
        step: usize::MAX,
        target: pose(-1.0, -1.0, -1.0, -1.0),
        question: std::ptr::null(),
        stop_reason: std::ptr::null(),
        token: std::ptr::null(),
        progress: -1.0,
        stop_probability: -1.0,
        ran_model: false,
        total_ms: -1.0,
        timings: std::ptr::null(),
        n_timings: 0,
    }
}

pub fn opt_str(p: *const std::ffi::c_char) -> Option<String> {
    (!p.is_null()).then(|| unsafe { CStr::from_ptr(p) }.to_str().unwrap().to_string())
}
