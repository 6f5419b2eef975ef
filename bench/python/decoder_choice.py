"""The main job (`aeronav run --commander oracle`) with each question decoder of the bundle: the whole
process's wall time and peak RSS, and the decoder's share of the episode, alternating the variants
run by run. Prints one row per variant (medians) and whether every run asked the same questions.

    python3 bench/python/decoder_choice.py [--runs 5] [--binary target/release/aeronav] [--bundle B]

Standard library only: each run is a child process whose own peak RSS `os.wait4` reports.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run_once(binary: Path, bundle: Path, variant: str | None, out: Path) -> dict:
    cmd = [str(binary), "run", "--bundle", str(bundle), "--commander", "oracle", "--out", str(out)]
    if variant is not None:
        cmd += ["--decoder-variant", variant]
    # stderr goes to a file: a pipe nobody reads until the child ends could fill and stall it.
    with tempfile.TemporaryFile() as err:
        started = time.perf_counter()
        child = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
        _, status, usage = os.wait4(child.pid, 0)
        wall_s = time.perf_counter() - started
        if os.waitstatus_to_exitcode(status) != 0:
            err.seek(0)
            sys.exit(f"{' '.join(cmd)} failed:\n{err.read().decode(errors='replace')}")
    episode = json.loads((out / "episode.json").read_text())
    decoder_ms = sum(ms for step in episode["steps"]
                     for stage, ms in step["decision"]["timings"]["stages"] if stage == "decoder")
    questions = [step["decision"]["action"]["question"] for step in episode["steps"]
                 if step["decision"]["action"]["kind"] == "ask"]
    return {"wall_s": wall_s, "peak_rss_mib": usage.ru_maxrss / 1024, "decoder_ms": decoder_ms,
            "questions": questions, "spl": episode["scores"]["spl"]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--binary", type=Path, default=Path("target/release/aeronav"))
    parser.add_argument("--bundle", type=Path, default=Path("models/default"))
    parser.add_argument("--variants", default="manifest,base,q4",
                        help="comma-separated decoder variants; 'manifest' is the manifest's choice")
    args = parser.parse_args()
    variants = [None if v == "manifest" else v for v in args.variants.split(",")]
    selected = json.loads((args.bundle / "manifest.json").read_text()).get("select", {}).get("decoder", "base")
    results = {v: [] for v in variants}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.runs):
            for v in variants:
                results[v].append(run_once(args.binary, args.bundle, v, Path(tmp) / f"{v}-{i}"))
    print(f"{args.runs} runs of each, alternating; medians")
    print("| decoder | process wall (s) | peak RSS (MiB) | decoder time in the episode (ms) | questions | SPL |")
    print("|---|---:|---:|---:|---:|---:|")
    for v, runs in results.items():
        med = lambda key: statistics.median(r[key] for r in runs)  # noqa: E731
        print(f"| {v or f'the manifest choice ({selected})'} | {med('wall_s'):.2f} | {med('peak_rss_mib'):.0f} | "
              f"{med('decoder_ms'):.0f} | {len(runs[0]['questions'])} | {runs[0]['spl']:.3f} |")
    asked = {tuple(r["questions"]) for runs in results.values() for r in runs}
    print("the same questions in every run:", "yes" if len(asked) == 1 else f"no: {sorted(asked)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
