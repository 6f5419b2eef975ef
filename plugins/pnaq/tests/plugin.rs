//! The pnaq plugin: the decision rules on hand-made sequences, through the `Plugin` adapter.

use aeronav_plugin_sdk::{Inputs, Outputs, Plugin, PluginError, TensorView};
use aeronav_pnaq::Pnaq;
use serde_json::json;

const MOVE: i64 = 0;
const ASK: i64 = 1;
const STOP: i64 = 2;

struct PaperHeads {
    horizontal: [f32; 2],
    vertical: f32,
    stop: f32,
    progress: f32,
    ask: Option<f32>,
}

fn heads(progress: f32) -> PaperHeads {
    PaperHeads {
        horizontal: [3.0, 4.0],
        vertical: 1.0,
        stop: 0.1,
        progress,
        ask: None,
    }
}

fn decide(
    p: &mut Pnaq,
    h: &PaperHeads,
    pose: [f64; 4],
    out: &mut Outputs,
) -> Result<(), PluginError> {
    let (v, s, g) = ([h.vertical], [h.stop], [h.progress]);
    let a = h.ask.map(|a| [a]);
    let mut t = vec![
        TensorView::from_slice("pose", &[4], &pose).unwrap(),
        TensorView::from_slice("horizontal", &[1, 2], &h.horizontal).unwrap(),
        TensorView::from_slice("vertical", &[1], &v).unwrap(),
        TensorView::from_slice("stop_logit", &[], &s).unwrap(),
        TensorView::from_slice("progress_logit", &[1, 1], &g).unwrap(),
    ];
    if let Some(a) = &a {
        t.push(TensorView::from_slice("ask_logit", &[1], a).unwrap());
    }
    out.clear();
    p.process(&Inputs::new(t).unwrap(), out)
}

fn scalar(out: &Outputs, name: &str) -> i64 {
    out.get::<i64>(name).unwrap().1[0]
}

fn probabilities(extra: serde_json::Value) -> Pnaq {
    let mut cfg = json!({"heads": "probabilities", "max_steps": 50});
    cfg.as_object_mut()
        .unwrap()
        .extend(extra.as_object().unwrap().clone());
    Pnaq::create(&cfg).unwrap()
}

/// Progress sequence 0.3, 0.5, 0.25 (drop 0.25 > 0.2 → ASK; the same step decides again and may
/// not ask → MOVE), 0.24 (drop 0.01), 0.625, 0.375 (drop 0.25 → ASK), then the re-decision moves.
#[test]
fn progress_drop_rule_on_a_sequence() {
    let mut p = probabilities(json!({}));
    let mut out = Outputs::new();
    let pose = [0.0, 0.0, 50.0, 0.0];
    let mut seen = Vec::new();
    for progress in [0.3f32, 0.5, 0.25, 0.25, 0.24, 0.625, 0.375, 0.375] {
        decide(&mut p, &heads(progress), pose, &mut out).unwrap();
        seen.push((
            scalar(&out, "decision"),
            scalar(&out, "reason"),
            out.get::<f32>("progress_drop").unwrap().1[0],
        ));
    }
    let decisions: Vec<i64> = seen.iter().map(|s| s.0).collect();
    assert_eq!(
        decisions,
        vec![MOVE, MOVE, ASK, MOVE, MOVE, MOVE, ASK, MOVE]
    );
    assert_eq!(seen[2].1, 3, "reason: progress drop");
    assert_eq!(seen[2].2, 0.25);
    assert_eq!(
        seen[3].2, 0.25,
        "the re-decision compares with the previous step, not the ask"
    );
    assert_eq!(seen[0].2, 0.0, "no previous step");
    assert_eq!(scalar(&out, "questions_asked"), 2);
    assert_eq!(scalar(&out, "steps"), 6);
}

#[test]
fn the_drop_must_exceed_the_threshold() {
    let mut p = probabilities(json!({"ask_drop_threshold": 0.25}));
    let mut out = Outputs::new();
    let pose = [0.0, 0.0, 50.0, 0.0];
    decide(&mut p, &heads(0.75), pose, &mut out).unwrap();
    decide(&mut p, &heads(0.5), pose, &mut out).unwrap();
    assert_eq!(
        scalar(&out, "decision"),
        MOVE,
        "a drop of exactly 0.25 does not ask"
    );
}

#[test]
fn budget_gap_and_ask_head() {
    let mut p = probabilities(json!({"question_budget": 2, "min_steps_between_questions": 2}));
    let mut out = Outputs::new();
    let pose = [0.0, 0.0, 50.0, 0.0];
    let mut asking = heads(0.5);
    asking.ask = Some(0.9);
    let mut decisions = Vec::new();
    for _ in 0..8 {
        decide(&mut p, &asking, pose, &mut out).unwrap();
        decisions.push(scalar(&out, "decision"));
    }
    // Step 0: ASK then MOVE; step 1: gap 1 < 2 → MOVE; step 2: ASK, MOVE; budget spent → MOVE.
    assert_eq!(
        decisions,
        vec![ASK, MOVE, MOVE, ASK, MOVE, MOVE, MOVE, MOVE]
    );
    assert_eq!(scalar(&out, "reason"), 0);
    assert_eq!(scalar(&out, "questions_asked"), 2);
}

#[test]
fn stop_head_max_steps_and_reset() {
    let mut p = probabilities(json!({"max_steps": 2}));
    let mut out = Outputs::new();
    let pose = [0.0, 0.0, 50.0, 0.0];
    let mut stopping = heads(0.5);
    stopping.stop = 0.51;
    decide(&mut p, &stopping, pose, &mut out).unwrap();
    assert_eq!(
        (scalar(&out, "decision"), scalar(&out, "reason")),
        (STOP, 1)
    );
    assert_eq!(
        out.get::<f64>("target").unwrap().1,
        &pose,
        "STOP stays in place"
    );
    let err = decide(&mut p, &heads(0.5), pose, &mut out).unwrap_err();
    assert!(err.to_string().contains("already stopped"), "{err}");

    p.reset();
    decide(&mut p, &heads(0.5), pose, &mut out).unwrap();
    decide(&mut p, &heads(0.5), pose, &mut out).unwrap();
    decide(&mut p, &heads(0.5), pose, &mut out).unwrap();
    assert_eq!(
        (scalar(&out, "decision"), scalar(&out, "reason")),
        (STOP, 2),
        "max_steps"
    );
    assert_eq!(scalar(&out, "steps"), 2);
}

#[test]
fn paper_waypoint_is_clamped_in_world_and_body_frames() {
    let mut p = probabilities(
        json!({"max_horizontal_m": 2.5, "max_vertical_m": 0.5, "horizontal_scale_m": 2.0}),
    );
    let mut out = Outputs::new();
    // Heads (3, 4) × 2 m = (6, 8): length 10 → clamped to 2.5 → (1.5, 2); Δz = 1 → 0.5.
    decide(&mut p, &heads(0.5), [10.0, 20.0, 50.0, 0.0], &mut out).unwrap();
    assert_eq!(out.get::<f64>("delta").unwrap().1, &[1.5, 2.0, 0.5]);
    assert_eq!(
        out.get::<f64>("requested_delta").unwrap().1,
        &[6.0, 8.0, 1.0]
    );
    let target = out.get::<f64>("target").unwrap().1;
    assert_eq!(&target[..3], &[11.5, 22.0, 50.5]);
    assert!(
        (target[3] - 3f64.atan2(4.0).to_degrees()).abs() < 1e-12,
        "heading of the move"
    );

    // Body frame, facing east: (right 0, forward 1) → world (+x).
    let mut p = probabilities(json!({"horizontal_frame": "body", "min_z_m": 0}));
    let mut h = heads(0.5);
    h.horizontal = [0.0, 1.0];
    h.vertical = -100.0;
    decide(&mut p, &h, [0.0, 0.0, 30.0, 90.0], &mut out).unwrap();
    let d = out.get::<f64>("delta").unwrap().1;
    assert!((d[0] - 1.0).abs() < 1e-12 && d[1].abs() < 1e-12, "{d:?}");
    assert_eq!(
        d[2], -30.0,
        "altitude floored at min_z_m = 0 (the vertical limit of 40 m allows it)"
    );
}

#[test]
fn logits_go_through_the_sigmoid() {
    let mut p = Pnaq::create(&json!({})).unwrap();
    let mut out = Outputs::new();
    let mut h = heads(0.0);
    h.stop = 0.0; // σ(0) = 0.5, not > 0.5
    decide(&mut p, &h, [0.0, 0.0, 50.0, 0.0], &mut out).unwrap();
    assert_eq!(scalar(&out, "decision"), MOVE);
    assert_eq!(out.get::<f32>("stop_prob").unwrap().1, &[0.5]);
    assert_eq!(
        out.get::<f32>("ask_prob").unwrap().1,
        &[-1.0],
        "no ask head given"
    );
    h.stop = 0.01;
    decide(&mut p, &h, [0.0, 0.0, 50.0, 0.0], &mut out).unwrap();
    assert_eq!(scalar(&out, "decision"), STOP);
}

fn public_inputs<'a>(
    offset: &'a [f32],
    alt: &'a [f32],
    iou: &'a [f32; 1],
    pose: &'a [f64; 4],
) -> Inputs<'a> {
    Inputs::new(vec![
        TensorView::from_slice("pose", &[4], pose).unwrap(),
        TensorView::from_slice("offset_logits", &[1, 81], offset).unwrap(),
        TensorView::from_slice("altitude_logits", &[20], alt).unwrap(),
        TensorView::from_slice("iou_progress_logit", &[1], iou).unwrap(),
    ])
    .unwrap()
}

#[test]
fn public_code_variant_decodes_and_moves_like_avdn() {
    let mut p = Pnaq::create(&json!({"variant": "public_code"})).unwrap();
    let mut out = Outputs::new();
    let mut offset = vec![0.0f32; 81];
    offset[44] = 5.0; // col 8, row 4 → (8/9, 0): straight to the right
    let mut alt = vec![0.0f32; 20];
    alt[10] = 3.0; // a = 10.5 / 20 = 0.525 → side round(189) + 40 = 229
    let iou = [-1.0f32]; // σ(−1) ≈ 0.27 ≤ 0.4
    let pose = [100.0, 200.0, 90.0, 0.0];
    p.process(&public_inputs(&offset, &alt, &iou, &pose), &mut out)
        .unwrap();
    assert_eq!(scalar(&out, "decision"), MOVE);
    assert_eq!(out.get::<f64>("offset").unwrap().1, &[8.0 / 9.0, 0.0]);
    assert_eq!(out.get::<f64>("turn_deg").unwrap().1, &[90.0]);
    assert_eq!(out.get::<f64>("view_side_m").unwrap().1, &[229.0]);
    let distance = 8.0 / 9.0 * 90.0 / 2.0; // |offset| × the current side / 2
    assert!((out.get::<f64>("distance_m").unwrap().1[0] - distance).abs() < 1e-12);
    let t = out.get::<f64>("target").unwrap().1;
    assert!(
        (t[0] - (100.0 + distance)).abs() < 1e-9 && (t[1] - 200.0).abs() < 1e-9,
        "{t:?}"
    );
    assert_eq!(&t[2..], &[229.0, 90.0]);
    assert_eq!(scalar(&out, "steps"), 1);

    // IoU progress above 0.4 stops (σ(−0.3) ≈ 0.426).
    let iou = [-0.3f32];
    out.clear();
    p.process(&public_inputs(&offset, &alt, &iou, &pose), &mut out)
        .unwrap();
    assert_eq!(
        (scalar(&out, "decision"), scalar(&out, "reason")),
        (STOP, 1)
    );
}

#[test]
fn progress_label_operation() {
    let mut p = Pnaq::create(&json!({})).unwrap();
    let mut out = Outputs::new();
    let op = "progress_label";
    let positions = [0.0, 0.0, 0.0, 4.0, 3.0, 0.0, 10.0, 0.0, 0.0];
    let goal = [10.0, 0.0, 0.0];
    let inputs = Inputs::new(vec![
        TensorView::from_slice("op", &[op.len()], op.as_bytes()).unwrap(),
        TensorView::from_slice("positions", &[3, 3], &positions).unwrap(),
        TensorView::from_slice("goal", &[3], &goal).unwrap(),
    ])
    .unwrap();
    p.process(&inputs, &mut out).unwrap();
    let phi = out.get::<f64>("progress").unwrap().1;
    assert_eq!(phi[0], 0.0);
    assert!((phi[1] - 5.0 / (5.0 + 45f64.sqrt())).abs() < 1e-15);
    assert_eq!(phi[2], 1.0);
    assert_eq!(
        out.get::<f64>("distance_progress").unwrap().1,
        &[1.0, 45f64.sqrt() / 10.0, 0.0]
    );
    assert_eq!(out.get::<f64>("citynav_progress").unwrap().1[2], 1.0);
}

#[test]
fn errors_name_tensors_and_fields() {
    let mut p = Pnaq::create(&json!({})).unwrap();
    let mut out = Outputs::new();
    let mut h = heads(0.5);
    h.horizontal = [f32::NAN, 0.0];
    let err = decide(&mut p, &h, [0.0; 4], &mut out).unwrap_err();
    assert_eq!(
        err.to_string(),
        "input tensor `horizontal`: element 0 is NaN, a finite number is required"
    );
    let inputs = Inputs::new(vec![
        TensorView::from_slice("pose", &[4], &[0.0f64; 4]).unwrap()
    ])
    .unwrap();
    let err = p.process(&inputs, &mut out).unwrap_err();
    assert!(
        err.to_string()
            .starts_with("input tensor `horizontal`: missing (expected f32 [2]"),
        "{err}"
    );

    for (cfg, expected) in [
        (
            json!({"variant": "v2"}),
            "field `variant`: expected one of \"paper\", \"public_code\"",
        ),
        (
            json!({"stop_threshold": 1.5}),
            "field `stop_threshold`: must be within 0..=1, found 1.5",
        ),
        (
            json!({"max_steps": 0}),
            "field `max_steps`: must be at least 1",
        ),
        (
            json!({"min_z_m": 50, "max_z_m": 10}),
            "field `min_z_m`: must not exceed max_z_m",
        ),
        (
            json!({"question_budget": -1}),
            "field `question_budget`: expected a non-negative integer",
        ),
    ] {
        let err = Pnaq::create(&cfg).err().unwrap().to_string();
        assert!(err.contains(expected), "{cfg}: {err}");
    }
}
