"""Deterministic inputs and Python onnxruntime outputs for every graph of a bundle, as .npy files.

    python models/builder/parity/dump_io.py --bundle models/default --out DIR [--seed 0]

For each graph of the manifest (every role and every variant) writes
    DIR/<role>[.<variant>]/inputs/<tensor>.npy, DIR/<role>[.<variant>]/outputs/<tensor>.npy
    DIR/<role>[.<variant>]/index.json   file name -> tensor name, dtype, shape (+ graph, seed, settings)
and DIR/index.json listing the graph folders, and the graphs skipped because only aeronav can run
them (those that use its own operator domain, ``ai.aeronav``; their tests are named in
tests/tests/parity.rs). Tensor names are made file-safe by replacing every
character outside [A-Za-z0-9._-] with '_'. The Rust parity test feeds the same inputs through the
runtime and compares the outputs (<= 1e-4 absolute).

Inputs: symbols batch=2, seq=1 (decoder: one decode step on a cache; GroupQueryAttention takes a
multi-token step on a cache for batch 1 only) or 7, past_seq=3, total_seq=past_seq+seq, other symbols 4;
float tensors ~ N(0, 1) (past key/values ~ N(0, 0.5²)); input_ids uniform in the vocabulary (the
decoder's logits width, else the bundle's text tokenizer); attention_mask ones with padding in row 1
(right padding for encoders, left padding for the decoder); position_ids follow the mask;
token_type_ids zeros. Sessions use 2 intra-op threads and the manifest's optimisation level.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

import numpy as np

NUMPY_DTYPES = {"float32": np.float32, "float16": np.float16, "float64": np.float64, "int64": np.int64,
                "int32": np.int32, "int8": np.int8, "uint8": np.uint8, "bool": np.bool_}


def safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "_", name)


def _vocab_size(bundle: Path, manifest: dict, spec: dict) -> int:
    for out in spec["outputs"]:
        if out["name"] == "logits" and isinstance(out["shape"][-1], int):
            return out["shape"][-1]
    tokenizer = manifest.get("tokenizers", {}).get("text")
    if tokenizer:
        from tokenizers import Tokenizer

        return Tokenizer.from_file(str(bundle / tokenizer["file"])).get_vocab_size()
    return 1000


def make_inputs(bundle: Path, manifest: dict, spec: dict, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    names = {i["name"] for i in spec["inputs"]}
    is_decoder = any(n.startswith("past_key_values.") for n in names)
    dims = {"batch": 2, "seq": 1 if is_decoder else 7, "past_seq": 3}
    dims["total_seq"] = dims["past_seq"] + dims["seq"]
    vocab = _vocab_size(bundle, manifest, spec) if "input_ids" in names else None

    def shape_of(tensor):
        return tuple(d if isinstance(d, int) else dims.get(d, 4) for d in tensor["shape"])

    mask = None
    if "attention_mask" in names:
        mask_spec = next(i for i in spec["inputs"] if i["name"] == "attention_mask")
        mask = np.ones(shape_of(mask_spec), np.int64)
        if mask.shape[0] > 1:
            if is_decoder:
                mask[1, :1] = 0  # left padding
            else:
                mask[1, -2:] = 0  # right padding
    arrays = {}
    for tensor in spec["inputs"]:
        name, dtype, shape = tensor["name"], tensor["dtype"], shape_of(tensor)
        np_dtype = NUMPY_DTYPES[dtype]
        if name == "attention_mask":
            value = mask.astype(np_dtype)
        elif name == "input_ids":
            value = rng.integers(0, vocab, size=shape).astype(np_dtype)
        elif name == "position_ids":
            if mask is not None:
                value = np.clip(np.cumsum(mask, axis=1) - 1, 0, None)[:, -shape[1]:].astype(np_dtype)
            else:
                value = np.broadcast_to(np.arange(shape[1]), shape).astype(np_dtype)
        elif name == "token_type_ids":
            value = np.zeros(shape, np_dtype)
        elif dtype in ("float32", "float16", "float64"):
            scale = 0.5 if name.startswith("past_key_values.") else 1.0
            value = (rng.standard_normal(shape) * scale).astype(np_dtype)
        elif dtype == "bool":
            value = rng.integers(0, 2, size=shape).astype(np.bool_)
        else:
            value = rng.integers(0, 2, size=shape).astype(np_dtype)
        arrays[name] = np.ascontiguousarray(value)
    return arrays


def run_graph(bundle: Path, spec: dict, inputs: dict) -> dict[str, np.ndarray]:
    import onnxruntime as ort

    levels = {
        "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
        "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
        "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
        "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
    }
    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    options.graph_optimization_level = levels[spec.get("optimization_level") or "all"]
    session = ort.InferenceSession(str(bundle / spec["file"]), options, providers=["CPUExecutionProvider"])
    names = [o["name"] for o in spec["outputs"]]
    return dict(zip(names, session.run(names, inputs)))


def _write(folder: Path, arrays: dict[str, np.ndarray], kind: str) -> list[dict]:
    target = folder / kind
    target.mkdir(parents=True, exist_ok=True)
    entries, used = [], set()
    for name, array in arrays.items():
        base = safe_name(name)
        file = base
        counter = 1
        while file in used:
            file = f"{base}_{counter}"
            counter += 1
        used.add(file)
        np.save(target / f"{file}.npy", array, allow_pickle=False)
        entries.append({"file": f"{kind}/{file}.npy", "name": name, "dtype": str(array.dtype) if array.dtype != np.bool_ else "bool",
                        "shape": list(array.shape)})
    return entries


AERONAV_DOMAIN = "ai.aeronav"


def uses_aeronav_operator(bundle: Path, spec: dict) -> bool:
    """Whether the graph imports aeronav's operator domain, which plain onnxruntime does not have."""
    import onnx

    model = onnx.load(str(bundle / spec["file"]), load_external_data=False)
    return any(o.domain == AERONAV_DOMAIN for o in model.opset_import)


def graphs_of(manifest: dict):
    for role, spec in manifest["graphs"].items():
        yield role, None, spec
    for role, variants in manifest.get("variants", {}).items():
        for variant, spec in variants.items():
            yield role, variant, spec


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    manifest = json.loads((args.bundle / "manifest.json").read_text())
    args.out.mkdir(parents=True, exist_ok=True)
    listing, skipped = [], []
    for index, (role, variant, spec) in enumerate(graphs_of(manifest)):
        label = role if variant is None else f"{role}.{variant}"
        if uses_aeronav_operator(args.bundle, spec):
            skipped.append({"graph": label, "why": f"uses the {AERONAV_DOMAIN} operator domain"})
            print(f"{label}: skipped (uses the {AERONAV_DOMAIN} operator domain)")
            continue
        started = time.time()
        seed = args.seed + index
        inputs = make_inputs(args.bundle, manifest, spec, seed)
        outputs = run_graph(args.bundle, spec, inputs)
        folder = args.out / safe_name(label)
        record = {
            "graph": label, "role": role, "variant": variant, "file": spec["file"], "seed": seed,
            "intra_op_threads": 2, "optimization_level": spec.get("optimization_level") or "all",
            "inputs": _write(folder, inputs, "inputs"), "outputs": _write(folder, outputs, "outputs"),
        }
        (folder / "index.json").write_text(json.dumps(record, indent=1) + "\n")
        listing.append({"graph": label, "folder": safe_name(label)})
        shapes = ", ".join(f"{k} {list(v.shape)}" for k, v in list(outputs.items())[:2])
        print(f"{label}: {len(inputs)} inputs, {len(outputs)} outputs ({shapes}{', …' if len(outputs) > 2 else ''}) "
              f"in {time.time() - started:.1f}s")
    (args.out / "index.json").write_text(
        json.dumps({"bundle": str(args.bundle), "graphs": listing, "skipped": skipped}, indent=1) + "\n")
    print(f"dump_io: {len(listing)} graphs written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
