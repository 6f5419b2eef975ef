"""Where a decoder graph's cached decode steps spend their time, by operator type (ONNX Runtime's profiler).

    python models/builder/parity/decoder_profile.py models/default/decoder_q4.onnx [--tokens 40]

Prefills a 131-token prompt (the benchmark's question prompt length), then runs `--tokens` greedy
cached decode steps with profiling on (2 intra-op threads, optimisation level "all", as aeronav opens
it). Prints the profiled decode speed and, per operator type, the kernel microseconds per token, its
share of the kernel time and how many nodes ran per token. The profiler adds a few microseconds per
node, so the speed is below an unprofiled run's; the shares are what this is for.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from builder.parity.check_decoder import OrtDecoder  # noqa: E402
from builder.parity.decoder_ab import PROMPT_TOKENS, decode_rate  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("graph", type=Path)
    parser.add_argument("--tokens", type=int, default=40)
    args = parser.parse_args()
    if not args.graph.is_file():
        print(f"decoder_profile: {args.graph}: no such graph file", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        decoder = OrtDecoder(args.graph, profile_prefix=str(Path(tmp) / "decoder"))
        prompt = np.random.default_rng(0).integers(100, 40000, size=(1, PROMPT_TOKENS))
        prefilled = decoder.step(prompt, np.ones_like(prompt), np.arange(PROMPT_TOKENS)[None],
                                 decoder.empty_past(1))
        rate, _ = decode_rate(decoder, prefilled, args.tokens)
        events = json.loads(Path(decoder.session.end_profiling()).read_text())
    runs = sorted(e["ts"] for e in events if e.get("name") == "model_run")
    if len(runs) != args.tokens + 1:
        print(f"decoder_profile: expected {args.tokens + 1} profiled runs, found {len(runs)}", file=sys.stderr)
        return 1
    decode_start = runs[1]  # the first run is the prompt's prefill
    time_us, calls = collections.Counter(), collections.Counter()
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time") and e["ts"] >= decode_start:
            time_us[e["args"]["op_name"]] += e["dur"]
            calls[e["args"]["op_name"]] += 1
    total = sum(time_us.values())
    print(f"{args.graph}: {rate:.1f} tokens/s profiled, {total / args.tokens:.0f} µs of kernels per token")
    print(f"{'operator':36s} {'µs/token':>9s} {'share':>7s} {'nodes/token':>12s}")
    for op, us in time_us.most_common():
        print(f"{op:36s} {us / args.tokens:9.1f} {100 * us / total:6.1f}% {calls[op] / args.tokens:12.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
