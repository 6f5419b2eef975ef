//! Reliability through the real pipeline (ONNX Runtime sessions, plugins loaded through the C plugin
//! ABI, the tiny bundle): navigators on several threads decide exactly as sequential runs; a
//! decision plugin that returns NaN, a wrong shape or panics is an error naming the plugin and the
//! tensor, the episode keeps its record and the process goes on; corrupt and truncated graph files
//! are refused at open; a dialogue longer than the text encoder's context keeps the instruction and
//! the newest turns. The rows of tests/BAD_INPUTS.md point here.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use aeronav_core::encoders::TextEncoder;
use aeronav_core::image::ImageView;
use aeronav_core::navigator::{
    Action, Decision, Navigator, NavigatorOptions, Observation, PipelineKind, Pose, QuestionSource,
    Timings,
};
use aeronav_tests::{open_navigator as open, tiny_bundle, tiny_copy, view_at};
use serde_json::{json, Value};

fn observation<'a>(pose: Pose, view: &'a [u8], map: &'a [u8]) -> Observation<'a> {
    Observation {
        view: ImageView::packed(48, 48, view).unwrap(),
        pose,
        landmark_map: Some(ImageView::packed(40, 40, map).unwrap()),
    }
}

/// Flies one episode of at most `limit` decisions, each MOVE executed; the decisions without their
/// timings (the only part that may differ between runs).
fn fly(nav: &Arc<Navigator>, script: &Script, limit: usize) -> Vec<Decision> {
    let mut decisions =
        aeronav_tests::fly_from(nav, &script.instruction, script.start, limit, 48, 40);
    for d in &mut decisions {
        d.timings = Timings::default();
    }
    decisions
}

#[derive(Clone)]
struct Script {
    instruction: String,
    start: Pose,
}

fn scripts() -> Vec<Script> {
    [
        ("fly to the red roof past the pond", 500.0, 500.0, 50.0, 0.0),
        ("land next to the tall tower", 620.0, 410.0, 60.0, 90.0),
        ("follow the river to the bridge", 380.0, 700.0, 45.0, 200.0),
        ("circle the stadium, then stop", 900.0, 150.0, 80.0, 315.0),
    ]
    .into_iter()
    .map(|(i, x, y, z, yaw)| Script {
        instruction: i.to_string(),
        start: Pose::new(x, y, z, yaw),
    })
    .collect()
}

fn overrides(pipeline: PipelineKind) -> BTreeMap<String, Value> {
    match pipeline {
        PipelineKind::AerialVla => BTreeMap::from([(
            "decision".into(),
            json!({"stop_threshold": 1.0, "max_steps": 8}),
        )]),
        PipelineKind::CityNav => BTreeMap::new(),
    }
}

const THREADS: usize = 4;

fn limit(pipeline: PipelineKind) -> usize {
    match pipeline {
        PipelineKind::AerialVla => 12,
        PipelineKind::CityNav => 30,
    }
}

/// N navigators (each its own sessions and plugin libraries' instances, one process-wide ONNX
/// Runtime environment) on N threads, and N threads sharing one navigator, against the same
/// scripts run one after the other: every decision (action, step, estimates, token, whether the
/// model ran) is identical.
fn concurrent_runs_match_sequential(pipeline: PipelineKind) {
    let bundle = tiny_bundle();
    let scripts = scripts();
    let reference = open(&bundle, pipeline, overrides(pipeline));
    let sequential: Vec<Vec<Decision>> = scripts
        .iter()
        .map(|s| fly(&reference, s, limit(pipeline)))
        .collect();
    for (s, d) in scripts.iter().zip(&sequential) {
        assert!(d.len() >= 2, "{}: {d:?}", s.instruction);
    }
    // Different scripts decide differently, so a mix-up between threads could not go unseen.
    assert_ne!(sequential[0], sequential[1]);
    assert_ne!(sequential[2], sequential[3]);

    // One navigator per thread, each opened on its thread.
    let own: Vec<_> = scripts
        .iter()
        .cloned()
        .map(|script| {
            let bundle = bundle.clone();
            std::thread::spawn(move || {
                let nav = open(&bundle, pipeline, overrides(pipeline));
                // Twice: the second episode of a navigator starts from fresh plugin instances too.
                let first = fly(&nav, &script, limit(pipeline));
                let second = fly(&nav, &script, limit(pipeline));
                (first, second)
            })
        })
        .collect();
    // One navigator shared by all threads (shared sessions, episodes of their own).
    let shared: Vec<_> = scripts
        .iter()
        .cloned()
        .map(|script| {
            let nav = Arc::clone(&reference);
            std::thread::spawn(move || fly(&nav, &script, limit(pipeline)))
        })
        .collect();
    assert_eq!(own.len(), THREADS);
    for (k, (h, expected)) in own.into_iter().zip(&sequential).enumerate() {
        let (first, second) = h.join().unwrap();
        assert_eq!(&first, expected, "{pipeline}, own navigator, thread {k}");
        assert_eq!(
            &second, expected,
            "{pipeline}, own navigator, thread {k}, again"
        );
    }
    for (k, (h, expected)) in shared.into_iter().zip(&sequential).enumerate() {
        assert_eq!(
            &h.join().unwrap(),
            expected,
            "{pipeline}, shared navigator, thread {k}"
        );
    }
}

#[test]
fn four_aerialvla_navigators_on_four_threads_decide_exactly_as_sequential_runs() {
    concurrent_runs_match_sequential(PipelineKind::AerialVla);
}

#[test]
fn four_citynav_navigators_on_four_threads_decide_exactly_as_sequential_runs() {
    concurrent_runs_match_sequential(PipelineKind::CityNav);
}

/// target/<profile>/examples/libfixture_faulty_decision.so, built by `cargo test -p aeronav-tests`.
fn faulty_decision_library() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let lib = exe
        .parent()
        .and_then(Path::parent)
        .unwrap()
        .join("examples/libfixture_faulty_decision.so");
    assert!(
        lib.is_file(),
        "{} is missing: run the tests with `cargo test -p aeronav-tests`, which builds it",
        lib.display()
    );
    lib
}

/// The tiny bundle with the faulty decision plugin (in the bundle directory) as its decision
/// plugin, faulting at step 2.
fn faulty_bundle(tmp: &Path, fault: &str) -> PathBuf {
    let dir = tiny_copy(tmp, |m| {
        m["plugins"]["decision"] = json!({
            "id": "test.faulty_decision",
            "config": {"fault": fault, "at": 2}
        });
    });
    std::fs::copy(
        faulty_decision_library(),
        dir.join("libfixture_faulty_decision.so"),
    )
    .unwrap();
    dir
}

/// Two good steps, then the fault at step 2; returns the episode and the error text.
fn run_into_fault(bundle: &Path) -> (aeronav_core::navigator::Episode, String, Vec<u8>) {
    let nav = open(bundle, PipelineKind::AerialVla, BTreeMap::new());
    let pose = Pose::new(500.0, 500.0, 50.0, 0.0);
    let mut ep = nav.begin("fly north", pose).unwrap();
    let view = view_at(&pose, 48);
    let obs = observation(pose, &view, &view[..40 * 40 * 3]);
    for k in 0..2 {
        let d = ep.step(&obs).unwrap();
        assert_eq!(d.step, k);
        assert!(
            matches!(d.action, Action::Move { target } if target.y == pose.y + 10.0),
            "{:?}",
            d.action
        );
    }
    let err = ep.step(&obs).unwrap_err().to_string();
    (ep, err, view)
}

#[test]
fn a_nan_from_a_plugin_is_an_error_naming_plugin_and_tensor_and_the_episode_goes_on() {
    let tmp = tempfile::tempdir().unwrap();
    let (mut ep, err, view) = run_into_fault(&faulty_bundle(tmp.path(), "nan_target"));
    assert!(
        err.contains("decision plugin `test.faulty_decision`"),
        "{err}"
    );
    assert!(
        err.contains(
            "malformed output `target`: element 1 of f64 [4] is NaN; plugin outputs must be finite"
        ),
        "{err}"
    );
    assert_eq!(
        ep.record().steps.len(),
        2,
        "the steps before the fault are kept"
    );
    // The fault was the plugin's answer for one call: the same step decides again.
    let pose = Pose::new(500.0, 500.0, 50.0, 0.0);
    let d = ep
        .step(&observation(pose, &view, &view[..40 * 40 * 3]))
        .unwrap();
    assert_eq!(d.step, 2, "the failed call did not advance the episode");
    assert_eq!(ep.record().steps.len(), 3);
}

#[test]
fn a_wrong_output_shape_from_a_plugin_is_an_error_naming_plugin_and_tensor() {
    let tmp = tempfile::tempdir().unwrap();
    let (ep, err, _) = run_into_fault(&faulty_bundle(tmp.path(), "short_target"));
    assert!(
        err.contains("decision plugin `test.faulty_decision`: output `target`"),
        "{err}"
    );
    assert!(err.contains("[3]") && err.contains('4'), "{err}");
    assert_eq!(ep.record().steps.len(), 2);
}

#[test]
fn a_panicking_plugin_is_an_error_the_episode_keeps_its_record_and_a_new_episode_works() {
    let tmp = tempfile::tempdir().unwrap();
    let bundle = faulty_bundle(tmp.path(), "panic");
    let (mut ep, err, view) = run_into_fault(&bundle);
    assert!(
        err.contains("decision plugin `test.faulty_decision`"),
        "{err}"
    );
    assert!(err.contains("AERONAV_PLUGIN_ERR_PANIC"), "{err}");
    assert!(err.contains("fixture panic at step 2"), "{err}");
    assert_eq!(ep.record().steps.len(), 2);
    // The SDK poisons the instance until reset: the episode refuses further steps, with a reason,
    // and keeps what it recorded.
    let pose = Pose::new(500.0, 500.0, 50.0, 0.0);
    let obs = observation(pose, &view, &view[..40 * 40 * 3]);
    let again = ep.step(&obs).unwrap_err().to_string();
    assert!(
        again.contains("decision plugin `test.faulty_decision`"),
        "{again}"
    );
    assert_eq!(ep.record().steps.len(), 2);
    // A new episode gets fresh plugin instances.
    let nav = open(&bundle, PipelineKind::AerialVla, BTreeMap::new());
    let mut fresh = nav.begin("fly north", pose).unwrap();
    assert!(fresh.step(&obs).is_ok());
}

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The tiny bundle with `policy.onnx` replaced by `bytes`, its pin updated so that the file reaches
/// ONNX Runtime.
fn bundle_with_policy(tmp: &Path, bytes: &[u8]) -> PathBuf {
    let sha = sha256_hex(bytes);
    let dir = tiny_copy(tmp, |m| m["graphs"]["policy"]["sha256"] = json!(sha));
    std::fs::write(dir.join("policy.onnx"), bytes).unwrap();
    dir
}

#[test]
fn corrupt_and_truncated_graph_files_are_refused_at_open_and_the_process_goes_on() {
    let original = std::fs::read(tiny_bundle().join("policy.onnx")).unwrap();
    let truncated = original[..original.len() / 2].to_vec();
    let mut corrupt = original.clone();
    for b in corrupt.iter_mut().take(64).skip(8) {
        *b = 0xff;
    }
    for (what, bytes) in [("truncated", truncated), ("corrupt", corrupt)] {
        let tmp = tempfile::tempdir().unwrap();
        let dir = bundle_with_policy(tmp.path(), &bytes);
        let options = NavigatorOptions {
            pipeline: Some(PipelineKind::AerialVla),
            ..NavigatorOptions::default()
        };
        let err = Navigator::open(&dir, options).unwrap_err().to_string();
        assert!(err.contains("policy"), "{what}: {err}");
        assert!(err.contains("policy.onnx"), "{what}: {err}");
    }
    // The same process opens the good bundle afterwards and decides.
    let nav = open(
        &tiny_bundle(),
        PipelineKind::AerialVla,
        overrides(PipelineKind::AerialVla),
    );
    assert!(!fly(&nav, &scripts()[0], 2).is_empty());
}

/// The answers of a dialogue: each turn is about 45 tokens of the tiny bundle's small-vocabulary
/// tokenizer, so that two of them fill its 128-token context.
fn long_answer(k: usize, variant: &str) -> String {
    format!("answer {k} {variant}: north past the towers, then the red roof")
}

/// Asks at every step (fixed questions), answers each with `answers`, and returns the decisions
/// that followed each answer (the same step deciding again) and the episode.
fn converse(
    nav: &Arc<Navigator>,
    instruction: &str,
    answers: &[String],
) -> (Vec<Decision>, aeronav_core::navigator::Episode) {
    // The host keeps the drone where it is: every step sees the same view, so that the decisions
    // differ only through the dialogue.
    let pose = Pose::new(500.0, 500.0, 50.0, 0.0);
    let view = view_at(&pose, 48);
    let obs = observation(pose, &view, &view[..40 * 40 * 3]);
    let mut ep = nav.begin(instruction, pose).unwrap();
    let mut after = Vec::new();
    for a in answers {
        let d = ep.step(&obs).unwrap();
        assert!(matches!(d.action, Action::Ask { .. }), "{:?}", d.action);
        ep.answer(a).unwrap();
        let mut d = ep.step(&obs).unwrap();
        assert!(matches!(d.action, Action::Move { .. }), "{:?}", d.action);
        d.timings = Timings::default();
        after.push(d);
    }
    (after, ep)
}

#[test]
fn a_dialogue_longer_than_the_text_context_keeps_the_instruction_and_the_newest_turns() {
    let options = NavigatorOptions {
        pipeline: Some(PipelineKind::AerialVla),
        questions: QuestionSource::Fixed(vec!["Which way now?".into()]),
        plugin_overrides: BTreeMap::from([(
            "decision".into(),
            json!({"ask_threshold": 0.0, "stop_threshold": 1.0, "question_budget": 100, "max_steps": 100}),
        )]),
        ..NavigatorOptions::default()
    };
    let nav = Arc::new(Navigator::open(tiny_bundle(), options).unwrap());
    let instruction = "Fly to the red-roofed building past the water towers.";
    let answers: Vec<String> = (0..8).map(|k| long_answer(k, "a")).collect();
    let (a, ep) = converse(&nav, instruction, &answers);

    // What the text encoder sees, by the rule of aeronav_core::dialogue.
    let encoder = TextEncoder::new(nav.bundle()).unwrap();
    let budget = encoder.max_length();
    let count = |s: &str| encoder.count_tokens(s).unwrap();
    let full = ep.dialogue().avdn_text();
    assert!(
        count(&full) > 2 * budget,
        "the dialogue overflows the context"
    );
    let (fitted, dropped) = ep.dialogue().fitted(budget, count);
    assert!(count(&fitted) <= budget, "{fitted}");
    assert!(
        fitted.starts_with(&format!("[INS] {instruction} [QUE] ")),
        "{fitted}"
    );
    assert!(dropped >= 5, "{dropped} turns dropped");
    assert!(
        fitted.ends_with(answers[7].as_str()),
        "the newest turn is kept"
    );
    assert!(!fitted.contains("answer 0 "), "the oldest turn is dropped");

    // Through the real pipeline: while the first answer fits, it changes the decision; once it has
    // been dropped, a different first answer gives exactly the same decision ...
    let mut other = answers.clone();
    other[0] = long_answer(0, "completely different words about a lake to the south");
    let (b, _) = converse(&nav, instruction, &other);
    assert_ne!(
        a[0], b[0],
        "the first answer reaches the model while it fits"
    );
    assert_eq!(a[7], b[7], "a dropped turn no longer matters");
    // ... while the instruction, kept whatever the length, still does.
    let (c, _) = converse(&nav, "Land on the helipad next to the river.", &answers);
    assert_ne!(
        a[7], c[7],
        "the instruction reaches the model at every step"
    );
    // And decisions kept coming at every step: 8 questions, 8 decisions after them, 16 records.
    assert_eq!(ep.record().steps.len(), 16);
    assert_eq!(ep.dialogue().turns.len(), 8);
}
