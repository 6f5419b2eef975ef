"""A copy of a bundle whose manifest also offers twins of the 4-bit aeronav decoders that differ in
one kernel, for comparing the two in one process (`bench/src/bin/decoder_ab.rs`):

    $CACHE/venv/bin/python bench/python/attention_variants.py --bundle models/default --out /tmp/attention-ab
    cargo run --release -p aeronav-bench --bin decoder_ab -- --bundle /tmp/attention-ab \\
        --variants q4_aeronav_q8_gqa,q4_aeronav_q8,q4_aeronav_gqa,q4_aeronav

The copy hard-links the bundle's files (the manifest is a new file) and adds two variants built by
the builder's own `smollm.build_decoder` from the set-up's SmolLM2 GGUF:
- `--twin gqa` (the default): `q4_aeronav_gqa` and `q4_aeronav_q8_gqa`, with ONNX Runtime's
  com.microsoft.GroupQueryAttention instead of aeronav's ai.aeronav.CachedAttention
  (`attention_op="onnxruntime"`);
- `--twin unfused`: `q4_aeronav_unfused` and `q4_aeronav_q8_unfused`, whose feed-forwards split
  the gate-up product and apply SiLU and the product in nodes of their own instead of the
  operator's `epilogue="swiglu"` (`swiglu_epilogue=False`).
- `--twin unnormed`: `q4_aeronav_unnormed` and `q4_aeronav_q8_unnormed`, whose residual sums and
  RMS norms before the qkv and gate-up products are com.microsoft.SkipSimplifiedLayerNormalization
  nodes of their own instead of the operator's `prologue="skip_rms_norm"` (`norm_prologue=False`).
The same graphs otherwise, and the same weights (the twins share the bundle's data file's bytes).
"""

import argparse
import copy
import json
import os
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "models"))
from builder import manifest as mf  # noqa: E402
from builder import smollm, sources  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bundle", type=Path, default=Path("models/default"))
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--twin", choices=["gqa", "unfused", "reshaped", "unnormed"], default="gqa")
    args = parser.parse_args()
    import gguf
    import onnx

    manifest = json.loads((args.bundle / "manifest.json").read_text())
    base = manifest["variants"]["decoder"].get("q4_aeronav_q8")
    if base is None:
        sys.exit(f"{args.bundle / 'manifest.json'}: no decoder variant q4_aeronav_q8 to compare with")
    gguf_path = sources.extracted_dir(sources.SMOLLM2, sources.default_cache_dir()) / sources.SMOLLM2.members[0]
    if not gguf_path.exists():
        sys.exit(f"{gguf_path}: not found; run `bash models/setup.sh` first")

    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    for item in args.bundle.iterdir():
        if item.is_file() and item.name != "manifest.json":
            os.link(item, args.out / item.name)

    twin = args.twin
    kernels = {"gqa": {"attention_op": "onnxruntime"},
               "unfused": {"attention_op": "aeronav", "swiglu_epilogue": False},
               "reshaped": {"attention_op": "aeronav", "attention_rows": False},
               "unnormed": {"attention_op": "aeronav", "norm_prologue": False}}
    model, _ = smollm.build_decoder(gguf.GGUFReader(str(gguf_path)), quantised=True, attention="fused",
                                    q4_kernel="aeronav", **kernels[twin])
    smollm.save_with_external_data(model, args.out / f"decoder_q4_aeronav_{twin}.onnx", f"decoder_q4_aeronav_{twin}.onnx.data")
    q8 = onnx.load(str(args.out / f"decoder_q4_aeronav_{twin}.onnx"), load_external_data=False)
    smollm.set_q4_activations(q8, "q8_1")
    onnx.save_model(q8, str(args.out / f"decoder_q4_aeronav_q8_{twin}.onnx"))

    data = [{"file": f"decoder_q4_aeronav_{twin}.onnx.data",
             "sha256": mf.sha256_file(args.out / f"decoder_q4_aeronav_{twin}.onnx.data")}]
    names = (f"q4_aeronav_{twin}", f"q4_aeronav_q8_{twin}")
    for name in names:
        variant = copy.deepcopy(base)
        variant["file"] = f"decoder_{name}.onnx"
        variant["sha256"] = mf.sha256_file(args.out / variant["file"])
        variant["data_files"] = data
        manifest["variants"]["decoder"][name] = variant
    (args.out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    print(f"{args.out}: decoder variants {' and '.join(names)} added")
    return 0


if __name__ == "__main__":
    sys.exit(main())
