"""The trainable graphs of a bundle — projector, STA cross-attention, fusion policy, heads and the
CityNav policy — built at any width with the role contracts the runtime checks.

The tiny test bundle uses them with random weights at width 16. The default bundle carries them
untrained (random, seeded) until the training tooling replaces them with trained weights; either
way they run through the real pipelines.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import onnx

from builder.onnx_graph import GraphBuilder


@dataclass(frozen=True)
class Dims:
    model: int          # width of the fused token space
    vision: int         # width of the vision graph's tokens
    text: int           # width of the text encoder's states
    queries: int = 5    # act tokens: horizontal, vertical, stop, progress, ask
    max_steps: int = 512  # temporal embedding table (step indices are clamped by the runtime)
    action_vocab: int = 9  # STOP, FORWARD, LEFT, RIGHT, UP, DOWN, UP×4, DOWN×4, FORWARD×2


class Weights:
    """Seeded weight initialiser (scaled normal), so rebuilding gives the same bytes."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)

    def normal(self, *shape, scale=None):
        fan_in = shape[0] if len(shape) > 1 else 1
        scale = scale if scale is not None else 1.0 / np.sqrt(max(fan_in, 1))
        return (self.rng.standard_normal(shape) * scale).astype(np.float32)


def linear(g: GraphBuilder, w: Weights, x: str, n_in: int, n_out: int, name: str) -> str:
    y = g.op("MatMul", [x, g.weight(f"{name}.weight", w.normal(n_in, n_out))], name=f"{name}.matmul")
    return g.op("Add", [y, g.weight(f"{name}.bias", w.normal(n_out, scale=0.1))], name=f"{name}.bias_add")


def masked_bias(g: GraphBuilder, mask: str) -> str:
    """(1 − mask) · −1e9, so masked keys get no attention weight."""
    inv = g.op("Sub", [g.const(1.0, np.float32), mask])
    return g.op("Mul", [inv, g.const(-1e9, np.float32)])


def projector(w: Weights, d: Dims) -> onnx.ModelProto:
    g = GraphBuilder("projector")
    x = g.input("features", "float32", ["batch", "tokens", d.vision])
    h = g.op("Relu", [linear(g, w, x, d.vision, d.model, "fc1")])
    g.output(linear(g, w, h, d.model, d.model, "fc2"), "embeddings", "float32", ["batch", "tokens", d.model])
    return g.model()


def sta(w: Weights, d: Dims) -> onnx.ModelProto:
    """Per past step: its pooled view tokens attend, per radius, to the map cells cropped around the
    step's waypoint; h = attention + query + temporal embedding; the radii are concatenated.

    The cells of every radius come as one gather (`context`, the largest radius's cells ordered by
    distance) and each radius selects its own with a row of `context_mask` — the layout of the sta
    plugin's `crop_tokens` / `crop_mask`."""
    g = GraphBuilder("sta")
    q = g.input("query", "float32", ["steps", "n_tau", d.model])
    ctx = g.input("context", "float32", ["steps", "cells", d.model])
    mask = g.input("context_mask", "float32", ["steps", "radii", "cells"])
    step = g.input("step_index", "int64", ["steps", 1])
    qp = linear(g, w, q, d.model, d.model, "q_proj")
    k = linear(g, w, ctx, d.model, d.model, "k_proj")
    v = linear(g, w, ctx, d.model, d.model, "v_proj")
    q4 = g.op("Unsqueeze", [qp, g.const([1])])                          # [S,1,Nq,D]
    kt = g.op("Unsqueeze", [g.op("Transpose", [k], perm=[0, 2, 1]), g.const([1])])  # [S,1,D,K]
    scores = g.op("Mul", [g.op("MatMul", [q4, kt]), g.const(1.0 / np.sqrt(d.model), np.float32)])  # [S,1,Nq,K]
    bias = g.op("Unsqueeze", [masked_bias(g, mask), g.const([2])])     # [S,R,1,K]
    attn = g.op("Softmax", [g.op("Add", [scores, bias])], axis=-1)     # [S,R,Nq,K]
    mixed = g.op("MatMul", [attn, g.op("Unsqueeze", [v, g.const([1])])])  # [S,R,Nq,D]
    table = g.weight("temporal.weight", w.normal(d.max_steps, d.model, scale=0.1))
    temb = g.op("Unsqueeze", [g.op("Gather", [table, step]), g.const([1])])  # [S,1,1,D]
    h = g.op("Add", [g.op("Add", [mixed, g.op("Unsqueeze", [q, g.const([1])])]), temb])
    out = g.op("Reshape", [h, g.const([0, -1, d.model])])
    g.output(out, "history", "float32", ["steps", "history_tokens", d.model])
    return g.model()


def ones_like_tokens(g: GraphBuilder, x: str) -> str:
    """A [batch, tokens] mask of ones for an always-valid token stream."""
    shape = g.op("Slice", [g.op("Shape", [x]), g.const([0]), g.const([2])])
    return g.op("ConstantOfShape", [shape], value=onnx.helper.make_tensor("one", onnx.TensorProto.FLOAT, [1], [1.0]))


def policy(w: Weights, d: Dims) -> onnx.ModelProto:
    """Learned act queries attend over [view, map, history, dialogue] with their masks."""
    g = GraphBuilder("policy")
    view = g.input("view", "float32", ["batch", "view_tokens", d.model])
    mp = g.input("map", "float32", ["batch", "map_tokens", d.model])
    hist = g.input("history", "float32", ["batch", "history_tokens", d.model])
    hmask = g.input("history_mask", "float32", ["batch", "history_tokens"])
    dia = g.input("dialogue", "float32", ["batch", "dialogue_tokens", d.text])
    dmask = g.input("dialogue_mask", "float32", ["batch", "dialogue_tokens"])
    dproj = linear(g, w, dia, d.text, d.model, "dialogue_proj")
    keys = g.op("Concat", [view, mp, hist, dproj], axis=1)
    mask = g.op("Concat", [ones_like_tokens(g, view), ones_like_tokens(g, mp), hmask, dmask], axis=1)
    k = linear(g, w, keys, d.model, d.model, "k_proj")
    v = linear(g, w, keys, d.model, d.model, "v_proj")
    queries = g.weight("act_queries", w.normal(d.queries, d.model, scale=0.5))
    scores = g.op("MatMul", [queries, g.op("Transpose", [k], perm=[0, 2, 1])])   # [B,Q,T]
    scores = g.op("Mul", [scores, g.const(1.0 / np.sqrt(d.model), np.float32)])
    bias = g.op("Unsqueeze", [masked_bias(g, mask), g.const([1])])
    attn = g.op("Softmax", [g.op("Add", [scores, bias])], axis=-1)
    mixed = g.op("Add", [g.op("MatMul", [attn, v]), queries])
    out = g.op("Tanh", [linear(g, w, mixed, d.model, d.model, "out")])
    g.output(out, "act", "float32", ["batch", d.queries, d.model])
    return g.model()


HEAD_OUTPUTS = (  # name, act token, width
    ("horizontal", 0, 2), ("vertical", 1, 1), ("stop_logit", 2, 1), ("progress_logit", 3, 1),
    ("ask_logit", 4, 1), ("grid_logits", 0, 81), ("altitude_logits", 1, 20), ("iou_progress_logit", 3, 1),
)


def heads(w: Weights, d: Dims) -> onnx.ModelProto:
    g = GraphBuilder("heads")
    act = g.input("act", "float32", ["batch", d.queries, d.model])
    tokens = []
    for i in range(d.queries):
        s = g.op("Slice", [act, g.const([i]), g.const([i + 1]), g.const([1])])
        tokens.append(g.op("Squeeze", [s, g.const([1])]))
    for name, i, n in HEAD_OUTPUTS:
        g.output(linear(g, w, tokens[i], d.model, n, name), name, "float32", ["batch", n])
    return g.model()


def masked_mean(g: GraphBuilder, x: str, mask: str) -> str:
    m = g.op("Unsqueeze", [mask, g.const([2])])
    total = g.op("ReduceSum", [g.op("Mul", [x, m]), g.const([1])], keepdims=0)
    count = g.op("Max", [g.op("ReduceSum", [m, g.const([1])], keepdims=0), g.const(1.0, np.float32)])
    return g.op("Div", [total, count])


def citynav_policy(w: Weights, d: Dims) -> onnx.ModelProto:
    g = GraphBuilder("citynav_policy")
    mp = g.input("map_tokens", "float32", ["batch", "map_tokens", d.model])
    view = g.input("view_tokens", "float32", ["batch", "view_tokens", d.model])
    hist = g.input("history_tokens", "float32", ["batch", "history_tokens", d.model])
    hmask = g.input("history_mask", "float32", ["batch", "history_tokens"])
    ins = g.input("instruction", "float32", ["batch", "instruction_tokens", d.text])
    imask = g.input("instruction_mask", "float32", ["batch", "instruction_tokens"])
    prev = g.input("prev_actions", "int64", ["batch", "prev"])
    actions = g.weight("action.weight", w.normal(d.action_vocab + 1, d.model, scale=0.5))
    pooled = [
        g.op("ReduceMean", [mp], axes=[1], keepdims=0),
        g.op("ReduceMean", [view], axes=[1], keepdims=0),
        masked_mean(g, hist, hmask),
        linear(g, w, masked_mean(g, ins, imask), d.text, d.model, "instruction_proj"),
        g.op("ReduceMean", [g.op("Gather", [actions, prev])], axes=[1], keepdims=0),
    ]
    x = g.op("Concat", pooled, axis=1)
    h = g.op("Relu", [linear(g, w, x, 5 * d.model, d.model, "fc1")])
    g.output(linear(g, w, h, d.model, d.action_vocab, "fc2"), "action_logits", "float32", ["batch", d.action_vocab])
    return g.model()


GRAPHS = (("projector", projector), ("sta", sta), ("policy", policy), ("heads", heads),
          ("citynav_policy", citynav_policy))
