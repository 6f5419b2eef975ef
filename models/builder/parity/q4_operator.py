"""A one-layer bundle for testing aeronav's Q4_1 operator (``ai.aeronav.MatMulQ4_1``) through ONNX Runtime.

    python models/builder/parity/q4_operator.py --out DIR

Writes, from seeded random Q4_1 blocks (K = 96, N = 40), in the role whose contract is one f32
tensor in and one out (``projector``: features [1, rows, 96] -> embeddings [1, rows, 40]):
- the role's graph: one ``MatMulQ4_1`` node, its codes and scales laid out as
  ``smollm.AeronavQ41Linear`` lays out a decoder's;
- its variant ``bad_scales``: the same node whose ``scale_min`` has one block too few, which the
  operator must refuse by name;
- ``x.npy`` (3 rows) and ``y.npy``: the product computed in float64 from the blocks' definition
  w = d * q + m, stored as float32.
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
from builder.smollm import AeronavQ41Linear  # noqa: E402

K, N, ROWS = 96, 40, 3


def layer_graph(codes: np.ndarray, scale_min: np.ndarray) -> onnx.ModelProto:
    g = GraphBuilder("q4_linear")
    g.input("features", "float32", [1, "rows", K])
    g.op(AeronavQ41Linear.OPERATOR, ["features", g.weight("codes", codes), g.weight("scale_min", scale_min)],
         name="q4_linear", domain=AeronavQ41Linear.DOMAIN, out="embeddings")
    g.outputs.append(onnx.helper.make_tensor_value_info("embeddings", onnx.TensorProto.FLOAT, [1, "rows", N]))
    return g.model(extra_opsets={AeronavQ41Linear.DOMAIN: 1}, doc="aeronav Q4_1 operator probe")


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
    np.save(out / "x.npy", x)
    np.save(out / "y.npy", (x.astype(np.float64) @ weight.T).astype(np.float32))

    manifest = mf.new_manifest("q4-operator", "One aeronav Q4_1 layer; for tests only.", out)
    for variant, sm in [(None, scale_min), ("bad_scales", scale_min[:, 1:])]:
        model = layer_graph(codes, np.ascontiguousarray(sm))
        path = out / f"q4_linear{'_' + variant if variant else ''}.onnx"
        onnx.save(model, path)
        mf.add_graph(manifest, "projector", path, [value_info_spec(v) for v in model.graph.input],
                     [value_info_spec(v) for v in model.graph.output], variant=variant, check_graph=False)
    mf.write_manifest(out, manifest)
    print(f"q4 operator bundle written to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
