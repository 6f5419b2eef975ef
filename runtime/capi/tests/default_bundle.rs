//! The C ABI on the default bundle (real weights): the whole question protocol — ASK with a
//! generated question, one answer, the same step deciding again, an unanswered ASK — and the
//! dialogue it leaves in the record.

mod common;

use std::ffi::c_char;
use std::ptr::null;

use aeronav::*;
use common::*;

fn step(ep: *mut aeronav_episode, img: &TestImage, p: aeronav_pose) -> aeronav_decision {
    let mut d = empty_decision();
    let s = unsafe { aeronav_episode_step(ep, &img.view(), &p, &mut d) };
    expect_status(s, AERONAV_OK, &[]);
    d
}

fn answer(ep: *mut aeronav_episode, text: &str) -> aeronav_status {
    let text = cstring(text);
    unsafe { aeronav_episode_answer(ep, text.as_ptr()) }
}

#[test]
fn questions_are_asked_answered_once_and_redecided() {
    let tmp = tempfile::tempdir().unwrap();
    // The untrained ask head is made to ask at every step and the stop head never to stop early.
    let asking = derived_bundle(&bundle("default"), &tmp.path().join("default"), |m| {
        never_stop_early(m, 2);
        pnaq_config(m).insert("ask_threshold".into(), 0.0.into());
    });
    let variants = cstring("decoder=q4");
    let nav = open_navigator(&asking, |p| p.variants = variants.as_ptr());
    let mut p = pose(0.0, 0.0, 80.0, 0.0);
    let ep = begin(nav, "Fly to the stadium north of the river.", p);
    let img = TestImage::new(224, 224, 16, 3);

    // Step 0 asks; the question is the decoder's text, owned by the episode.
    let d = step(ep, &img, p);
    assert_eq!(d.action, AERONAV_ACTION_ASK);
    assert_eq!(d.step, 0);
    let question = opt_str(d.question).expect("ASK carries its question");
    assert!(!question.trim().is_empty());
    assert!(d.target.x.is_nan() && d.stop_reason.is_null());
    assert!((0.0..=1.0).contains(&d.progress));
    let stages: Vec<String> = (0..d.n_timings)
        .map(|k| opt_str(unsafe { (*d.timings.add(k)).stage }).unwrap())
        .collect();
    assert!(stages.contains(&"decoder".to_string()), "{stages:?}");

    expect_status(answer(ep, "Head north for 100 metres."), AERONAV_OK, &[]);
    expect_status(
        answer(ep, "again"),
        AERONAV_ERR_STATE,
        &["no question pending"],
    );

    // The same step decides again, and cannot ask twice.
    let d = step(ep, &img, p);
    assert_eq!(d.step, 0);
    assert_eq!(d.action, AERONAV_ACTION_MOVE);
    p = d.target;

    // Step 1 asks again; not answering is allowed, and then there is nothing to answer.
    let d = step(ep, &img, p);
    assert_eq!((d.action, d.step), (AERONAV_ACTION_ASK, 1));
    let d = step(ep, &img, p);
    assert_eq!((d.action, d.step), (AERONAV_ACTION_MOVE, 1));
    expect_status(
        answer(ep, "late"),
        AERONAV_ERR_STATE,
        &["no question pending"],
    );
    p = d.target;

    // The question budget (3) is not spent, so step 2 asks too; max_steps = 2 stops it first.
    let d = step(ep, &img, p);
    assert_eq!(d.action, AERONAV_ACTION_STOP);
    assert_eq!(opt_str(d.stop_reason).as_deref(), Some("maximum steps"));

    let mut json: *const c_char = null();
    expect_status(
        unsafe { aeronav_episode_record_json(ep, &mut json) },
        AERONAV_OK,
        &[],
    );
    let record: serde_json::Value = serde_json::from_str(&opt_str(json).unwrap()).unwrap();
    let turns = record["dialogue"]["turns"].as_array().unwrap();
    assert_eq!(
        turns.len(),
        1,
        "only the answered question joins the dialogue: {turns:?}"
    );
    assert_eq!(turns[0]["question"], question.as_str());
    assert_eq!(turns[0]["answer"], "Head north for 100 metres.");
    assert_eq!(turns[0]["step"], 0);
    assert_eq!(record["steps"].as_array().unwrap().len(), 5);
    aeronav_episode_free(ep);
    aeronav_navigator_free(nav);
}

#[test]
fn an_answer_that_is_not_utf8_is_refused_and_a_one_megabyte_answer_is_accepted() {
    let tmp = tempfile::tempdir().unwrap();
    let asking = derived_bundle(&bundle("default"), &tmp.path().join("default"), |m| {
        never_stop_early(m, 1);
        pnaq_config(m).insert("ask_threshold".into(), 0.0.into());
    });
    let variants = cstring("decoder=q4");
    let nav = open_navigator(&asking, |p| p.variants = variants.as_ptr());
    let p = pose(0.0, 0.0, 80.0, 0.0);
    let ep = begin(nav, "Fly to the stadium north of the river.", p);
    let img = TestImage::new(224, 224, 0, 5);
    let d = step(ep, &img, p);
    assert_eq!(d.action, AERONAV_ACTION_ASK);

    let latin1 = b"nach Norden, dann \xfcber den Fluss\0";
    let s = unsafe { aeronav_episode_answer(ep, latin1.as_ptr() as *const c_char) };
    expect_status(
        s,
        AERONAV_ERR_INVALID_INPUT,
        &["answer_utf8", "UTF-8", "byte 18"],
    );
    // The refused answer left the question pending: a good answer is still accepted, and a 1 MB
    // one (far beyond the text encoder's context) is one.
    let long = "Keep north past the river, then look for the oval stadium roof. ".repeat(16_000);
    assert!(long.len() > 1_000_000);
    expect_status(answer(ep, &long), AERONAV_OK, &[]);
    let d = step(ep, &img, p);
    assert_eq!((d.action, d.step), (AERONAV_ACTION_MOVE, 0));
    let d = step(ep, &img, d.target);
    assert_eq!(d.action, AERONAV_ACTION_STOP);

    let mut json: *const c_char = null();
    expect_status(
        unsafe { aeronav_episode_record_json(ep, &mut json) },
        AERONAV_OK,
        &[],
    );
    let record: serde_json::Value = serde_json::from_str(&opt_str(json).unwrap()).unwrap();
    let turns = record["dialogue"]["turns"].as_array().unwrap();
    assert_eq!(turns.len(), 1);
    assert_eq!(turns[0]["answer"].as_str().unwrap().len(), long.len());
    assert_eq!(record["steps"].as_array().unwrap().len(), 3);
    aeronav_episode_free(ep);
    aeronav_navigator_free(nav);
}
