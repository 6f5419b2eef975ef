"""Rough Python-onnxruntime timings of a bundle's graphs (2 intra-op threads), for BUILDER.md.

    python models/builder/parity/speed.py --bundle models/default [--repeats 5]

Per decoder graph (and variant): prefill of 64 tokens and greedy-step decoding of 16 tokens with
the KV cache; per vision graph: latency of one 224x224 image. Medians over --repeats rounds, the
graphs interleaved within a round so that load from other processes hits all of them alike.
The Rust-side benchmark (bench/) is the reference figure; this one checks the graphs, not the runtime.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from builder.parity.check_decoder import OrtDecoder  # noqa: E402
from builder.parity.dump_io import graphs_of, uses_aeronav_operator  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", type=Path, required=True)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    import onnxruntime as ort

    manifest = json.loads((args.bundle / "manifest.json").read_text())
    decoders, visions = {}, {}
    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    for role, variant, spec in graphs_of(manifest):
        label = role if variant is None else f"{role}.{variant}"
        if uses_aeronav_operator(args.bundle, spec):
            continue  # plain onnxruntime cannot run it
        if role == "decoder":
            decoders[label] = OrtDecoder(args.bundle / spec["file"])
        elif role == "vision":
            visions[label] = ort.InferenceSession(str(args.bundle / spec["file"]), options, providers=["CPUExecutionProvider"])
    times = {k: [] for k in list(decoders) + list(visions)}
    decode_rates = {k: [] for k in decoders}
    prompt = np.arange(100, 164, dtype=np.int64)[None]
    image = np.random.default_rng(0).standard_normal((1, 3, 224, 224)).astype(np.float32)
    for _ in range(args.repeats + 1):  # the first round warms up
        for label, d in decoders.items():
            started = time.perf_counter()
            _, past = d.step(prompt, np.ones_like(prompt), np.arange(64)[None], d.empty_past(1))
            times[label].append(time.perf_counter() - started)
            started = time.perf_counter()
            for i in range(16):
                _, past = d.step(np.asarray([[5]]), np.ones((1, 65 + i), np.int64), np.asarray([[64 + i]]), past)
            decode_rates[label].append(16 / (time.perf_counter() - started))
        for label, session in visions.items():
            started = time.perf_counter()
            session.run(None, {"pixel_values": image})
            times[label].append(time.perf_counter() - started)
    for label in decoders:
        print(f"{label}: prefill 64 tokens {np.median(times[label][1:]) * 1000:.0f} ms, "
              f"decode {np.median(decode_rates[label][1:]):.1f} tokens/s")
    for label in visions:
        print(f"{label}: {np.median(times[label][1:]) * 1000:.1f} ms per 224x224 image")
    return 0


if __name__ == "__main__":
    sys.exit(main())
