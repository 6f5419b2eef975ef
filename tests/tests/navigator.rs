//! The navigator's step loop through real ONNX Runtime sessions and real plugins loaded through the
//! C plugin ABI: the step protocol, input checks, both pipelines, determinism across threads.

use std::collections::BTreeMap;
use std::sync::Arc;

use aeronav_core::image::ImageView;
use aeronav_core::manifest::BASE_VARIANT;
use aeronav_core::navigator::{
    Action, Navigator, NavigatorOptions, Observation, PipelineKind, Pose,
};
use aeronav_tests::{default_bundle, open_navigator as open, tiny_bundle, tiny_copy, view_at};
use serde_json::json;

/// `aeronav_tests::fly` with a 48² view and a 40² landmark map.
fn fly(nav: &Arc<Navigator>, limit: usize) -> Vec<aeronav_core::navigator::Decision> {
    aeronav_tests::fly(nav, limit, 48, 40)
}

#[test]
fn aerialvla_decisions_carry_estimates_and_the_step_advances_on_move() {
    // A stop threshold of 1 keeps the random-weight heads from stopping at once.
    let nav = open(
        &tiny_bundle(),
        PipelineKind::AerialVla,
        BTreeMap::from([(
            "decision".into(),
            json!({"stop_threshold": 1.0, "max_steps": 6}),
        )]),
    );
    let decisions = fly(&nav, 20);
    assert_eq!(decisions.len(), 7, "6 moves, then STOP at max_steps");
    for (i, d) in decisions.iter().enumerate() {
        assert_eq!(d.step, i);
        let p = d.progress.unwrap();
        assert!((0.0..=1.0).contains(&p));
        assert!(d.timings.get("vision") > 0.0 && d.timings.get("policy") > 0.0);
        assert!(d.timings.total_ms >= d.timings.stages.iter().map(|(_, t)| t).sum::<f64>());
    }
    assert!(matches!(&decisions[6].action, Action::Stop { reason } if reason == "maximum steps"));
    // From the second step on there is history, so the STA graph runs.
    assert_eq!(decisions[0].timings.get("sta_graph"), 0.0);
    assert!(decisions[3].timings.get("sta_graph") > 0.0);
}

#[test]
fn the_same_inputs_give_the_same_decisions_on_parallel_threads() {
    let nav = open(
        &tiny_bundle(),
        PipelineKind::AerialVla,
        BTreeMap::from([(
            "decision".into(),
            json!({"stop_threshold": 1.0, "max_steps": 5}),
        )]),
    );
    let actions = |ds: Vec<aeronav_core::navigator::Decision>| {
        ds.into_iter().map(|d| d.action).collect::<Vec<_>>()
    };
    let sequential = actions(fly(&nav, 10));
    let handles: Vec<_> = (0..3)
        .map(|_| {
            let nav = Arc::clone(&nav);
            std::thread::spawn(move || {
                fly(&nav, 10)
                    .into_iter()
                    .map(|d| d.action)
                    .collect::<Vec<_>>()
            })
        })
        .collect();
    for h in handles {
        assert_eq!(h.join().unwrap(), sequential);
    }
}

#[test]
fn bad_inputs_are_errors_that_name_what_is_wrong_and_keep_the_record() {
    let nav = open(
        &tiny_bundle(),
        PipelineKind::AerialVla,
        BTreeMap::from([("decision".into(), json!({"stop_threshold": 1.0}))]),
    );
    let pose = Pose::new(500.0, 500.0, 50.0, 0.0);
    let e = nav
        .begin("x", Pose::new(f64::NAN, 0.0, 0.0, 0.0))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("start pose.x: expected a finite number, found NaN"),
        "{e}"
    );
    let mut ep = nav.begin("fly north", pose).unwrap();
    let pixels = view_at(&pose, 32);
    let good = Observation {
        view: ImageView::packed(32, 32, &pixels).unwrap(),
        pose,
        landmark_map: None,
    };
    ep.step(&good).unwrap();
    let bad = Observation {
        pose: Pose::new(1.0, f64::INFINITY, 50.0, 0.0),
        ..good
    };
    let e = ep.step(&bad).unwrap_err().to_string();
    assert!(
        e.contains("pose.y: expected a finite number, found inf"),
        "{e}"
    );
    let e = ep.answer("north").unwrap_err().to_string();
    assert!(
        e.contains("expected an answer right after an ASK decision"),
        "{e}"
    );
    assert_eq!(
        ep.record().steps.len(),
        1,
        "the failed step did not lose the first one"
    );
    ep.step(&good).unwrap();
    assert_eq!(ep.record().steps.len(), 2);
}

#[test]
fn citynav_needs_its_landmark_map_and_executes_grouped_primitives_one_per_step() {
    let nav = open(&tiny_bundle(), PipelineKind::CityNav, BTreeMap::new());
    let pose = Pose::new(500.0, 500.0, 50.0, 90.0);
    let mut ep = nav.begin("fly to the red roof", pose).unwrap();
    let pixels = view_at(&pose, 32);
    let no_map = Observation {
        view: ImageView::packed(32, 32, &pixels).unwrap(),
        pose,
        landmark_map: None,
    };
    let e = ep.step(&no_map).unwrap_err().to_string();
    assert!(e.contains("observation.landmark_map"), "{e}");

    let decisions = fly(&nav, 60);
    assert!(!decisions.is_empty());
    let mut queued = 0;
    for w in decisions.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        if !b.ran_model {
            queued += 1;
            assert_eq!(
                a.token, b.token,
                "a queued primitive belongs to the token that produced it"
            );
        }
        if let (Action::Move { target: t }, true) = (&a.action, a.ran_model) {
            assert!(t.x.is_finite() && t.z >= 5.0 - 1e-9);
        }
    }
    let tokens: Vec<&str> = decisions
        .iter()
        .filter(|d| d.ran_model)
        .filter_map(|d| d.token.as_deref())
        .collect();
    assert!(
        tokens
            .iter()
            .all(|t| t.starts_with('[') && t.ends_with(']')),
        "{tokens:?}"
    );
    let grouped = tokens.iter().any(|t| t.contains(" x"));
    assert_eq!(
        grouped,
        queued > 0,
        "composite tokens queue primitives: {tokens:?}"
    );
}

/// The default bundle's AerialVLA navigator, asking whenever it may (ask threshold 0) and at most
/// once, with this decoder variant (`None`: the manifest's choice).
fn asking_navigator(decoder: Option<&str>) -> Arc<Navigator> {
    let mut options = NavigatorOptions {
        pipeline: Some(PipelineKind::AerialVla),
        plugin_overrides: BTreeMap::from([(
            "decision".into(),
            json!({"ask_threshold": 0.0, "stop_threshold": 1.0, "question_budget": 1}),
        )]),
        ..NavigatorOptions::default()
    };
    if let Some(v) = decoder {
        options.load.variants.insert("decoder".into(), v.into());
    }
    Arc::new(Navigator::open(default_bundle(), options).unwrap())
}

/// The built-in world's 224-pixel view at `pose`, and the observation that shows it.
fn observation(pose: Pose, pixels: &[u8]) -> Observation<'_> {
    Observation {
        view: ImageView::packed(224, 224, pixels).unwrap(),
        pose,
        landmark_map: None,
    }
}

#[test]
fn default_bundle_asks_then_decides_again_at_the_same_step_without_asking_twice() {
    let nav = asking_navigator(None);
    let pose = Pose::new(500.0, 500.0, 50.0, 0.0);
    let mut ep = nav
        .begin("Fly to the blue-roofed warehouse north of the pond.", pose)
        .unwrap();
    let pixels = view_at(&pose, 224);
    let obs = observation(pose, &pixels);
    let first = ep.step(&obs).unwrap();
    let Action::Ask { question } = &first.action else {
        panic!("expected ASK, got {:?}", first.action)
    };
    // The manifest's question_prefix starts the reply and the decoder writes the rest.
    let manifest: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(default_bundle().join("manifest.json")).unwrap(),
    )
    .unwrap();
    let prefix = manifest["generation"]["question_prefix"].as_str().unwrap();
    assert!(
        question.starts_with(prefix) && question.trim().len() > prefix.len(),
        "{question:?} should be {prefix:?} continued by the decoder"
    );
    assert!(first.timings.get("decoder") > 0.0);
    ep.answer("Head north about 80 meters; it is just past the pond.")
        .unwrap();
    let second = ep.step(&obs).unwrap();
    assert_eq!(
        second.step, first.step,
        "the re-decision belongs to the same step"
    );
    assert!(
        matches!(second.action, Action::Move { .. }),
        "{:?}",
        second.action
    );
    assert_eq!(
        second.timings.get("vision"),
        0.0,
        "the step's view features are reused"
    );
    assert_eq!(ep.dialogue().turns.len(), 1);
    assert_eq!(ep.dialogue().turns[0].question, *question);
    assert!(ep.dialogue().avdn_text().contains("[QUE]"));
}

/// The first question the navigator asks in the default bundle with this decoder variant (`None`:
/// the manifest's choice), and the variant it loaded.
fn first_question(decoder: Option<&str>) -> (String, Option<String>) {
    let nav = asking_navigator(decoder);
    let variant = nav.bundle().graph("decoder").unwrap().variant.clone();
    let pose = Pose::new(500.0, 500.0, 50.0, 0.0);
    let mut ep = nav
        .begin("Fly to the red-roofed warehouse past the pond.", pose)
        .unwrap();
    let pixels = view_at(&pose, 224);
    match ep.step(&observation(pose, &pixels)).unwrap().action {
        Action::Ask { question } => (question, variant),
        other => panic!("expected ASK, got {other:?}"),
    }
}

/// The default bundle asks its questions with the 4-bit decoder on aeronav's own operator, which
/// computes the fp32 graph's weights (the GGUF's, dequantised) from their 4-bit blocks: the
/// question is the one the fp32 graph (`base`) writes.
#[test]
fn the_default_bundle_asks_with_its_4_bit_decoder_the_question_its_fp32_graph_asks() {
    let (four_bit, chosen) = first_question(None);
    assert_eq!(chosen.as_deref(), Some("q4_aeronav"));
    let (fp32, base) = first_question(Some(BASE_VARIANT));
    assert_eq!(base, None, "`base` loads graphs.decoder");
    assert_eq!(four_bit, fp32);
}

/// The tiny bundle with `pipelines.aerialvla.map_images_per_call` set to `value`.
fn with_map_images_per_call(
    into: &std::path::Path,
    value: serde_json::Value,
) -> std::path::PathBuf {
    tiny_copy(into, |m| {
        m["pipelines"]["aerialvla"]["map_images_per_call"] = value;
    })
}

#[test]
fn aerialvla_decides_the_same_whatever_number_of_map_images_one_vision_call_encodes() {
    let decide = |bundle: &std::path::Path| -> Vec<String> {
        let nav = open(
            bundle,
            PipelineKind::AerialVla,
            BTreeMap::from([("decision".into(), json!({"stop_threshold": 1.0}))]),
        );
        fly(&nav, 6)
            .iter()
            .map(|d| format!("{:?} {:?} {:?}", d.action, d.progress, d.stop_probability))
            .collect()
    };
    // The default, 1, against every image in one call, and 2 (calls of 2, 2 and 1 for a 2 × 2 grid).
    let default = decide(&tiny_bundle());
    assert_eq!(default.len(), 6);
    for per_call in [2, 64] {
        let tmp = tempfile::tempdir().unwrap();
        let bundle = with_map_images_per_call(tmp.path(), json!(per_call));
        assert_eq!(decide(&bundle), default, "{per_call} map images per call");
    }
}

#[test]
fn a_map_images_per_call_of_zero_or_an_unknown_pipeline_parameter_is_refused_naming_the_field() {
    let open_err = |bundle: &std::path::Path| {
        let options = aeronav_core::navigator::NavigatorOptions {
            pipeline: Some(PipelineKind::AerialVla),
            ..Default::default()
        };
        Navigator::open(bundle, options).err().unwrap().to_string()
    };
    let tmp = tempfile::tempdir().unwrap();
    let err = open_err(&with_map_images_per_call(tmp.path(), json!(0)));
    assert!(
        err.contains("`pipelines.aerialvla.map_images_per_call`") && err.contains("≥ 1"),
        "{err}"
    );
    let tmp = tempfile::tempdir().unwrap();
    let err = open_err(&with_map_images_per_call(tmp.path(), json!("all")));
    assert!(
        err.contains("`pipelines.aerialvla.map_images_per_call`")
            && err.contains("a non-negative integer"),
        "{err}"
    );
    let tmp = tempfile::tempdir().unwrap();
    let bundle = tiny_copy(tmp.path(), |m| {
        m["pipelines"]["aerialvla"]["map_image_per_call"] = json!(1);
    });
    let err = open_err(&bundle);
    assert!(
        err.contains("`pipelines.aerialvla.map_image_per_call`: unknown parameter")
            && err.contains("map_images_per_call"),
        "{err}"
    );
}
