"""Run every Python parity check of a bundle; exits non-zero when any fails.

    python models/builder/parity/run_all.py --bundle models/default [--cache DIR] [--dump-out DIR]

Runs check_decoder.py (fp32 decoder, and the q4 variant when the manifest has it), minilm_check.py,
and, with --dump-out, dump_io.py for the Rust-side parity test.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", type=Path, required=True)
    parser.add_argument("--cache", type=Path, default=None)
    parser.add_argument("--dump-out", type=Path, default=None)
    args = parser.parse_args()
    manifest = json.loads((args.bundle / "manifest.json").read_text())
    cache = ["--cache", str(args.cache)] if args.cache else []
    runs = [["check_decoder.py", "--bundle", str(args.bundle), *cache]]
    if "q4" in manifest.get("variants", {}).get("decoder", {}):
        runs.append(["check_decoder.py", "--bundle", str(args.bundle), "--variant", "q4", *cache])
    runs.append(["minilm_check.py", "--bundle", str(args.bundle), *cache])
    if args.dump_out:
        runs.append(["dump_io.py", "--bundle", str(args.bundle), "--out", str(args.dump_out)])
    failed = []
    for run in runs:
        started = time.time()
        result = subprocess.run([sys.executable, str(HERE / run[0]), *run[1:]])
        status = "ok" if result.returncode == 0 else f"FAILED (exit {result.returncode})"
        print(f"== {' '.join(run)}: {status} in {time.time() - started:.1f}s", flush=True)
        if result.returncode != 0:
            failed.append(run[0])
    print(f"parity: {len(runs) - len(failed)} passed, {len(failed)} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
