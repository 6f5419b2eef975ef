//! The C ABI called directly from Rust on the tiny bundle: every argument's error, state errors,
//! handle checks, threads, and decisions equal to the navigator's own.

mod common;

use std::ffi::{c_char, CStr};
use std::ptr::{null, null_mut};
use std::sync::Arc;

use aeronav::*;
use common::*;

fn tiny_navigator() -> *mut aeronav_navigator {
    open_navigator(&bundle("tiny"), |_| {})
}

/// The tiny bundle with a decision rule that runs `max_steps` MOVEs before stopping.
fn long_tiny(dir: &tempfile::TempDir, max_steps: u64) -> std::path::PathBuf {
    derived_bundle(&bundle("tiny"), &dir.path().join("tiny"), |m| {
        never_stop_early(m, max_steps)
    })
}

#[test]
fn version_abi_and_default_params() {
    let v = unsafe { CStr::from_ptr(aeronav_version()) }
        .to_str()
        .unwrap();
    assert_eq!(v, env!("CARGO_PKG_VERSION"));
    assert_eq!(aeronav_abi_version(), AERONAV_ABI_VERSION);
    let p = aeronav_default_params();
    assert_eq!(
        p.struct_size as usize,
        std::mem::size_of::<aeronav_params>()
    );
    assert_eq!(p.pipeline, AERONAV_PIPELINE_BUNDLE_DEFAULT);
    assert!(p.ort_library_path.is_null() && p.plugin_dir.is_null() && p.variants.is_null());
    assert_eq!(p.intra_op_threads, 0);
    assert!(p.ask_enabled);
    assert_eq!(p.may_stop, 1);
}

/// The kinds of the decisions of one episode of `max` steps on `nav` (ends at the first STOP).
fn decision_kinds(nav: *mut aeronav_navigator, max: usize) -> Vec<aeronav_action> {
    let mut p = pose(0.0, 0.0, 50.0, 0.0);
    let ep = begin(nav, "fly north", p);
    let img = TestImage::new(40, 40, 0, 4);
    let mut kinds = Vec::new();
    for _ in 0..max {
        let mut d = empty_decision();
        let s = unsafe { aeronav_episode_step(ep, &img.view(), &p, &mut d) };
        expect_status(s, AERONAV_OK, &[]);
        kinds.push(d.action);
        if d.action != AERONAV_ACTION_MOVE {
            break;
        }
        p = d.target;
    }
    aeronav_episode_free(ep);
    kinds
}

#[test]
fn may_stop_off_runs_to_the_step_limit_and_a_first_version_caller_keeps_the_default() {
    let tmp = tempfile::tempdir().unwrap();
    // The tiny bundle's untrained stop head stops at once; 6 steps before the step limit.
    let dir = derived_bundle(&bundle("tiny"), &tmp.path().join("tiny"), |m| {
        pnaq_config(m).insert("max_steps".into(), 6.into());
    });
    let nav = open_navigator(&dir, |_| {});
    assert_eq!(decision_kinds(nav, 10), [AERONAV_ACTION_STOP]);
    aeronav_navigator_free(nav);

    let nav = open_navigator(&dir, |p| p.may_stop = 0);
    let kinds = decision_kinds(nav, 10);
    assert_eq!(kinds.len(), 7, "{kinds:?}");
    assert!(
        kinds[..6].iter().all(|&k| k == AERONAV_ACTION_MOVE),
        "{kinds:?}"
    );
    assert_eq!(kinds[6], AERONAV_ACTION_STOP, "the step limit ends it");
    aeronav_navigator_free(nav);

    // A caller compiled against the first version: its struct ends before may_stop, whatever
    // lies there is not read.
    let nav = open_navigator(&dir, |p| {
        p.struct_size = std::mem::offset_of!(aeronav_params, may_stop) as u32;
        p.may_stop = 7;
    });
    assert_eq!(decision_kinds(nav, 10), [AERONAV_ACTION_STOP]);
    aeronav_navigator_free(nav);
}

#[test]
fn navigator_new_rejects_each_bad_argument() {
    let dir = path_cstring(&bundle("tiny"));
    let params = aeronav_default_params();
    let mut nav: *mut aeronav_navigator = 8 as *mut _;
    unsafe {
        let s = aeronav_navigator_new(null(), &params, &mut nav);
        expect_status(
            s,
            AERONAV_ERR_INVALID_ARGUMENT,
            &["aeronav_navigator_new", "bundle_dir", "NULL"],
        );
        assert!(nav.is_null(), "*out is set to NULL on failure");

        let s = aeronav_navigator_new(dir.as_ptr(), null(), &mut nav);
        expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, &["params", "NULL"]);

        let s = aeronav_navigator_new(dir.as_ptr(), &params, null_mut());
        expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, &["out", "NULL"]);

        let refused = |p: &aeronav_params, fragments: &[&str]| {
            let mut nav: *mut aeronav_navigator = 8 as *mut _;
            let s = aeronav_navigator_new(dir.as_ptr(), p, &mut nav);
            expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, fragments);
            assert!(nav.is_null(), "*out is set to NULL on failure");
        };
        let mut small = params;
        small.struct_size = 8;
        refused(&small, &["params->struct_size", "found 8"]);

        // Values C can put in an enum or bool field that Rust could not represent.
        let mut bad = params;
        (std::ptr::addr_of_mut!(bad.pipeline) as *mut u32).write(7);
        refused(&bad, &["params->pipeline", "found 7"]);
        let mut bad = params;
        (std::ptr::addr_of_mut!(bad.ask_enabled) as *mut u8).write(2);
        refused(&bad, &["params->ask_enabled", "found 2"]);
        let mut bad = params;
        bad.may_stop = 2;
        refused(&bad, &["params->may_stop", "found 2"]);

        let mut bad = params;
        bad.intra_op_threads = -3;
        refused(&bad, &["intra_op_threads", "-3"]);

        let garbage = cstring("decoder");
        let mut bad = params;
        bad.variants = garbage.as_ptr();
        refused(&bad, &["params->variants", "`decoder`"]);

        let unknown = cstring("vision=no_such_variant");
        let mut bad = params;
        bad.variants = unknown.as_ptr();
        let s = aeronav_navigator_new(dir.as_ptr(), &bad, &mut nav);
        expect_status(s, AERONAV_ERR_BUNDLE, &["no_such_variant"]);
        assert!(nav.is_null());

        let missing = cstring("/nonexistent/aeronav-bundle");
        let s = aeronav_navigator_new(missing.as_ptr(), &params, &mut nav);
        expect_status(s, AERONAV_ERR_BUNDLE, &["/nonexistent/aeronav-bundle"]);
    }
}

#[test]
fn a_pipeline_the_bundle_lacks_or_a_missing_plugin_is_reported_as_such() {
    let tmp = tempfile::tempdir().unwrap();
    let only_aerialvla = derived_bundle(&bundle("tiny"), &tmp.path().join("a"), |m| {
        m["pipelines"].as_object_mut().unwrap().remove("citynav");
    });
    let dir = path_cstring(&only_aerialvla);
    let mut params = aeronav_default_params();
    params.pipeline = AERONAV_PIPELINE_CITYNAV;
    let mut nav = null_mut();
    let s = unsafe { aeronav_navigator_new(dir.as_ptr(), &params, &mut nav) };
    expect_status(s, AERONAV_ERR_BUNDLE, &["pipelines.citynav"]);

    let no_plugin = derived_bundle(&bundle("tiny"), &tmp.path().join("b"), |m| {
        m["plugins"]["decision"]["id"] = "aeronav.no_such_plugin".into();
    });
    let dir = path_cstring(&no_plugin);
    let params = aeronav_default_params();
    let s = unsafe { aeronav_navigator_new(dir.as_ptr(), &params, &mut nav) };
    expect_status(s, AERONAV_ERR_PLUGIN, &["aeronav.no_such_plugin"]);
    assert!(nav.is_null());
}

#[test]
fn navigator_reports_its_pipeline() {
    let nav = tiny_navigator();
    let mut p = AERONAV_PIPELINE_BUNDLE_DEFAULT;
    expect_status(
        unsafe { aeronav_navigator_pipeline(nav, &mut p) },
        AERONAV_OK,
        &[],
    );
    assert_eq!(
        p, AERONAV_PIPELINE_AERIALVLA,
        "the tiny bundle lists aerialvla first"
    );
    let city = open_navigator(&bundle("tiny"), |p| p.pipeline = AERONAV_PIPELINE_CITYNAV);
    expect_status(
        unsafe { aeronav_navigator_pipeline(city, &mut p) },
        AERONAV_OK,
        &[],
    );
    assert_eq!(p, AERONAV_PIPELINE_CITYNAV);
    let s = unsafe { aeronav_navigator_pipeline(null(), &mut p) };
    expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, &["navigator", "NULL"]);
    let s = unsafe { aeronav_navigator_pipeline(nav, null_mut()) };
    expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, &["out"]);
    aeronav_navigator_free(nav);
    aeronav_navigator_free(city);
}

#[test]
fn episode_begin_rejects_each_bad_argument() {
    let nav = tiny_navigator();
    let text = cstring("fly north");
    let start = pose(0.0, 0.0, 50.0, 0.0);
    let mut ep: *mut aeronav_episode = 8 as *mut _;
    unsafe {
        let s = aeronav_episode_begin(null_mut(), text.as_ptr(), &start, &mut ep);
        expect_status(
            s,
            AERONAV_ERR_INVALID_ARGUMENT,
            &["aeronav_episode_begin", "navigator", "NULL"],
        );
        assert!(ep.is_null());
        let s = aeronav_episode_begin(nav, null(), &start, &mut ep);
        expect_status(
            s,
            AERONAV_ERR_INVALID_ARGUMENT,
            &["instruction_utf8", "NULL"],
        );
        let s = aeronav_episode_begin(nav, text.as_ptr(), null(), &mut ep);
        expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, &["start", "NULL"]);
        let s = aeronav_episode_begin(nav, text.as_ptr(), &start, null_mut());
        expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, &["out", "NULL"]);

        let latin1 = b"caf\xe9 north\0";
        let s = aeronav_episode_begin(nav, latin1.as_ptr() as *const c_char, &start, &mut ep);
        expect_status(
            s,
            AERONAV_ERR_INVALID_INPUT,
            &["instruction_utf8", "UTF-8", "byte 3"],
        );

        for (field, value) in [
            ("x", f64::NAN),
            ("y", f64::INFINITY),
            ("z", f64::NEG_INFINITY),
            ("yaw_deg", f64::NAN),
        ] {
            let mut p = start;
            match field {
                "x" => p.x = value,
                "y" => p.y = value,
                "z" => p.z = value,
                _ => p.yaw_deg = value,
            }
            let s = aeronav_episode_begin(nav, text.as_ptr(), &p, &mut ep);
            expect_status(
                s,
                AERONAV_ERR_INVALID_INPUT,
                &[&format!("start pose.{field}"), "finite"],
            );
            assert!(ep.is_null());
        }
    }
    aeronav_navigator_free(nav);
}

#[test]
fn a_one_megabyte_instruction_is_accepted_and_the_episode_steps() {
    let nav = tiny_navigator();
    let long: String = "fly past the red roof and turn left at the river ".repeat(21_000);
    assert!(long.len() > 1_000_000);
    let ep = begin(nav, &long, pose(0.0, 0.0, 50.0, 0.0));
    let img = TestImage::new(64, 64, 0, 1);
    let mut d = empty_decision();
    let s = unsafe { aeronav_episode_step(ep, &img.view(), &pose(0.0, 0.0, 50.0, 0.0), &mut d) };
    expect_status(s, AERONAV_OK, &[]);
    assert_ne!(d.action, AERONAV_ACTION_NONE);
    let mut json: *const c_char = null();
    expect_status(
        unsafe { aeronav_episode_record_json(ep, &mut json) },
        AERONAV_OK,
        &[],
    );
    let record: serde_json::Value = serde_json::from_str(&opt_str(json).unwrap()).unwrap();
    assert_eq!(record["instruction"].as_str().unwrap().len(), long.len());
    aeronav_episode_free(ep);
    aeronav_navigator_free(nav);
}

#[test]
fn step_rejects_each_bad_argument_and_leaves_the_episode_usable() {
    let nav = tiny_navigator();
    let p = pose(0.0, 0.0, 50.0, 0.0);
    let ep = begin(nav, "fly north", p);
    let img = TestImage::new(48, 32, 5, 2);
    let good = img.view();
    let mut d = empty_decision();
    let unchanged = |d: &aeronav_decision| {
        assert_eq!(
            d.action, AERONAV_ACTION_NONE,
            "*out is unchanged on failure"
        );
        assert_eq!(d.step, usize::MAX);
    };
    unsafe {
        let s = aeronav_episode_step(null_mut(), &good, &p, &mut d);
        expect_status(
            s,
            AERONAV_ERR_INVALID_ARGUMENT,
            &["aeronav_episode_step", "episode", "NULL"],
        );
        let s = aeronav_episode_step(ep, null(), &p, &mut d);
        expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, &["view", "NULL"]);
        let s = aeronav_episode_step(ep, &good, null(), &mut d);
        expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, &["pose", "NULL"]);
        let s = aeronav_episode_step(ep, &good, &p, null_mut());
        expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, &["out", "NULL"]);
        unchanged(&d);

        let mut v = good;
        v.data = null();
        let s = aeronav_episode_step(ep, &v, &p, &mut d);
        expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, &["view->data", "NULL"]);

        let mut v = good;
        v.stride = 3 * 48 - 1;
        let s = aeronav_episode_step(ep, &v, &p, &mut d);
        expect_status(
            s,
            AERONAV_ERR_INVALID_INPUT,
            &["stride of at least 144", "found stride 143"],
        );

        // The buffer ends 6 bytes (two pixels) before the last row's last pixel.
        let need = (48 * 3 + 5) * 31 + 48 * 3;
        let mut v = good;
        v.size = need - 6;
        let s = aeronav_episode_step(ep, &v, &p, &mut d);
        expect_status(
            s,
            AERONAV_ERR_INVALID_INPUT,
            &[
                &format!("at least {need} bytes"),
                &format!("found {} bytes", need - 6),
            ],
        );
        let mut v = good;
        v.width = 0;
        let s = aeronav_episode_step(ep, &v, &p, &mut d);
        expect_status(s, AERONAV_ERR_INVALID_INPUT, &["non-empty image"]);

        let mut v = good;
        v.width = usize::MAX / 2;
        v.stride = usize::MAX / 2;
        let s = aeronav_episode_step(ep, &v, &p, &mut d);
        expect_status(s, AERONAV_ERR_INVALID_INPUT, &["view"]);

        for bad in [f64::NAN, f64::INFINITY] {
            let mut q = p;
            q.z = bad;
            let s = aeronav_episode_step(ep, &good, &q, &mut d);
            expect_status(s, AERONAV_ERR_INVALID_INPUT, &["pose.z", "finite"]);
        }

        let mut small = empty_decision();
        small.struct_size = 0;
        let s = aeronav_episode_step(ep, &good, &p, &mut small);
        expect_status(
            s,
            AERONAV_ERR_INVALID_ARGUMENT,
            &["out->struct_size", "found 0"],
        );

        // Misaligned: one byte into a buffer of decisions.
        let mut buf = vec![empty_decision(); 2];
        let misaligned = (buf.as_mut_ptr() as *mut u8).add(1) as *mut aeronav_decision;
        let s = aeronav_episode_step(ep, &good, &p, misaligned);
        expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, &["out", "aligned"]);
        unchanged(&d);

        // None of the refusals touched the episode: its first real step is step 0. The buffer
        // is exactly long enough (the last row needs no padding).
        let mut v = good;
        v.size = need;
        let s = aeronav_episode_step(ep, &v, &p, &mut d);
        expect_status(s, AERONAV_OK, &[]);
        assert_eq!(d.step, 0);
        assert_eq!(
            d.struct_size as usize,
            std::mem::size_of::<aeronav_decision>()
        );
    }
    aeronav_episode_free(ep);
    aeronav_navigator_free(nav);
}

fn record_steps(ep: *mut aeronav_episode) -> Vec<serde_json::Value> {
    let mut json: *const c_char = null();
    expect_status(
        unsafe { aeronav_episode_record_json(ep, &mut json) },
        AERONAV_OK,
        &[],
    );
    let record: serde_json::Value = serde_json::from_str(&opt_str(json).unwrap()).unwrap();
    record["steps"].as_array().unwrap().clone()
}

#[test]
fn a_failed_step_mid_episode_keeps_the_record_of_the_steps_before_it() {
    let tmp = tempfile::tempdir().unwrap();
    let nav = open_navigator(&long_tiny(&tmp, 10), |_| {});
    let mut p = pose(0.0, 0.0, 50.0, 0.0);
    let ep = begin(nav, "fly north", p);
    let img = TestImage::new(40, 40, 0, 4);
    let mut d = empty_decision();
    for k in 0..3 {
        let s = unsafe { aeronav_episode_step(ep, &img.view(), &p, &mut d) };
        expect_status(s, AERONAV_OK, &[]);
        assert_eq!((d.action, d.step), (AERONAV_ACTION_MOVE, k));
        p = d.target;
    }
    let before = record_steps(ep);
    assert_eq!(before.len(), 3);
    unsafe {
        let mut nan = p;
        nan.yaw_deg = f64::NAN;
        let s = aeronav_episode_step(ep, &img.view(), &nan, &mut d);
        expect_status(s, AERONAV_ERR_INVALID_INPUT, &["pose.yaw_deg", "finite"]);
        let mut short = img.view();
        short.size -= 1;
        let s = aeronav_episode_step(ep, &short, &p, &mut d);
        expect_status(s, AERONAV_ERR_INVALID_INPUT, &["view", "bytes"]);
        // A grey (1 byte per pixel) buffer passed as RGB8 is too short for its geometry.
        let grey = vec![128u8; 40 * 40];
        let mut wrong_format = img.view();
        wrong_format.data = grey.as_ptr();
        wrong_format.size = grey.len();
        let s = aeronav_episode_step(ep, &wrong_format, &p, &mut d);
        expect_status(
            s,
            AERONAV_ERR_INVALID_INPUT,
            &["at least 4800 bytes for 40×40 RGB8", "found 1600 bytes"],
        );
    }
    assert_eq!(
        record_steps(ep),
        before,
        "the failed calls neither lost nor added steps"
    );
    let s = unsafe { aeronav_episode_step(ep, &img.view(), &p, &mut d) };
    expect_status(s, AERONAV_OK, &[]);
    assert_eq!(d.step, 3, "the episode goes on where it was");
    let after = record_steps(ep);
    assert_eq!(after.len(), 4);
    assert_eq!(after[..3], before[..]);
    aeronav_episode_free(ep);
    aeronav_navigator_free(nav);
}

#[test]
fn a_poisoned_episode_still_gives_its_record_and_refuses_everything_else() {
    let tmp = tempfile::tempdir().unwrap();
    let nav = open_navigator(&long_tiny(&tmp, 10), |_| {});
    let mut p = pose(0.0, 0.0, 50.0, 0.0);
    let ep = begin(nav, "fly north", p);
    let img = TestImage::new(40, 40, 0, 6);
    let mut d = empty_decision();
    for _ in 0..2 {
        let s = unsafe { aeronav_episode_step(ep, &img.view(), &p, &mut d) };
        expect_status(s, AERONAV_OK, &[]);
        p = d.target;
    }
    let before = record_steps(ep);
    assert_eq!(before.len(), 2);
    // What an internal error (a panic caught at the boundary, AERONAV_ERR_PANIC) leaves behind.
    assert!(aeronav::testing::poison_episode(ep));
    let s = unsafe { aeronav_episode_step(ep, &img.view(), &p, &mut d) };
    expect_status(s, AERONAV_ERR_STATE, &["poisoned"]);
    let text = cstring("north");
    let s = unsafe { aeronav_episode_answer(ep, text.as_ptr()) };
    expect_status(s, AERONAV_ERR_STATE, &["poisoned"]);
    assert_eq!(
        record_steps(ep),
        before,
        "the record of a poisoned episode is still readable"
    );
    aeronav_episode_free(ep);
    assert_eq!(last_error(), "", "a poisoned episode can be freed");
    aeronav_navigator_free(nav);
}

#[test]
fn decisions_carry_the_pipeline_estimates_and_timings() {
    let tmp = tempfile::tempdir().unwrap();
    let nav = open_navigator(&long_tiny(&tmp, 3), |_| {});
    let mut p = pose(10.0, -5.0, 60.0, 45.0);
    let ep = begin(nav, "fly to the red roof", p);
    let mut actions = Vec::new();
    for i in 0..4 {
        let img = TestImage::new(64, 64, 3, i);
        let mut d = empty_decision();
        let s = unsafe { aeronav_episode_step(ep, &img.view(), &p, &mut d) };
        expect_status(s, AERONAV_OK, &[]);
        assert_eq!(d.step, i as usize);
        assert!(
            (0.0..=1.0).contains(&d.progress),
            "AerialVLA has a progress estimate: {}",
            d.progress
        );
        assert!((0.0..=1.0).contains(&d.stop_probability));
        assert!(d.token.is_null() && d.question.is_null());
        assert!(d.ran_model);
        let stages: Vec<(String, f64)> = (0..d.n_timings)
            .map(|k| unsafe {
                let t = *d.timings.add(k);
                (opt_str(t.stage).unwrap(), t.milliseconds)
            })
            .collect();
        assert!(
            stages.iter().any(|(s, _)| s == "vision") && stages.iter().any(|(s, _)| s == "policy"),
            "{stages:?}"
        );
        let staged: f64 = stages.iter().map(|(_, ms)| ms).sum();
        assert!(
            staged <= d.total_ms + 1e-9,
            "stages {staged} ms within the total {} ms",
            d.total_ms
        );
        actions.push(d.action);
        if d.action == AERONAV_ACTION_MOVE {
            assert!(d.stop_reason.is_null());
            p = d.target;
            assert!(p.x.is_finite() && p.y.is_finite() && p.z.is_finite() && p.yaw_deg.is_finite());
        } else {
            assert_eq!(d.action, AERONAV_ACTION_STOP);
            assert_eq!(opt_str(d.stop_reason).as_deref(), Some("maximum steps"));
            assert!(d.target.x.is_nan() && d.target.yaw_deg.is_nan());
        }
    }
    assert_eq!(
        actions,
        [
            AERONAV_ACTION_MOVE,
            AERONAV_ACTION_MOVE,
            AERONAV_ACTION_MOVE,
            AERONAV_ACTION_STOP
        ]
    );

    // After STOP: a state error, and the record is unchanged by it.
    let img = TestImage::new(64, 64, 3, 9);
    let mut d = empty_decision();
    let s = unsafe { aeronav_episode_step(ep, &img.view(), &p, &mut d) };
    expect_status(s, AERONAV_ERR_STATE, &["after STOP"]);
    let mut json: *const c_char = null();
    expect_status(
        unsafe { aeronav_episode_record_json(ep, &mut json) },
        AERONAV_OK,
        &[],
    );
    let record: serde_json::Value = serde_json::from_str(&opt_str(json).unwrap()).unwrap();
    assert_eq!(record["steps"].as_array().unwrap().len(), 4);
    assert_eq!(record["pipeline"], "aerialvla");
    assert_eq!(record["start"]["x"], 10.0);
    aeronav_episode_free(ep);
    aeronav_navigator_free(nav);
}

#[test]
fn the_abi_decides_exactly_as_the_navigator_does() {
    use aeronav_core::image::ImageView;
    use aeronav_core::navigator::{Action, Navigator, NavigatorOptions, Observation, Pose};

    let tmp = tempfile::tempdir().unwrap();
    let dir = long_tiny(&tmp, 5);
    let mut options = NavigatorOptions::default();
    options.load.intra_threads = Some(1);
    let direct = Arc::new(Navigator::open(&dir, options).unwrap());
    let nav = open_navigator(&dir, |_| {});
    let start = Pose::new(3.0, 4.0, 70.0, 300.0);
    let mut episode = direct.begin("circle the tower", start).unwrap();
    let ep = begin(nav, "circle the tower", start.into());
    let (mut p_direct, mut p_abi) = (start, aeronav_pose::from(start));
    for i in 0..6 {
        let img = TestImage::new(40, 40, 2, i);
        let view = ImageView::new(img.width, img.height, img.stride, &img.pixels).unwrap();
        let want = episode
            .step(&Observation {
                view,
                pose: p_direct,
                landmark_map: None,
            })
            .unwrap();
        let mut got = empty_decision();
        let s = unsafe { aeronav_episode_step(ep, &img.view(), &p_abi, &mut got) };
        expect_status(s, AERONAV_OK, &[]);
        assert_eq!(got.step, want.step);
        assert_eq!(got.progress, want.progress.unwrap());
        assert_eq!(got.stop_probability, want.stop_probability.unwrap());
        match want.action {
            Action::Move { target } => {
                assert_eq!(got.action, AERONAV_ACTION_MOVE);
                assert_eq!(got.target, aeronav_pose::from(target));
                p_direct = target;
                p_abi = got.target;
            }
            Action::Stop { reason } => {
                assert_eq!(got.action, AERONAV_ACTION_STOP);
                assert_eq!(opt_str(got.stop_reason).unwrap(), reason);
            }
            Action::Ask { .. } => panic!("the tiny bundle has no decoder to ask with"),
        }
    }
    assert!(episode.is_finished());
    aeronav_episode_free(ep);
    aeronav_navigator_free(nav);
}

#[test]
fn answer_needs_a_pending_question_and_utf8() {
    let nav = tiny_navigator();
    let ep = begin(nav, "fly north", pose(0.0, 0.0, 50.0, 0.0));
    let text = cstring("turn left");
    unsafe {
        let s = aeronav_episode_answer(null_mut(), text.as_ptr());
        expect_status(
            s,
            AERONAV_ERR_INVALID_ARGUMENT,
            &["aeronav_episode_answer", "episode", "NULL"],
        );
        let s = aeronav_episode_answer(ep, null());
        expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, &["answer_utf8", "NULL"]);
        let bad = b"go \xff\xfe\0";
        let s = aeronav_episode_answer(ep, bad.as_ptr() as *const c_char);
        expect_status(
            s,
            AERONAV_ERR_INVALID_INPUT,
            &["answer_utf8", "UTF-8", "byte 3"],
        );
        let s = aeronav_episode_answer(ep, text.as_ptr());
        expect_status(s, AERONAV_ERR_STATE, &["no question pending"]);
        // Still none after a step that moved or stopped (the tiny bundle cannot ask).
        let img = TestImage::new(32, 32, 0, 0);
        let mut d = empty_decision();
        expect_status(
            aeronav_episode_step(ep, &img.view(), &pose(0.0, 0.0, 50.0, 0.0), &mut d),
            AERONAV_OK,
            &[],
        );
        assert_ne!(d.action, AERONAV_ACTION_ASK);
        let s = aeronav_episode_answer(ep, text.as_ptr());
        expect_status(s, AERONAV_ERR_STATE, &["no question pending"]);
    }
    aeronav_episode_free(ep);
    aeronav_navigator_free(nav);
}

#[test]
fn citynav_needs_its_landmark_map_and_has_no_progress_estimate() {
    let nav = open_navigator(&bundle("tiny"), |p| p.pipeline = AERONAV_PIPELINE_CITYNAV);
    let p = pose(0.0, 0.0, 40.0, 90.0);
    let ep = begin(nav, "go to the fountain", p);
    let view = TestImage::new(56, 56, 1, 4);
    let map = TestImage::new(60, 60, 0, 5);
    let mut d = empty_decision();
    unsafe {
        let s = aeronav_episode_step(ep, &view.view(), &p, &mut d);
        expect_status(s, AERONAV_ERR_INVALID_INPUT, &["landmark_map"]);
        let s = aeronav_episode_step_citynav(ep, &view.view(), null(), &p, &mut d);
        expect_status(
            s,
            AERONAV_ERR_INVALID_ARGUMENT,
            &["aeronav_episode_step_citynav", "landmark_map", "NULL"],
        );
        let mut bad = map.view();
        bad.height = 61;
        let s = aeronav_episode_step_citynav(ep, &view.view(), &bad, &p, &mut d);
        expect_status(s, AERONAV_ERR_INVALID_INPUT, &["landmark_map"]);
        let s = aeronav_episode_step_citynav(ep, &view.view(), &map.view(), &p, &mut d);
        expect_status(s, AERONAV_OK, &[]);
    }
    assert!(d.progress.is_nan() && d.stop_probability.is_nan());
    assert!(d.ran_model);
    let token = opt_str(d.token).expect("a model step names its action token");
    assert!(token.starts_with('[') && token.ends_with(']'), "{token}");
    if d.action == AERONAV_ACTION_MOVE {
        // CityNav actions: a turn changes only the yaw, a move only the position.
        let turned = d.target.yaw_deg != p.yaw_deg;
        let moved = (d.target.x, d.target.y, d.target.z) != (p.x, p.y, p.z);
        assert!(turned ^ moved, "{token}: {:?}", d.target);
    }
    aeronav_episode_free(ep);
    aeronav_navigator_free(nav);
}

#[test]
fn free_of_null_is_a_no_op_and_freed_handles_are_refused() {
    aeronav_navigator_free(null_mut());
    assert_eq!(last_error(), "");
    aeronav_episode_free(null_mut());
    assert_eq!(last_error(), "");

    let nav = tiny_navigator();
    let ep = begin(nav, "fly north", pose(0.0, 0.0, 50.0, 0.0));
    aeronav_episode_free(ep);
    assert_eq!(last_error(), "");
    aeronav_episode_free(ep);
    assert!(last_error().contains("already freed"), "{}", last_error());

    let img = TestImage::new(32, 32, 0, 0);
    let mut d = empty_decision();
    let s = unsafe { aeronav_episode_step(ep, &img.view(), &pose(0.0, 0.0, 50.0, 0.0), &mut d) };
    expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, &["live aeronav_episode"]);
    let text = cstring("left");
    let s = unsafe { aeronav_episode_answer(ep, text.as_ptr()) };
    expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, &["live aeronav_episode"]);

    // A pointer that was never a handle, and a navigator passed where an episode goes.
    let mut local = 0u64;
    let s = unsafe {
        aeronav_episode_step(
            (&mut local as *mut u64).cast(),
            &img.view(),
            &pose(0.0, 0.0, 50.0, 0.0),
            &mut d,
        )
    };
    expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, &["live aeronav_episode"]);
    let s = unsafe {
        aeronav_episode_step(nav.cast(), &img.view(), &pose(0.0, 0.0, 50.0, 0.0), &mut d)
    };
    expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, &["live aeronav_episode"]);

    aeronav_navigator_free(nav);
    assert_eq!(last_error(), "");
    aeronav_navigator_free(nav);
    assert!(last_error().contains("already freed"), "{}", last_error());
    let start = pose(0.0, 0.0, 50.0, 0.0);
    let mut ep2 = null_mut();
    let s = unsafe { aeronav_episode_begin(nav, text.as_ptr(), &start, &mut ep2) };
    expect_status(s, AERONAV_ERR_INVALID_ARGUMENT, &["live aeronav_navigator"]);
}

#[test]
fn episodes_outlive_their_navigator_handle() {
    let nav = tiny_navigator();
    let p = pose(0.0, 0.0, 50.0, 0.0);
    let ep = begin(nav, "fly north", p);
    aeronav_navigator_free(nav);
    let img = TestImage::new(32, 32, 0, 0);
    let mut d = empty_decision();
    let s = unsafe { aeronav_episode_step(ep, &img.view(), &p, &mut d) };
    expect_status(s, AERONAV_OK, &[]);
    aeronav_episode_free(ep);
}

#[test]
fn a_call_on_an_episode_in_use_is_busy_and_changes_nothing() {
    let nav = tiny_navigator();
    let p = pose(0.0, 0.0, 50.0, 0.0);
    let ep = begin(nav, "fly north", p);
    let key = ep as usize;
    let other_thread = move || {
        let ep = key as *mut aeronav_episode;
        let img = TestImage::new(32, 32, 0, 0);
        let mut d = empty_decision();
        let step =
            unsafe { aeronav_episode_step(ep, &img.view(), &pose(0.0, 0.0, 50.0, 0.0), &mut d) };
        let step_message = last_error();
        let text = cstring("left");
        let answer = unsafe { aeronav_episode_answer(ep, text.as_ptr()) };
        aeronav_episode_free(ep);
        let free_message = last_error();
        (step, step_message, answer, d.action, free_message)
    };
    let (step, message, answer, action, free_message) =
        aeronav::testing::while_episode_is_busy(ep, || {
            std::thread::spawn(other_thread).join().unwrap()
        })
        .expect("the episode is live and idle");
    assert_eq!(step, AERONAV_ERR_BUSY);
    assert!(message.contains("another thread"), "{message}");
    assert_eq!(answer, AERONAV_ERR_BUSY);
    assert_eq!(action, AERONAV_ACTION_NONE);
    assert!(free_message.contains("nothing freed"), "{free_message}");
    // The episode was neither stepped nor freed: its first step is step 0.
    let img = TestImage::new(32, 32, 0, 0);
    let mut d = empty_decision();
    let s = unsafe { aeronav_episode_step(ep, &img.view(), &p, &mut d) };
    expect_status(s, AERONAV_OK, &[]);
    assert_eq!(d.step, 0);
    aeronav_episode_free(ep);
    aeronav_navigator_free(nav);
}

#[test]
fn two_threads_stepping_one_episode_never_race() {
    // Two threads step the same episode as fast as they can until one of them is told BUSY.
    // Every call must be OK, BUSY or (once the episode stopped) STATE, and the record must hold
    // exactly the decisions that were reported OK.
    let tmp = tempfile::tempdir().unwrap();
    let nav = open_navigator(&long_tiny(&tmp, 1_000_000), |_| {});
    let ep = begin(nav, "fly north", pose(0.0, 0.0, 50.0, 0.0));
    let key = ep as usize;
    let busy_seen = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let worker = |busy_seen: Arc<std::sync::atomic::AtomicBool>| {
        move || {
            let ep = key as *mut aeronav_episode;
            let img = TestImage::new(32, 32, 0, 0);
            let (mut ok, mut busy) = (0usize, 0usize);
            for _ in 0..20_000 {
                if busy_seen.load(std::sync::atomic::Ordering::Relaxed) {
                    break;
                }
                let mut d = empty_decision();
                let s = unsafe {
                    aeronav_episode_step(ep, &img.view(), &pose(0.0, 0.0, 50.0, 0.0), &mut d)
                };
                match s {
                    AERONAV_OK => ok += 1,
                    AERONAV_ERR_BUSY => {
                        busy += 1;
                        busy_seen.store(true, std::sync::atomic::Ordering::Relaxed);
                    }
                    other => panic!("{other:?}: {}", last_error()),
                }
            }
            (ok, busy)
        }
    };
    let a = std::thread::spawn(worker(busy_seen.clone()));
    let b = std::thread::spawn(worker(busy_seen.clone()));
    let (a, b) = (a.join().unwrap(), b.join().unwrap());
    assert!(
        a.1 + b.1 > 0,
        "two threads stepping one episode: one is told AERONAV_ERR_BUSY"
    );
    let mut json: *const c_char = null();
    expect_status(
        unsafe { aeronav_episode_record_json(ep, &mut json) },
        AERONAV_OK,
        &[],
    );
    let record: serde_json::Value = serde_json::from_str(&opt_str(json).unwrap()).unwrap();
    assert_eq!(record["steps"].as_array().unwrap().len(), a.0 + b.0);
    aeronav_episode_free(ep);
    aeronav_navigator_free(nav);
}

#[test]
fn last_error_is_per_thread() {
    let s = unsafe { aeronav_navigator_new(null(), null(), null_mut()) };
    assert_eq!(s, AERONAV_ERR_INVALID_ARGUMENT);
    let here = last_error();
    assert!(!here.is_empty());
    let there = std::thread::spawn(last_error).join().unwrap();
    assert_eq!(there, "", "another thread has its own last error");
    assert_eq!(last_error(), here);
}

#[test]
fn status_names_match_the_header() {
    for (s, name) in [
        (AERONAV_OK, "AERONAV_OK"),
        (AERONAV_ERR_INVALID_ARGUMENT, "AERONAV_ERR_INVALID_ARGUMENT"),
        (AERONAV_ERR_PANIC, "AERONAV_ERR_PANIC"),
    ] {
        let got = unsafe { CStr::from_ptr(aeronav_status_name(s as i32)) };
        assert_eq!(got.to_str().unwrap(), name);
    }
}
