//! The action-grouping plugin through its `Plugin` adapter, one test per operation.

use aeronav_action_grouping::ActionGrouping;
use aeronav_plugin_sdk::{Inputs, Outputs, Plugin, PluginError, TensorView};
use serde_json::json;

fn run_text(
    p: &mut ActionGrouping,
    op: &str,
    text: &str,
    out: &mut Outputs,
) -> Result<(), PluginError> {
    let inputs = Inputs::new(vec![
        TensorView::from_slice("op", &[op.len()], op.as_bytes()).unwrap(),
        TensorView::from_slice("text", &[text.len()], text.as_bytes()).unwrap(),
    ])
    .unwrap();
    out.clear();
    p.process(&inputs, out)
}

fn run_ints(
    p: &mut ActionGrouping,
    op: &str,
    name: &str,
    data: &[i64],
    out: &mut Outputs,
) -> Result<(), PluginError> {
    let inputs = Inputs::new(vec![
        TensorView::from_slice("op", &[op.len()], op.as_bytes()).unwrap(),
        TensorView::from_slice(name, &[data.len()], data).unwrap(),
    ])
    .unwrap();
    out.clear();
    p.process(&inputs, out)
}

fn ints<'a>(out: &'a Outputs, name: &str) -> &'a [i64] {
    out.get::<i64>(name).unwrap().1
}

#[test]
fn step_parses_executes_the_last_token_and_keeps_history() {
    let mut p = ActionGrouping::create(&json!({"history_size": 3})).unwrap();
    let mut out = Outputs::new();
    run_text(&mut p, "step", "[Left] [Up x4]", &mut out).unwrap();
    assert_eq!(ints(&out, "tokens"), &[3, 6]);
    assert_eq!(
        ints(&out, "primitives"),
        &[4, 4, 4, 4],
        "only the last token is executed"
    );
    assert_eq!(ints(&out, "executed_token"), &[6]);
    assert_eq!(ints(&out, "history_tokens"), &[6, -1, -1]);
    assert_eq!(ints(&out, "history_steps"), &[0, -1, -1]);

    let mut lens = vec![];
    let mut resets = vec![];
    for text in ["[Forward]", "[Forward x2]", "[Right]", "[Stop]"] {
        run_text(&mut p, "step", text, &mut out).unwrap();
        lens.push(ints(&out, "history_len")[0]);
        resets.push(out.get::<u8>("history_reset").unwrap().1[0]);
    }
    // H = 3: lengths 2, 3, then the reset empties the buffer before the 4th decision → 1, 2.
    assert_eq!(lens, vec![2, 3, 1, 2]);
    assert_eq!(resets, vec![0, 0, 1, 0]);
    assert_eq!(ints(&out, "history_tokens"), &[2, 0, -1]);
    assert_eq!(ints(&out, "history_steps"), &[3, 4, -1]);

    // Episode reset.
    p.reset();
    let inputs =
        Inputs::new(vec![TensorView::from_slice("op", &[7], b"history").unwrap()]).unwrap();
    out.clear();
    p.process(&inputs, &mut out).unwrap();
    assert_eq!(ints(&out, "history_len"), &[0]);
}

#[test]
fn execute_all_and_sliding_history() {
    let mut p = ActionGrouping::create(
        &json!({"execute": "all", "history_mode": "sliding", "history_size": 2}),
    )
    .unwrap();
    let mut out = Outputs::new();
    run_text(&mut p, "step", "[Forward x2][Down]", &mut out).unwrap();
    assert_eq!(ints(&out, "primitives"), &[1, 1, 5]);
    for t in ["[Up]", "[Left]"] {
        run_text(&mut p, "step", t, &mut out).unwrap();
    }
    assert_eq!(ints(&out, "history_steps"), &[1, 2]);
    assert_eq!(ints(&out, "history_tokens"), &[4, 3]);
}

#[test]
fn invalid_text_is_an_error_or_repaired() {
    let mut strict = ActionGrouping::create(&json!({})).unwrap();
    let mut out = Outputs::new();
    let err = run_text(&mut strict, "step", "[Fly]", &mut out).unwrap_err();
    assert!(
        err.to_string()
            .starts_with("input tensor `text`: invalid action text `[Fly]` at byte 0"),
        "{err}"
    );
    let inputs =
        Inputs::new(vec![TensorView::from_slice("op", &[7], b"history").unwrap()]).unwrap();
    out.clear();
    strict.process(&inputs, &mut out).unwrap();
    assert_eq!(
        ints(&out, "history_len"),
        &[0],
        "a failed step records nothing"
    );

    let mut lenient =
        ActionGrouping::create(&json!({"on_invalid": "repair", "fallback": "[Forward]"})).unwrap();
    run_text(&mut lenient, "parse", "sure: [go down x4", &mut out).unwrap();
    assert_eq!(ints(&out, "tokens"), &[7]);
    assert_eq!(out.get::<u8>("repaired").unwrap().1, &[1]);
    run_text(&mut lenient, "parse", "no idea", &mut out).unwrap();
    assert_eq!(ints(&out, "tokens"), &[1], "fallback");
    run_text(&mut lenient, "parse", "[Right]", &mut out).unwrap();
    assert_eq!(out.get::<u8>("repaired").unwrap().1, &[0]);
}

#[test]
fn compress_expand_and_vocabulary_operations() {
    let mut p = ActionGrouping::create(
        &json!({"composites": [{"action": "left", "repeat": 3}, {"action": "up", "repeat": 4}]}),
    )
    .unwrap();
    let mut out = Outputs::new();
    run_ints(
        &mut p,
        "compress",
        "primitives",
        &[3, 3, 3, 3, 4, 4, 4, 4, 4, 0],
        &mut out,
    )
    .unwrap();
    assert_eq!(
        std::str::from_utf8(out.get::<u8>("text").unwrap().1).unwrap(),
        "[Left x3] [Left] [Up x4] [Up] [Stop]"
    );
    let tokens = ints(&out, "tokens").to_vec();
    assert_eq!(tokens, vec![6, 3, 7, 4, 0]);
    run_ints(&mut p, "expand", "tokens", &tokens, &mut out).unwrap();
    assert_eq!(ints(&out, "primitives"), &[3, 3, 3, 3, 4, 4, 4, 4, 4, 0]);
    let err = run_ints(&mut p, "expand", "tokens", &[8], &mut out).unwrap_err();
    assert_eq!(
        err.to_string(),
        "input tensor `tokens`: element 0 is 8, not a token index in 0..8"
    );
    let err = run_ints(&mut p, "compress", "primitives", &[6], &mut out).unwrap_err();
    assert!(
        err.to_string().contains("element 0 is 6, not a primitive"),
        "{err}"
    );

    let inputs = Inputs::new(vec![
        TensorView::from_slice("op", &[10], b"vocabulary").unwrap()
    ])
    .unwrap();
    out.clear();
    p.process(&inputs, &mut out).unwrap();
    let text = std::str::from_utf8(out.get::<u8>("token_text").unwrap().1).unwrap();
    assert_eq!(
        text,
        "[Stop]\n[Forward]\n[Right]\n[Left]\n[Up]\n[Down]\n[Left x3]\n[Up x4]"
    );
    assert_eq!(ints(&out, "token_repeat"), &[1, 1, 1, 1, 1, 1, 3, 4]);
    assert_eq!(ints(&out, "token_primitive"), &[0, 1, 2, 3, 4, 5, 3, 4]);
    let d = out.get::<f64>("primitive_delta").unwrap().1;
    assert_eq!(&d[3..6], &[5.0, 0.0, 0.0], "FORWARD 5 m");
    assert_eq!(&d[9..12], &[0.0, -30.0, 0.0], "TURN_LEFT 30°");
    assert_eq!(&d[15..18], &[0.0, 0.0, -2.0], "DOWN 2 m");
}

#[test]
fn configuration_errors_name_the_field() {
    for (cfg, expected) in [
        (
            json!({"composites": [{"action": "stop", "repeat": 2}]}),
            "field `composites[0].action`: expected one of",
        ),
        (
            json!({"composites": [{"action": "up", "repeat": 1}]}),
            "field `composites[0].repeat`: must be in 2..=64, found 1",
        ),
        (
            json!({"composites": [{"action": "up", "repeat": 4}, {"action": "up", "repeat": 4}]}),
            "field `composites[1]`: up ×4 is listed twice",
        ),
        (
            json!({"composites": [{"action": "up", "repeat": 4, "text": "x"}]}),
            "field `composites[0].text`: unknown field",
        ),
        (
            json!({"fallback": "[Hover]"}),
            "field `fallback`: \"[Hover]\" is not a token",
        ),
        (
            json!({"history_mode": "ring"}),
            "field `history_mode`: expected one of \"reset\", \"sliding\"",
        ),
    ] {
        let err = ActionGrouping::create(&cfg).err().unwrap().to_string();
        assert!(err.contains(expected), "{cfg}: {err}");
    }
}
