"""Cold start of two aeronav builds, alternating: each round starts one cold-start child of each
(`aeronav bench cold-start-child`, the process the benchmark times), so that the machine's drift
falls on both alike. Prints the median, quartiles and peak RSS of each build's spawn → first decision.

    python3 bench/python/ab_cold_start.py --base ../base/target/release/aeronav \\
        --main target/release/aeronav --dump bench-out/dump-aerialvla [--rounds 15] [--steps 10]

The dump is any AerialVLA dump of `aeronav bench` (its out directory's `dump-aerialvla`) or of
`aeronav bench dump`. Both builds open this checkout's default bundle (their graph caches warm after
the untimed first child of each). Standard library only.
"""

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path


def child(binary: Path, dump: Path, steps: int) -> tuple[float, float]:
    """Spawn → first decision (ms) and the child's peak RSS (MiB)."""
    cmd = [str(binary), "bench", "cold-start-child", "--dump", str(dump), "--steps", str(steps)]
    started = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    first, peak = None, None
    assert proc.stdout is not None
    for line in proc.stdout:
        try:
            event = json.loads(line)
        except json.JSONDecodeError:
            continue
        if event.get("event") == "first_decision" and first is None:
            first = (time.perf_counter() - started) * 1e3
        elif event.get("event") == "done":
            peak = event["vm_hwm_kib"] / 1024
    if proc.wait() != 0 or first is None or peak is None:
        sys.exit(f"{' '.join(cmd)}: exit {proc.returncode}, no first decision or no peak RSS")
    return first, peak


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", type=Path, required=True, help="the build before the change")
    parser.add_argument("--main", type=Path, required=True, help="the build with it")
    parser.add_argument("--dump", type=Path, required=True, help="an AerialVLA bench dump")
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--steps", type=int, default=10, help="steps each child replays")
    args = parser.parse_args()
    builds = {"base": args.base, "main": args.main}
    for binary in builds.values():
        child(binary, args.dump, args.steps)  # untimed: page cache and graph cache
    samples: dict[str, list[tuple[float, float]]] = {name: [] for name in builds}
    for _ in range(args.rounds):
        for name, binary in builds.items():
            samples[name].append(child(binary, args.dump, args.steps))
    print(f"{args.rounds} alternating rounds, {args.steps} steps a child, dump {args.dump}")
    print("| build | spawn → first decision, median (ms) | quartiles (ms) | peak RSS, median (MiB) |")
    print("|---|---:|---:|---:|")
    for name, values in samples.items():
        firsts = [f for f, _ in values]
        q1, _, q3 = statistics.quantiles(firsts, n=4)
        peak = statistics.median(p for _, p in values)
        print(f"| {name} | {statistics.median(firsts):.1f} | {q1:.1f} – {q3:.1f} | {peak:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
