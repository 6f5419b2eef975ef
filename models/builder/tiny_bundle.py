"""Builds the tiny test bundle: random-weight ONNX graphs with the same role contracts as the default
bundle, deterministic from a seed, small enough that unit tests run them through the real ONNX Runtime
in milliseconds.

    python models/builder/tiny_bundle.py --out models/tiny [--seed 7]

The graphs are real computations of the right kind (convolutional tokeniser, masked cross-attention,
query-token fusion, linear heads) so tests can check that inputs actually reach outputs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import onnx

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from builder.onnx_graph import GraphBuilder, value_info_spec  # noqa: E402

DIM = 16          # model width of the tiny bundle
VISION_DIM = 24   # channels of the tiny vision grid
IMAGE = 32        # input side of the tiny vision graph
PATCH = 8         # 32 / 8 = 4 × 4 = 16 tokens
QUERIES = 5       # act tokens: horizontal, vertical, stop, progress, ask
MAX_STEPS = 64    # temporal embedding table size
ACTION_VOCAB = 9  # STOP, FORWARD, LEFT, RIGHT, UP, DOWN, UP×4, DOWN×4, FORWARD×2


class Weights:
    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)

    def normal(self, *shape, scale=None):
        fan_in = shape[0] if len(shape) > 1 else 1
        scale = scale if scale is not None else 1.0 / np.sqrt(max(fan_in, 1))
        return (self.rng.standard_normal(shape) * scale).astype(np.float32)


def linear(g: GraphBuilder, w: Weights, x: str, n_in: int, n_out: int, name: str) -> str:
    y = g.op("MatMul", [x, g.weight(f"{name}.weight", w.normal(n_in, n_out))], name=f"{name}.matmul")
    return g.op("Add", [y, g.weight(f"{name}.bias", w.normal(n_out, scale=0.1))], name=f"{name}.bias_add")


def vision(w: Weights) -> onnx.ModelProto:
    g = GraphBuilder("tiny_vision")
    x = g.input("pixel_values", "float32", ["batch", 3, IMAGE, IMAGE])
    conv = g.op("Conv", [x, g.weight("patch.weight", w.normal(VISION_DIM, 3, PATCH, PATCH, scale=0.05)),
                         g.weight("patch.bias", w.normal(VISION_DIM, scale=0.1))],
                name="patch", kernel_shape=[PATCH, PATCH], strides=[PATCH, PATCH])
    act = g.op("Relu", [conv])
    grid = IMAGE // PATCH
    flat = g.op("Reshape", [act, g.const([0, VISION_DIM, grid * grid])])
    tokens = g.op("Transpose", [flat], perm=[0, 2, 1])
    g.output(tokens, "tokens", "float32", ["batch", grid * grid, VISION_DIM])
    return g.model(doc="tiny vision: 8×8 patches → 16 tokens of width 24")


def projector(w: Weights) -> onnx.ModelProto:
    g = GraphBuilder("tiny_projector")
    x = g.input("features", "float32", ["batch", "tokens", VISION_DIM])
    h = g.op("Relu", [linear(g, w, x, VISION_DIM, DIM, "fc1")])
    g.output(linear(g, w, h, DIM, DIM, "fc2"), "embeddings", "float32", ["batch", "tokens", DIM])
    return g.model()


def masked_bias(g: GraphBuilder, mask: str) -> str:
    """(1 − mask) · −1e9, so masked keys get no attention weight."""
    inv = g.op("Sub", [g.const(1.0, np.float32), mask])
    return g.op("Mul", [inv, g.const(-1e9, np.float32)])


def sta(w: Weights) -> onnx.ModelProto:
    """Per past step: query tokens attend, per radius, to the map cells cropped around the step's
    waypoint; h = attention + query + temporal embedding; the three radii are concatenated."""
    g = GraphBuilder("tiny_sta")
    q = g.input("query", "float32", ["steps", "n_tau", DIM])
    ctx = g.input("context", "float32", ["steps", "scales", "cells", DIM])
    mask = g.input("context_mask", "float32", ["steps", "scales", "cells"])
    step = g.input("step_index", "int64", ["steps", 1])
    qp = linear(g, w, q, DIM, DIM, "q_proj")
    k = linear(g, w, ctx, DIM, DIM, "k_proj")
    v = linear(g, w, ctx, DIM, DIM, "v_proj")
    q4 = g.op("Unsqueeze", [qp, g.const([1])])                          # [S,1,Nq,D]
    kt = g.op("Transpose", [k], perm=[0, 1, 3, 2])                      # [S,3,D,K]
    scores = g.op("Mul", [g.op("MatMul", [q4, kt]), g.const(1.0 / np.sqrt(DIM), np.float32)])
    bias = g.op("Unsqueeze", [masked_bias(g, mask), g.const([2])])     # [S,3,1,K]
    attn = g.op("Softmax", [g.op("Add", [scores, bias])], axis=-1)
    mixed = g.op("MatMul", [attn, v])                                   # [S,3,Nq,D]
    temb = g.op("Gather", [g.weight("temporal.weight", w.normal(MAX_STEPS, DIM, scale=0.1)), step])  # [S,1,D]
    temb4 = g.op("Unsqueeze", [temb, g.const([1])])                     # [S,1,1,D]
    h = g.op("Add", [g.op("Add", [mixed, g.op("Unsqueeze", [q, g.const([1])])]), temb4])
    out = g.op("Reshape", [h, g.const([0, -1, DIM])])
    g.output(out, "history", "float32", ["steps", "history_tokens", DIM])
    return g.model()


def text_encoder(w: Weights, vocab: int) -> onnx.ModelProto:
    g = GraphBuilder("tiny_text_encoder")
    ids = g.input("input_ids", "int64", ["batch", "seq"])
    mask = g.input("attention_mask", "int64", ["batch", "seq"])
    types = g.input("token_type_ids", "int64", ["batch", "seq"])
    emb = g.op("Gather", [g.weight("word.weight", w.normal(vocab, DIM, scale=0.5)), ids])
    temb = g.op("Gather", [g.weight("type.weight", w.normal(2, DIM, scale=0.1)), types])
    h = g.op("Tanh", [linear(g, w, g.op("Add", [emb, temb]), DIM, DIM, "mix")])
    m = g.op("Unsqueeze", [g.op("Cast", [mask], to=onnx.TensorProto.FLOAT), g.const([2])])
    g.output(g.op("Mul", [h, m]), "last_hidden_state", "float32", ["batch", "seq", DIM])
    return g.model()


def ones_like_tokens(g: GraphBuilder, x: str) -> str:
    """A [batch, tokens] mask of ones for an always-valid token stream."""
    shape = g.op("Slice", [g.op("Shape", [x]), g.const([0]), g.const([2])])
    return g.op("ConstantOfShape", [shape], value=onnx.helper.make_tensor("one", onnx.TensorProto.FLOAT, [1], [1.0]))


def policy(w: Weights) -> onnx.ModelProto:
    """Learned act queries attend over [view, map, history, dialogue] with their masks."""
    g = GraphBuilder("tiny_policy")
    view = g.input("view", "float32", ["batch", "view_tokens", DIM])
    mp = g.input("map", "float32", ["batch", "map_tokens", DIM])
    hist = g.input("history", "float32", ["batch", "history_tokens", DIM])
    hmask = g.input("history_mask", "float32", ["batch", "history_tokens"])
    dia = g.input("dialogue", "float32", ["batch", "dialogue_tokens", DIM])
    dmask = g.input("dialogue_mask", "float32", ["batch", "dialogue_tokens"])
    dproj = linear(g, w, dia, DIM, DIM, "dialogue_proj")
    keys = g.op("Concat", [view, mp, hist, dproj], axis=1)
    mask = g.op("Concat", [ones_like_tokens(g, view), ones_like_tokens(g, mp), hmask, dmask], axis=1)
    k = linear(g, w, keys, DIM, DIM, "k_proj")
    v = linear(g, w, keys, DIM, DIM, "v_proj")
    queries = g.weight("act_queries", w.normal(QUERIES, DIM, scale=0.5))
    scores = g.op("MatMul", [queries, g.op("Transpose", [k], perm=[0, 2, 1])])   # [B,Q,T]
    scores = g.op("Mul", [scores, g.const(1.0 / np.sqrt(DIM), np.float32)])
    bias = g.op("Unsqueeze", [masked_bias(g, mask), g.const([1])])
    attn = g.op("Softmax", [g.op("Add", [scores, bias])], axis=-1)
    mixed = g.op("Add", [g.op("MatMul", [attn, v]), queries])
    out = g.op("Tanh", [linear(g, w, mixed, DIM, DIM, "out")])
    g.output(out, "act", "float32", ["batch", QUERIES, DIM])
    return g.model()


def heads(w: Weights) -> onnx.ModelProto:
    g = GraphBuilder("tiny_heads")
    act = g.input("act", "float32", ["batch", QUERIES, DIM])

    def token(i: int) -> str:
        s = g.op("Slice", [act, g.const([i]), g.const([i + 1]), g.const([1])])
        return g.op("Squeeze", [s, g.const([1])])

    h, v, s, p, q = (token(i) for i in range(QUERIES))
    for name, src, n in [("horizontal", h, 2), ("vertical", v, 1), ("stop_logit", s, 1),
                         ("progress_logit", p, 1), ("ask_logit", q, 1), ("grid_logits", h, 81),
                         ("altitude_logits", v, 20), ("iou_progress_logit", p, 1)]:
        g.output(linear(g, w, src, DIM, n, name), name, "float32", ["batch", n])
    return g.model()


def masked_mean(g: GraphBuilder, x: str, mask: str) -> str:
    m = g.op("Unsqueeze", [mask, g.const([2])])
    total = g.op("ReduceSum", [g.op("Mul", [x, m]), g.const([1])], keepdims=0)
    count = g.op("Max", [g.op("ReduceSum", [m, g.const([1])], keepdims=0), g.const(1.0, np.float32)])
    return g.op("Div", [total, count])


def citynav_policy(w: Weights) -> onnx.ModelProto:
    g = GraphBuilder("tiny_citynav_policy")
    mp = g.input("map_tokens", "float32", ["batch", "map_tokens", DIM])
    view = g.input("view_tokens", "float32", ["batch", "view_tokens", DIM])
    hist = g.input("history_tokens", "float32", ["batch", "history_tokens", DIM])
    hmask = g.input("history_mask", "float32", ["batch", "history_tokens"])
    ins = g.input("instruction", "float32", ["batch", "instruction_tokens", DIM])
    imask = g.input("instruction_mask", "float32", ["batch", "instruction_tokens"])
    prev = g.input("prev_actions", "int64", ["batch", "prev"])
    pooled = [
        g.op("ReduceMean", [mp], axes=[1], keepdims=0),
        g.op("ReduceMean", [view], axes=[1], keepdims=0),
        masked_mean(g, hist, hmask),
        masked_mean(g, ins, imask),
        g.op("ReduceMean", [g.op("Gather", [g.weight("action.weight", w.normal(ACTION_VOCAB + 1, DIM, scale=0.5)), prev])],
             axes=[1], keepdims=0),
    ]
    x = g.op("Concat", pooled, axis=1)
    h = g.op("Relu", [linear(g, w, x, 5 * DIM, DIM, "fc1")])
    g.output(linear(g, w, h, DIM, ACTION_VOCAB, "fc2"), "action_logits", "float32", ["batch", ACTION_VOCAB])
    return g.model()


TEXT_WORDS = ("fly to the red blue green white roof building warehouse park pond lake road car tree "
              "north south east west left right past near over of a is at and turn go stop you".split())


def text_tokenizer() -> dict:
    """A WordPiece tokenizer.json in the BERT layout, with a tiny vocabulary."""
    specials = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]"]
    chars = list("abcdefghijklmnopqrstuvwxyz0123456789.,?!'")
    vocab = specials + TEXT_WORDS + chars + ["##" + c for c in chars]
    ids = {tok: i for i, tok in enumerate(dict.fromkeys(vocab))}
    return {
        "version": "1.0",
        "truncation": {"direction": "Right", "max_length": 128, "strategy": "LongestFirst", "stride": 0},
        "padding": None,
        "added_tokens": [{"id": ids[s], "content": s, "single_word": False, "lstrip": False, "rstrip": False,
                          "normalized": False, "special": True} for s in specials],
        "normalizer": {"type": "BertNormalizer", "clean_text": True, "handle_chinese_chars": True,
                       "strip_accents": None, "lowercase": True},
        "pre_tokenizer": {"type": "BertPreTokenizer"},
        "post_processor": {
            "type": "TemplateProcessing",
            "single": [{"SpecialToken": {"id": "[CLS]", "type_id": 0}}, {"Sequence": {"id": "A", "type_id": 0}},
                       {"SpecialToken": {"id": "[SEP]", "type_id": 0}}],
            "pair": [{"SpecialToken": {"id": "[CLS]", "type_id": 0}}, {"Sequence": {"id": "A", "type_id": 0}},
                     {"SpecialToken": {"id": "[SEP]", "type_id": 0}}, {"Sequence": {"id": "B", "type_id": 1}},
                     {"SpecialToken": {"id": "[SEP]", "type_id": 1}}],
            "special_tokens": {s: {"id": s, "ids": [ids[s]], "tokens": [s]} for s in ("[CLS]", "[SEP]")},
        },
        "decoder": {"type": "WordPiece", "prefix": "##", "cleanup": True},
        "model": {"type": "WordPiece", "unk_token": "[UNK]", "continuing_subword_prefix": "##",
                  "max_input_chars_per_word": 100, "vocab": ids},
    }


def graph_entry(bundle: Path, file: str, model: onnx.ModelProto, **extra) -> dict:
    onnx.checker.check_model(model)
    path = bundle / file
    onnx.save(model, path)
    entry = {"file": file, "sha256": sha256(path), "optimization_level": "all",
             "inputs": [value_info_spec(v) for v in model.graph.input],
             "outputs": [value_info_spec(v) for v in model.graph.output]}
    entry.update(extra)
    return entry


def sha256(path: Path) -> str:
    import hashlib
    return hashlib.sha256(path.read_bytes()).hexdigest()


def build(out: Path, seed: int) -> None:
    out.mkdir(parents=True, exist_ok=True)
    w = Weights(seed)
    tok = text_tokenizer()
    (out / "text_tokenizer.json").write_text(json.dumps(tok, indent=1, sort_keys=True))
    vocab = len(tok["model"]["vocab"])
    preprocess = {"width": IMAGE, "height": IMAGE, "mean": [127.0, 127.0, 127.0], "std": [128.0, 128.0, 128.0],
                  "resize_filter": "bilinear"}
    graphs = {
        "vision": graph_entry(out, "vision.onnx", vision(w), preprocess=preprocess),
        "projector": graph_entry(out, "projector.onnx", projector(w)),
        "sta": graph_entry(out, "sta.onnx", sta(w)),
        "text_encoder": graph_entry(out, "text_encoder.onnx", text_encoder(w, vocab)),
        "policy": graph_entry(out, "policy.onnx", policy(w)),
        "heads": graph_entry(out, "heads.onnx", heads(w)),
        "citynav_policy": graph_entry(out, "citynav_policy.onnx", citynav_policy(w)),
    }
    manifest = {
        "schema_version": 1,
        "name": "tiny",
        "description": f"Random-weight graphs with the default bundle's role contracts (seed {seed}); for tests only.",
        "graphs": graphs,
        "tokenizers": {"text": {"file": "text_tokenizer.json", "sha256": sha256(out / "text_tokenizer.json"),
                                "max_length": 128}},
        "plugins": {},
        "pipelines": {},
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    build(args.out, args.seed)
    print(f"tiny bundle written to {args.out}")


if __name__ == "__main__":
    main()
