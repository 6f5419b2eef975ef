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

import onnx

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from builder import manifest as mf  # noqa: E402
from builder.navigator import add_navigator  # noqa: E402
from builder.onnx_graph import GraphBuilder, split_graph, value_info_spec  # noqa: E402
from builder.trainable import GRAPHS, Dims, Weights, linear  # noqa: E402

DIMS = Dims(model=16, vision=24, text=16, max_steps=64)
IMAGE = 32   # input side of the tiny vision graph
PATCH = 8    # 32 / 8 = 4 × 4 = 16 tokens


TINY_STEM_CUT = "patch_relu"  # the tiny vision graph's split (vision_stem, vision_trunk) after it


def vision(w: Weights) -> onnx.ModelProto:
    g = GraphBuilder("tiny_vision")
    x = g.input("pixel_values", "float32", ["batch", 3, IMAGE, IMAGE])
    conv = g.op("Conv", [x, g.weight("patch.weight", w.normal(DIMS.vision, 3, PATCH, PATCH, scale=0.05)),
                         g.weight("patch.bias", w.normal(DIMS.vision, scale=0.1))],
                name="patch", kernel_shape=[PATCH, PATCH], strides=[PATCH, PATCH])
    grid = IMAGE // PATCH
    flat = g.op("Reshape", [g.op("Relu", [conv], name=TINY_STEM_CUT), g.const([0, DIMS.vision, grid * grid])])
    tokens = g.op("Transpose", [flat], perm=[0, 2, 1])
    g.output(tokens, "tokens", "float32", ["batch", grid * grid, DIMS.vision])
    return g.model(doc="tiny vision: 8×8 patches → 16 tokens of width 24")


def text_encoder(w: Weights, vocab: int) -> onnx.ModelProto:
    g = GraphBuilder("tiny_text_encoder")
    ids = g.input("input_ids", "int64", ["batch", "seq"])
    mask = g.input("attention_mask", "int64", ["batch", "seq"])
    types = g.input("token_type_ids", "int64", ["batch", "seq"])
    emb = g.op("Gather", [g.weight("word.weight", w.normal(vocab, DIMS.text, scale=0.5)), ids])
    temb = g.op("Gather", [g.weight("type.weight", w.normal(2, DIMS.text, scale=0.1)), types])
    h = g.op("Tanh", [linear(g, w, g.op("Add", [emb, temb]), DIMS.text, DIMS.text, "mix")])
    m = g.op("Unsqueeze", [g.op("Cast", [mask], to=onnx.TensorProto.FLOAT), g.const([2])])
    g.output(g.op("Mul", [h, m]), "last_hidden_state", "float32", ["batch", "seq", DIMS.text])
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


def save_graph(manifest: dict, out: Path, role: str, model: onnx.ModelProto, **extra) -> None:
    onnx.checker.check_model(model)
    path = out / f"{role}.onnx"
    onnx.save(model, path)
    mf.add_graph(manifest, role, path,
                 inputs=[value_info_spec(v) for v in model.graph.input],
                 outputs=[value_info_spec(v) for v in model.graph.output], **extra)


def build(out: Path, seed: int) -> None:
    out.mkdir(parents=True, exist_ok=True)
    w = Weights(seed)
    manifest = mf.new_manifest(
        "tiny", f"Random-weight graphs with the default bundle's role contracts (seed {seed}); for tests only.", out)
    tok = text_tokenizer()
    (out / "text_tokenizer.json").write_text(json.dumps(tok, indent=1, sort_keys=True))
    preprocess = mf.image_preprocess(IMAGE, IMAGE, [127.0] * 3, [128.0] * 3)
    whole = vision(w)
    save_graph(manifest, out, "vision", whole, preprocess=preprocess)
    stem, trunk = split_graph(whole, TINY_STEM_CUT + "_out")
    save_graph(manifest, out, "vision_stem", stem, preprocess=preprocess)
    save_graph(manifest, out, "vision_trunk", trunk)
    save_graph(manifest, out, "text_encoder", text_encoder(w, len(tok["model"]["vocab"])))
    for role, make in GRAPHS:
        save_graph(manifest, out, role, make(w, DIMS))
    mf.add_tokenizer(manifest, "text", out / "text_tokenizer.json", max_length=128)
    add_navigator(manifest, tile_size=IMAGE, feature_cells=IMAGE // PATCH, max_temporal_index=DIMS.max_steps - 1)
    mf.write_manifest(out, manifest)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    build(args.out, args.seed)
    print(f"tiny bundle written to {args.out}")


if __name__ == "__main__":
    main()
