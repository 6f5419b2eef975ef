"""A one-layer bundle for testing aeronav's GGUF block operators (``ai.aeronav.MatMulQ4_1`` and
``ai.aeronav.MatMulQ8_0``) through ONNX Runtime.

    python models/builder/parity/gguf_operators.py --out DIR

Writes, from seeded random blocks (K = 96, N = 40), in the role whose contract is one f32 tensor
in and one out (``projector``: features [1, rows, 96] -> embeddings [1, rows, 40]):
- the role's graph: one ``MatMulQ4_1`` node, its codes and scales laid out as
  ``smollm.AeronavQ41Linear`` lays out a decoder's;
- its variant ``bad_scales``: the same node whose ``scale_min`` has one block too few, which the
  operator must refuse by name;
- its variant ``q8_1``: the ``MatMulQ4_1`` node with ``activations="q8_1"``, and
  ``bad_activations``: the same with an attribute value the operator must refuse by name;
- its variant ``q8_0``: one ``MatMulQ8_0`` node, laid out as ``smollm.AeronavQ80Embedding`` lays
  out the decoder's output layer, and ``bad_q8_0_scales``: the same with one block of scales too few;
- its variant ``swiglu``: a ``MatMulQ4_1`` node with ``epilogue="swiglu"`` over 80 rows (the
  layer's 40 as the gate half, 40 more as the up half), so its output has 40 columns as well;
  ``swiglu_q8_1``: the same with ``activations="q8_1"``; ``bad_epilogue``: an epilogue the operator
  must refuse by name; ``swiglu_odd_rows``: the swiglu node over 79 rows, which it must refuse when
  it runs;
- its variants ``norm_reference`` and ``norm_prologue``: ONNX Runtime's
  com.microsoft.SkipSimplifiedLayerNormalization of the rows and a skip (the rows times a seeded
  vector) before the ``MatMulQ4_1`` node, and the same node with ``prologue="skip_rms_norm"``
  instead; each adds to the products a second layer's over the norm's sum, so that both of the
  prologue's outputs are compared. ``norm_reference_q8_1`` and ``norm_prologue_q8_1`` are the
  same with ``activations="q8_1"``; ``norm_prologue_no_sum`` and ``norm_reference_no_sum`` have the
  products alone (the prologue's node without its ``sum`` output). ``bad_gamma``: the prologue
  with a ``gamma`` one value short, which the operator must refuse by name when it runs;
  ``bad_prologue``: a prologue it must refuse by name when the graph loads; ``stray_skip``: the
  prologue's node without its ``prologue`` attribute, whose ``skip``, ``gamma`` and ``sum`` it must
  refuse when the graph loads;
- ``x.npy`` (3 rows), ``y.npy``, ``y_q8_1.npy`` and ``y_q8_0.npy``: the products computed in
  float64 from the blocks' definitions w = d * q + m and w = d * q (for ``q8_1``, of the rows as
  ``smollm.q8_1_round_trip`` rounds them), stored as float32; ``y_swiglu.npy`` and
  ``y_swiglu_q8_1.npy``: silu(gate) * up of the two halves' float64 products.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import onnx

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from builder import manifest as mf  # noqa: E402
from builder.onnx_graph import GraphBuilder, value_info_spec  # noqa: E402
from builder.smollm import AeronavQ41Linear, AeronavQ80Embedding, q8_1_round_trip  # noqa: E402

K, N, ROWS = 96, 40, 3


def layer_graph(operator: str, codes: np.ndarray, scales: np.ndarray, activations: str | None,
                epilogue: str | None = None) -> onnx.ModelProto:
    g = GraphBuilder("block_linear")
    g.input("features", "float32", [1, "rows", K])
    attributes = {} if activations is None else {"activations": activations}
    if epilogue is not None:
        attributes["epilogue"] = epilogue
    g.op(operator, ["features", g.weight("codes", codes), g.weight("scales", scales)],
         name="block_linear", domain=AeronavQ41Linear.DOMAIN, out="embeddings", **attributes)
    g.outputs.append(onnx.helper.make_tensor_value_info("embeddings", onnx.TensorProto.FLOAT, [1, "rows", N]))
    return g.model(extra_opsets={AeronavQ41Linear.DOMAIN: 1}, doc=f"aeronav {operator} probe")


EPSILON = 1e-5


def norm_graph(codes: np.ndarray, scales: np.ndarray, scale: np.ndarray, gamma: np.ndarray, activations: str | None,
               prologue: str | None, with_sum: bool = True) -> onnx.ModelProto:
    """The layer over rms_norm(features + skip) * gamma, with skip = features * scale: through
    SkipSimplifiedLayerNormalization (``prologue=None``) or the operator's ``prologue`` (``"none"``:
    the prologue's inputs and output without the attribute). With ``with_sum`` a second layer's
    products over the sum are added to the output."""
    g = GraphBuilder("normed_block_linear")
    g.input("features", "float32", [1, "rows", K])
    attributes = {} if activations is None else {"activations": activations}
    skip = g.op("Mul", ["features", g.weight("skip_scale", scale)], name="skip")
    gamma_name = g.weight("gamma", gamma)
    layer = [g.weight("codes", codes), g.weight("scales", scales)]
    if prologue is None:
        normed, _, _, total = g.op("SkipSimplifiedLayerNormalization", ["features", skip, gamma_name],
                                   name="norm", domain="com.microsoft", outputs=4,
                                   out=["normed", "", "", "sum"], epsilon=EPSILON)
        y = g.op(AeronavQ41Linear.OPERATOR, [normed, *layer], name="block_linear", domain=AeronavQ41Linear.DOMAIN,
                 **attributes)
    elif with_sum:
        if prologue != "none":
            attributes.update(prologue=prologue, epsilon=EPSILON)
        y, total = g.op(AeronavQ41Linear.OPERATOR, ["features", *layer, skip, gamma_name], name="block_linear",
                        domain=AeronavQ41Linear.DOMAIN, outputs=2, out=["y", "sum"], **attributes)
    else:
        y = g.op(AeronavQ41Linear.OPERATOR, ["features", *layer, skip, gamma_name], name="block_linear",
                 domain=AeronavQ41Linear.DOMAIN, prologue=prologue, epsilon=EPSILON, **attributes)
    if with_sum:
        of_sum = g.op(AeronavQ41Linear.OPERATOR, [total, *layer], name="sum_linear", domain=AeronavQ41Linear.DOMAIN)
        g.op("Add", [y, of_sum], name="both", out="embeddings")
    else:
        g.op("Identity", [y], name="products", out="embeddings")
    g.outputs.append(onnx.helper.make_tensor_value_info("embeddings", onnx.TensorProto.FLOAT, [1, "rows", N]))
    return g.model(extra_opsets={AeronavQ41Linear.DOMAIN: 1, "com.microsoft": 1}, doc="aeronav MatMulQ4_1 prologue probe")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(14)
    blocks = K // AeronavQ41Linear.BLOCK
    q = rng.integers(0, 16, size=(N, blocks, AeronavQ41Linear.BLOCK), dtype=np.uint8)
    d = rng.uniform(0.001, 0.05, size=(N, blocks)).astype(np.float32)
    m = rng.uniform(-0.4, 0.1, size=(N, blocks)).astype(np.float32)
    half = AeronavQ41Linear.BLOCK // 2
    codes = (q[..., :half] | (q[..., half:] << 4)).astype(np.uint8)
    scale_min = np.stack([d, m], axis=-1)
    x = rng.standard_normal((ROWS, K)).astype(np.float32)
    weight = (d[..., None].astype(np.float64) * q + m[..., None]).reshape(N, K)
    q8 = rng.integers(-128, 128, size=(N, blocks, AeronavQ41Linear.BLOCK), dtype=np.int8)
    q8_d = rng.uniform(0.001, 0.05, size=(N, blocks)).astype(np.float32)
    q8_weight = (q8_d[..., None].astype(np.float64) * q8).reshape(N, K)
    np.save(out / "x.npy", x)
    np.save(out / "y.npy", (x.astype(np.float64) @ weight.T).astype(np.float32))
    np.save(out / "y_q8_1.npy", (q8_1_round_trip(x).astype(np.float64) @ weight.T).astype(np.float32))
    np.save(out / "y_q8_0.npy", (x.astype(np.float64) @ q8_weight.T).astype(np.float32))
    # The up half: 40 more Q4_1 rows.
    q_up = rng.integers(0, 16, size=(N, blocks, AeronavQ41Linear.BLOCK), dtype=np.uint8)
    d_up = rng.uniform(0.001, 0.05, size=(N, blocks)).astype(np.float32)
    m_up = rng.uniform(-0.4, 0.1, size=(N, blocks)).astype(np.float32)
    up_weight = (d_up[..., None].astype(np.float64) * q_up + m_up[..., None]).reshape(N, K)
    gate_up_codes = np.concatenate([codes, (q_up[..., :half] | (q_up[..., half:] << 4)).astype(np.uint8)])
    gate_up_scale_min = np.concatenate([scale_min, np.stack([d_up, m_up], axis=-1)])

    def swiglu(rows: np.ndarray) -> np.ndarray:
        gate, up = rows.astype(np.float64) @ weight.T, rows.astype(np.float64) @ up_weight.T
        return (gate / (1.0 + np.exp(-gate)) * up).astype(np.float32)

    np.save(out / "y_swiglu.npy", swiglu(x))
    np.save(out / "y_swiglu_q8_1.npy", swiglu(q8_1_round_trip(x)))

    manifest = mf.new_manifest("gguf-operators", "One aeronav GGUF block layer; for tests only.", out)
    q4_op, q8_op = AeronavQ41Linear.OPERATOR, AeronavQ80Embedding.OPERATOR
    for variant, operator, c, sm, activations, epilogue in [
        (None, q4_op, codes, scale_min, None, None), ("bad_scales", q4_op, codes, scale_min[:, 1:], None, None),
        ("q8_1", q4_op, codes, scale_min, "q8_1", None), ("bad_activations", q4_op, codes, scale_min, "int8", None),
        ("q8_0", q8_op, q8, q8_d, None, None), ("bad_q8_0_scales", q8_op, q8, q8_d[:, 1:], None, None),
        ("swiglu", q4_op, gate_up_codes, gate_up_scale_min, None, "swiglu"),
        ("swiglu_q8_1", q4_op, gate_up_codes, gate_up_scale_min, "q8_1", "swiglu"),
        ("bad_epilogue", q4_op, gate_up_codes, gate_up_scale_min, None, "gelu"),
        ("swiglu_odd_rows", q4_op, gate_up_codes[:-1], gate_up_scale_min[:-1], None, "swiglu"),
    ]:
        model = layer_graph(operator, c, np.ascontiguousarray(sm), activations, epilogue)
        path = out / f"block_linear{'_' + variant if variant else ''}.onnx"
        onnx.save(model, path)
        mf.add_graph(manifest, "projector", path, [value_info_spec(v) for v in model.graph.input],
                     [value_info_spec(v) for v in model.graph.output], variant=variant, check_graph=False)
    skip_scale = rng.uniform(-1.5, 1.5, size=K).astype(np.float32)
    gamma = rng.uniform(0.2, 3.0, size=K).astype(np.float32)
    for variant, activations, prologue, g, with_sum in [
        ("norm_reference", None, None, gamma, True), ("norm_prologue", None, "skip_rms_norm", gamma, True),
        ("norm_reference_q8_1", "q8_1", None, gamma, True), ("norm_prologue_q8_1", "q8_1", "skip_rms_norm", gamma, True),
        ("norm_reference_no_sum", None, None, gamma, False),
        ("norm_prologue_no_sum", None, "skip_rms_norm", gamma, False),
        ("bad_gamma", None, "skip_rms_norm", gamma[1:], True), ("bad_prologue", None, "layer_norm", gamma, True),
        ("stray_skip", None, "none", gamma, True),
    ]:
        model = norm_graph(codes, scale_min, skip_scale, g, activations, prologue, with_sum)
        path = out / f"block_linear_{variant}.onnx"
        onnx.save(model, path)
        mf.add_graph(manifest, "projector", path, [value_info_spec(v) for v in model.graph.input],
                     [value_info_spec(v) for v in model.graph.output], variant=variant, check_graph=False)
    mf.write_manifest(out, manifest)
    print(f"q4 operator bundle written to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
