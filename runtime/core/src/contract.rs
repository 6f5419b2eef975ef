//! Graph contracts: what each role's graph must take and give.
//!
//! A bundle states each graph's inputs and outputs in its manifest. Two checks keep that honest: the
//! manifest's contract must provide what the role needs (names, dtypes, ranks that the pipelines feed
//! and read), and the real graph, as ONNX Runtime sees it, must match the manifest exactly.

use crate::manifest::{DType, Dim, TensorSpec};

/// How a tensor name in a role contract is matched.
#[derive(Debug, Clone, Copy)]
pub enum NameRule {
    Exact(&'static str),
    /// `prefix{i}suffix` for i = 0, 1, … (one per layer); at least one, numbered without gaps.
    Layered(&'static str, &'static str),
}

impl std::fmt::Display for NameRule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NameRule::Exact(n) => f.write_str(n),
            NameRule::Layered(p, s) => write!(f, "{p}{{i}}{s}"),
        }
    }
}

#[derive(Debug, Clone, Copy)]
pub struct TensorRule {
    pub name: NameRule,
    pub dtype: DType,
    pub rank: usize,
    pub required: bool,
}

#[derive(Debug, Clone, Copy)]
pub struct RoleContract {
    pub role: &'static str,
    pub purpose: &'static str,
    pub inputs: &'static [TensorRule],
    pub outputs: &'static [TensorRule],
}

const fn req(name: &'static str, dtype: DType, rank: usize) -> TensorRule {
    TensorRule {
        name: NameRule::Exact(name),
        dtype,
        rank,
        required: true,
    }
}

const fn opt(name: &'static str, dtype: DType, rank: usize) -> TensorRule {
    TensorRule {
        name: NameRule::Exact(name),
        dtype,
        rank,
        required: false,
    }
}

const fn layered(
    prefix: &'static str,
    suffix: &'static str,
    dtype: DType,
    rank: usize,
) -> TensorRule {
    TensorRule {
        name: NameRule::Layered(prefix, suffix),
        dtype,
        rank,
        required: true,
    }
}

use DType::{Float32 as F32, Int64 as I64};

const IMAGE_ENCODER_IN: &[TensorRule] = &[req("pixel_values", F32, 4)];
const IMAGE_ENCODER_OUT: &[TensorRule] = &[req("tokens", F32, 3)];

/// Every role a bundle may name. The pipelines document which roles they need.
pub const ROLES: &[RoleContract] = &[
    RoleContract {
        role: "vision",
        purpose: "current view → visual tokens [batch, tokens, dim]",
        inputs: IMAGE_ENCODER_IN,
        outputs: IMAGE_ENCODER_OUT,
    },
    RoleContract {
        role: "map_vision",
        purpose: "global-map tiles (AnyRes) → tokens; the vision graph is used when absent",
        inputs: IMAGE_ENCODER_IN,
        outputs: IMAGE_ENCODER_OUT,
    },
    RoleContract {
        role: "vision_stem",
        purpose:
            "the vision graph's first layers: pixels → their features [batch, C, H, W], run one \
                  image per call (where the activations are largest)",
        inputs: IMAGE_ENCODER_IN,
        outputs: &[req("stem", F32, 4)],
    },
    RoleContract {
        role: "vision_trunk",
        purpose: "the rest of the vision graph: the stem's features → tokens, run over all of a \
                  step's map images at once",
        inputs: &[req("stem", F32, 4)],
        outputs: IMAGE_ENCODER_OUT,
    },
    RoleContract {
        role: "projector",
        purpose: "visual tokens → model-width embeddings",
        inputs: &[req("features", F32, 3)],
        outputs: &[req("embeddings", F32, 3)],
    },
    RoleContract {
        role: "sta",
        purpose: "spatio-temporal cross-attention over cropped map cells → history tokens",
        inputs: &[
            req("query", F32, 3),
            req("context", F32, 3),
            req("context_mask", F32, 3),
            req("step_index", I64, 2),
        ],
        outputs: &[req("history", F32, 3)],
    },
    RoleContract {
        role: "text_encoder",
        purpose: "instruction / dialogue tokens → contextual embeddings",
        inputs: &[
            req("input_ids", I64, 2),
            req("attention_mask", I64, 2),
            opt("token_type_ids", I64, 2),
        ],
        outputs: &[req("last_hidden_state", F32, 3)],
    },
    RoleContract {
        role: "policy",
        purpose: "AerialVLA fusion of view, map, history and dialogue → action-query states",
        inputs: &[
            req("view", F32, 3),
            req("map", F32, 3),
            req("history", F32, 3),
            req("history_mask", F32, 2),
            req("dialogue", F32, 3),
            req("dialogue_mask", F32, 2),
            // [batch, 4]: x, y, z (altitude) in metres and the heading in compass degrees — what
            // the flight controller knows; answers such as "at your 7 o'clock" need the heading.
            opt("pose", F32, 2),
        ],
        outputs: &[req("act", F32, 3)],
    },
    RoleContract {
        role: "heads",
        purpose: "action-query states → waypoint, stop, progress and ask estimates",
        inputs: &[req("act", F32, 3)],
        outputs: &[
            req("horizontal", F32, 2),
            req("vertical", F32, 2),
            req("stop_logit", F32, 2),
            req("progress_logit", F32, 2),
            req("ask_logit", F32, 2),
            opt("grid_logits", F32, 2),
            opt("altitude_logits", F32, 2),
            opt("iou_progress_logit", F32, 2),
        ],
    },
    RoleContract {
        role: "citynav_policy",
        purpose: "CityNav landmark map, view, history and instruction → next action-token logits",
        inputs: &[
            req("map_tokens", F32, 3),
            req("view_tokens", F32, 3),
            req("history_tokens", F32, 3),
            req("history_mask", F32, 2),
            req("instruction", F32, 3),
            req("instruction_mask", F32, 2),
            req("prev_actions", I64, 2),
        ],
        outputs: &[req("action_logits", F32, 2)],
    },
    RoleContract {
        role: "decoder",
        purpose: "causal language model with past key/values (optimum layout), for questions",
        inputs: &[
            req("input_ids", I64, 2),
            req("attention_mask", I64, 2),
            opt("position_ids", I64, 2),
            layered("past_key_values.", ".key", F32, 4),
            layered("past_key_values.", ".value", F32, 4),
        ],
        outputs: &[
            req("logits", F32, 3),
            layered("present.", ".key", F32, 4),
            layered("present.", ".value", F32, 4),
        ],
    },
];

pub fn role_contract(role: &str) -> Option<&'static RoleContract> {
    ROLES.iter().find(|r| r.role == role)
}

pub fn known_roles() -> String {
    ROLES.iter().map(|r| r.role).collect::<Vec<_>>().join(", ")
}

/// One way a contract is broken, with the tensor it concerns.
#[derive(Debug, Clone, PartialEq)]
pub struct Violation {
    /// "input" or "output".
    pub side: &'static str,
    pub tensor: String,
    pub expected: String,
    pub found: String,
}

impl std::fmt::Display for Violation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} `{}`: expected {}, found {}",
            self.side, self.tensor, self.expected, self.found
        )
    }
}

fn layer_index(name: &str, prefix: &str, suffix: &str) -> Option<usize> {
    name.strip_prefix(prefix)?
        .strip_suffix(suffix)?
        .parse()
        .ok()
}

/// Checks that the manifest's declared tensors provide what the role requires.
pub fn check_role(
    contract: &RoleContract,
    inputs: &[TensorSpec],
    outputs: &[TensorSpec],
) -> Vec<Violation> {
    let mut out = Vec::new();
    for (side, rules, declared) in [
        ("input", contract.inputs, inputs),
        ("output", contract.outputs, outputs),
    ] {
        for rule in rules {
            match rule.name {
                NameRule::Exact(name) => match declared.iter().find(|t| t.name == name) {
                    None if rule.required => out.push(Violation {
                        side,
                        tensor: name.into(),
                        expected: format!(
                            "a {} tensor of rank {} (role `{}`)",
                            rule.dtype, rule.rank, contract.role
                        ),
                        found: "no such tensor in the manifest".into(),
                    }),
                    None => {}
                    Some(t) => check_rule_tensor(side, rule, t, &mut out),
                },
                NameRule::Layered(prefix, suffix) => {
                    let mut layers: Vec<(usize, &TensorSpec)> = declared
                        .iter()
                        .filter_map(|t| layer_index(&t.name, prefix, suffix).map(|i| (i, t)))
                        .collect();
                    layers.sort_by_key(|(i, _)| *i);
                    if layers.is_empty() {
                        out.push(Violation {
                            side,
                            tensor: rule.name.to_string(),
                            expected: format!(
                                "one {} tensor of rank {} per layer",
                                rule.dtype, rule.rank
                            ),
                            found: "none".into(),
                        });
                    }
                    for (expect, (i, t)) in layers.iter().enumerate() {
                        if *i != expect {
                            out.push(Violation {
                                side,
                                tensor: t.name.clone(),
                                expected: format!(
                                    "layer {expect} (layers numbered from 0 without gaps)"
                                ),
                                found: format!("layer {i}"),
                            });
                            break;
                        }
                        check_rule_tensor(side, rule, t, &mut out);
                    }
                }
            }
        }
    }
    out
}

fn check_rule_tensor(
    side: &'static str,
    rule: &TensorRule,
    t: &TensorSpec,
    out: &mut Vec<Violation>,
) {
    if t.dtype != rule.dtype {
        out.push(Violation {
            side,
            tensor: t.name.clone(),
            expected: format!("dtype {}", rule.dtype),
            found: format!("dtype {}", t.dtype),
        });
    }
    if t.shape.len() != rule.rank {
        out.push(Violation {
            side,
            tensor: t.name.clone(),
            expected: format!("rank {}", rule.rank),
            found: format!("rank {} {}", t.shape.len(), format_shape(&t.shape)),
        });
    }
}

/// A tensor as the loaded graph reports it: dims are -1 where the graph leaves them free.
#[derive(Debug, Clone, PartialEq)]
pub struct GraphTensor {
    pub name: String,
    pub dtype: Option<DType>,
    pub dtype_text: String,
    pub shape: Vec<i64>,
}

/// Checks that the real graph's inputs (or outputs) are exactly the manifest's.
pub fn check_graph(
    side: &'static str,
    declared: &[TensorSpec],
    real: &[GraphTensor],
) -> Vec<Violation> {
    let mut out = Vec::new();
    for d in declared {
        let Some(r) = real.iter().find(|r| r.name == d.name) else {
            let names = real.iter().map(|r| r.name.as_str()).collect::<Vec<_>>();
            out.push(Violation {
                side,
                tensor: d.name.clone(),
                expected: "the graph to have this tensor (as the manifest declares)".into(),
                found: format!("graph {side}s {}", summarize_names(&names)),
            });
            continue;
        };
        if r.dtype != Some(d.dtype) {
            out.push(Violation {
                side,
                tensor: d.name.clone(),
                expected: format!("dtype {}", d.dtype),
                found: format!("dtype {}", r.dtype_text),
            });
        }
        if r.shape.len() != d.shape.len() {
            out.push(Violation {
                side,
                tensor: d.name.clone(),
                expected: format!("shape {}", format_shape(&d.shape)),
                found: format!("shape {}", format_real_shape(&r.shape)),
            });
            continue;
        }
        for (axis, (dd, rd)) in d.shape.iter().zip(&r.shape).enumerate() {
            if let Dim::Fixed(n) = dd {
                if *rd >= 0 && rd != n {
                    out.push(Violation {
                        side,
                        tensor: d.name.clone(),
                        expected: format!("shape {} (axis {axis} = {n})", format_shape(&d.shape)),
                        found: format!("shape {}", format_real_shape(&r.shape)),
                    });
                    break;
                }
            }
        }
    }
    for r in real {
        if !declared.iter().any(|d| d.name == r.name) {
            out.push(Violation {
                side,
                tensor: r.name.clone(),
                expected: "only the tensors the manifest declares".into(),
                found: format!(
                    "an undeclared graph {side} ({} {})",
                    r.dtype_text,
                    format_real_shape(&r.shape)
                ),
            });
        }
    }
    out
}

fn summarize_names(names: &[&str]) -> String {
    if names.len() <= 6 {
        format!("[{}]", names.join(", "))
    } else {
        format!("[{}, … {} in all]", names[..6].join(", "), names.len())
    }
}

pub fn format_shape(shape: &[Dim]) -> String {
    format!(
        "[{}]",
        shape
            .iter()
            .map(|d| d.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    )
}

pub fn format_real_shape(shape: &[i64]) -> String {
    format!(
        "[{}]",
        shape
            .iter()
            .map(|d| if *d < 0 {
                "?".to_string()
            } else {
                d.to_string()
            })
            .collect::<Vec<_>>()
            .join(", ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(name: &str, dtype: DType, shape: &[Dim]) -> TensorSpec {
        TensorSpec {
            name: name.into(),
            dtype,
            shape: shape.to_vec(),
        }
    }

    fn sym(s: &str) -> Dim {
        Dim::Symbol(s.into())
    }

    #[test]
    fn vision_contract_accepts_declared_tokens_and_rejects_wrong_rank() {
        let c = role_contract("vision").unwrap();
        let ok = check_role(
            c,
            &[t(
                "pixel_values",
                F32,
                &[sym("batch"), Dim::Fixed(3), Dim::Fixed(8), Dim::Fixed(8)],
            )],
            &[t(
                "tokens",
                F32,
                &[sym("batch"), Dim::Fixed(4), Dim::Fixed(16)],
            )],
        );
        assert!(ok.is_empty(), "{ok:?}");
        let bad = check_role(
            c,
            &[t("pixel_values", F32, &[sym("batch"), Dim::Fixed(3)])],
            &[t(
                "tokens",
                I64,
                &[sym("batch"), Dim::Fixed(4), Dim::Fixed(16)],
            )],
        );
        assert_eq!(bad.len(), 2);
        assert_eq!(bad[0].tensor, "pixel_values");
        assert!(bad[0].expected.contains("rank 4"));
        assert_eq!(bad[1].found, "dtype int64");
    }

    #[test]
    fn decoder_layers_must_be_numbered_without_gaps() {
        let c = role_contract("decoder").unwrap();
        let kv = |n: &str| t(n, F32, &[sym("b"), Dim::Fixed(1), sym("p"), Dim::Fixed(4)]);
        let inputs = vec![
            t("input_ids", I64, &[sym("b"), sym("s")]),
            t("attention_mask", I64, &[sym("b"), sym("t")]),
            kv("past_key_values.0.key"),
            kv("past_key_values.0.value"),
            kv("past_key_values.2.key"),
            kv("past_key_values.1.value"),
        ];
        let outputs = vec![
            t("logits", F32, &[sym("b"), sym("s"), Dim::Fixed(10)]),
            kv("present.0.key"),
            kv("present.0.value"),
        ];
        let v = check_role(c, &inputs, &outputs);
        assert_eq!(v.len(), 1, "{v:?}");
        assert_eq!(v[0].tensor, "past_key_values.2.key");
        assert_eq!(v[0].found, "layer 2");
    }

    #[test]
    fn graph_check_reports_renamed_and_resized_tensors() {
        let declared = vec![t(
            "pixel_values",
            F32,
            &[sym("batch"), Dim::Fixed(3), Dim::Fixed(8), Dim::Fixed(8)],
        )];
        let real = vec![GraphTensor {
            name: "pixels".into(),
            dtype: Some(F32),
            dtype_text: "float32".into(),
            shape: vec![-1, 3, 8, 8],
        }];
        let v = check_graph("input", &declared, &real);
        assert_eq!(v.len(), 2);
        assert_eq!(v[0].tensor, "pixel_values");
        assert!(v[0].found.contains("[pixels]"));
        assert_eq!(v[1].tensor, "pixels");

        let real = vec![GraphTensor {
            name: "pixel_values".into(),
            dtype: Some(F32),
            dtype_text: "float32".into(),
            shape: vec![-1, 3, 16, 8],
        }];
        let v = check_graph("input", &declared, &real);
        assert_eq!(v.len(), 1);
        assert!(v[0].expected.contains("axis 2 = 8"), "{}", v[0]);
        assert_eq!(v[0].found, "shape [?, 3, 16, 8]");
    }
}
