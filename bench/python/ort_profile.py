"""Where a graph's runs spend their time, from the profiles ONNX Runtime writes when aeronav runs with
AERONAV_ORT_PROFILE set: kernel time per operator type (and per first input and output shape for the largest), per run.

    AERONAV_ORT_PROFILE=/tmp/prof/p ./target/release/aeronav generate --decoder-variant q4_aeronav \\
        --prompt "..." --max-tokens 60 --greedy
    python3 bench/python/ort_profile.py /tmp/prof/p-decoder_q4_aeronav-*.json --skip 2

`--skip N` leaves out each file's first N runs (a generation's first run is the prompt's prefill).
Standard library only.
"""

import argparse
import collections
import json
import sys
from pathlib import Path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("profiles", nargs="+", type=Path)
    parser.add_argument("--skip", type=int, default=0, help="leave out each file's first N runs")
    parser.add_argument("--shapes", type=int, default=8, help="how many operator + shape rows")
    args = parser.parse_args()
    by_op, calls, by_shape = collections.Counter(), collections.Counter(), collections.Counter()
    runs, run_us = 0, 0
    for path in args.profiles:
        events = json.loads(path.read_text())
        spans = sorted((e["ts"], e["ts"] + e["dur"]) for e in events if e.get("name") == "model_run")
        spans = spans[args.skip:]
        runs += len(spans)
        run_us += sum(end - start for start, end in spans)
        for e in events:
            if e.get("cat") != "Node" or not e["name"].endswith("_kernel_time"):
                continue
            if not any(start <= e["ts"] <= end for start, end in spans):
                continue
            op = e["args"]["op_name"]
            first_input = e["args"].get("input_type_shape", [])[:1]
            shape = f'{json.dumps(first_input)} -> {json.dumps(e["args"].get("output_type_shape", []))}'
            by_op[op] += e["dur"]
            calls[op] += 1
            by_shape[f"{op}: {shape}"] += e["dur"]
    if runs == 0:
        sys.exit("no runs left in the profiles (check --skip)")
    total = sum(by_op.values())
    print(f"{runs} runs; {run_us / runs:.0f} us per run, of which {total / runs:.0f} us in kernels")
    print("| operator | us per run | share of kernel time | calls per run |")
    print("|---|---:|---:|---:|")
    for op, us in by_op.most_common():
        print(f"| {op} | {us / runs:.0f} | {us / total * 100:.1f} % | {calls[op] / runs:.0f} |")
    print()
    for key, us in by_shape.most_common(args.shapes):
        print(f"{key}: {us / runs:.0f} us per run")
    return 0


if __name__ == "__main__":
    sys.exit(main())
