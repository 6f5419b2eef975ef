"""What two single-threaded vision sessions running at once cost each other: CityNav's side-by-side
lanes (session 25) encode the landmark map and the view at the same time, one per core. Each lane
is a session of the bundle's `vision.onnx` with one intra-op thread and no spinning. Every round
runs, one after another: both lanes at once on two threads (started together by a barrier), then
lane 1 alone, then lane 2 alone. Printed: the medians of each, and the median over rounds of the
slower lane's time at once over the mean of the two alone (the machine's drift between rounds falls
out of that ratio).

    $CACHE/venv/bin/python bench/python/lane_contention.py [--bundle models/default] [--rounds 40]

Standard onnxruntime and numpy; the image is seeded noise (the graph's cost does not depend on it).
"""

import argparse
import statistics
import threading
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort


def session(path: Path) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bundle", type=Path, default=Path("models/default"))
    parser.add_argument("--rounds", type=int, default=40)
    args = parser.parse_args()
    lanes = [session(args.bundle / "vision.onnx") for _ in range(2)]
    spec = lanes[0].get_inputs()[0]
    shape = [1 if isinstance(d, str) else d for d in spec.shape]
    image = np.random.default_rng(0).standard_normal(shape).astype(np.float32)
    for lane in lanes:
        lane.run(None, {spec.name: image})

    def timed(lane: ort.InferenceSession, barrier: threading.Barrier | None, out: list[float]):
        if barrier is not None:
            barrier.wait()
        begin = time.perf_counter()
        lane.run(None, {spec.name: image})
        out.append((time.perf_counter() - begin) * 1e3)

    together: list[tuple[float, float]] = []
    alone: list[tuple[float, float]] = []
    for _ in range(args.rounds):
        barrier = threading.Barrier(2)
        times: list[list[float]] = [[], []]
        threads = [threading.Thread(target=timed, args=(lanes[i], barrier, times[i])) for i in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        together.append((times[0][0], times[1][0]))
        solo: list[float] = []
        for lane in lanes:
            thread = threading.Thread(target=timed, args=(lane, None, solo))
            thread.start()
            thread.join()
        alone.append((solo[0], solo[1]))
    median = statistics.median
    print(f"{args.bundle / 'vision.onnx'}, input {spec.name} {shape}, {args.rounds} rounds, medians:")
    print(f"both lanes at once: lane 1 {median(a for a, _ in together):.2f} ms, lane 2 {median(b for _, b in together):.2f} ms, "
          f"the slower {median(max(p) for p in together):.2f} ms")
    print(f"alone: lane 1 {median(a for a, _ in alone):.2f} ms, lane 2 {median(b for _, b in alone):.2f} ms")
    ratio = median(max(t) / ((a + b) / 2) for t, (a, b) in zip(together, alone))
    print(f"the slower lane at once / the mean alone, paired by round: {ratio:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
