"""Where each thread's time goes while a decoder generates: `perf record` of `decoder_ab` on one
variant, then the samples of the calling thread and of ONNX Runtime's pool worker (the two threads
with the most samples) sorted into aeronav's one-token kernels, attention, ONNX Runtime (its
executor, and the worker's spin while it waits), the prompt's matrix product, the C library
(copies, allocation) and the rest. Printed as shares of each thread's samples.

    python3 bench/python/decode_threads.py [--variant q4_aeronav] [--tokens 300] [--rounds 4] [--prompt question]

Needs `perf` (linux-perf) and `cargo build --release -p aeronav-bench --bin decoder_ab`. A long
decode keeps the prompt's share small: with `--prompt question` (the benchmark's question prompt)
the decoder stops after about 40 tokens, so the prompt weighs more.
"""

from __future__ import annotations

import argparse
import collections
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

# In the order they are tried: the first whose test holds names a sample.
CATEGORIES = [
    ("aeronav one-token kernels", lambda sym, dso: "gguf_kernels" in sym),
    ("attention", lambda sym, dso: "aeronav_core::attention" in sym),
    ("ONNX Runtime", lambda sym, dso: "onnxruntime" in dso),
    ("prompt matrix product", lambda sym, dso: "matrixmultiply" in sym),
    ("C library", lambda sym, dso: "libc" in dso),
    ("kernel (system)", lambda sym, dso: "kernel" in dso),
    ("other", lambda sym, dso: True),
]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variant", default="q4_aeronav")
    parser.add_argument("--bundle", type=Path, default=Path("models/default"))
    parser.add_argument("--binary", type=Path, default=Path("target/release/decoder_ab"))
    parser.add_argument("--tokens", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--prompt", help="decoder_ab's --prompt (`question` or a text)")
    args = parser.parse_args()
    if shutil.which("perf") is None:
        print("decode_threads: `perf` is not on PATH (Debian: apt install linux-perf)", file=sys.stderr)
        return 2
    if not args.binary.is_file():
        print(f"decode_threads: {args.binary} is missing: expected the decoder_ab binary "
              "(cargo build --release -p aeronav-bench --bin decoder_ab)", file=sys.stderr)
        return 2
    command = [str(args.binary), "--bundle", str(args.bundle), "--variants", args.variant,
               "--rounds", str(args.rounds), "--tokens", str(args.tokens)]
    if args.prompt:
        command += ["--prompt", args.prompt]
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "perf.data"
        run = subprocess.run(["perf", "record", "-F", "2999", "-o", str(data), "--", *command],
                             capture_output=True, text=True)
        if run.returncode != 0:
            print(f"decode_threads: perf record failed:\n{run.stderr}", file=sys.stderr)
            return 1
        print(next((l for l in run.stdout.splitlines() if "ms/token" in l), run.stdout.strip()))
        script = subprocess.run(["perf", "script", "-i", str(data), "-F", "pid,tid,ip,sym,dso"],
                                capture_output=True, text=True, check=True)
    per_thread: dict[tuple[str, str], collections.Counter] = collections.defaultdict(collections.Counter)
    for line in script.stdout.splitlines():
        head, _, rest = line.strip().partition(" ")
        pid, _, tid = head.partition("/")
        rest = rest.strip().partition(" ")[2]  # past the instruction's address
        dso = rest[rest.rfind("(") + 1:rest.rfind(")")] if "(" in rest else ""
        sym = rest[:rest.rfind("(")].strip() if "(" in rest else rest.strip()
        name = next(n for n, test in CATEGORIES if test(sym, dso))
        per_thread[(pid, tid)][name] += 1
    threads = sorted(per_thread.items(), key=lambda kv: -sum(kv[1].values()))[:2]
    threads.sort(key=lambda kv: kv[0][0] != kv[0][1])  # the calling thread first
    for (pid, tid), counts in threads:
        total = sum(counts.values())
        role = "calling thread" if pid == tid else "pool worker"
        print(f"{role} (tid {tid}), {total} samples:")
        for name, _ in CATEGORIES:
            if counts[name]:
                print(f"  {name}: {100 * counts[name] / total:.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
