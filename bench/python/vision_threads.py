"""Five map images through the vision graph three ways, on 2 cores: one after another with two
intra-op threads, in one batch of five, and two single-threaded sessions side by side.

    $CACHE/venv/bin/python bench/python/vision_threads.py [--bundle models/default] [--rounds 3]

Prints, per round, the median ms of 15 timed repetitions (after 3 warm-up ones) of each way, then
whether the single- and two-threaded sessions give the same tokens bit for bit.
"""

from __future__ import annotations

import argparse
import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import onnxruntime as ort


def session(graph: Path, threads: int) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(graph), options, providers=["CPUExecutionProvider"])


def median_ms(run, repetitions: int = 15) -> float:
    for _ in range(3):
        run()
    times = []
    for _ in range(repetitions):
        started = time.perf_counter()
        run()
        times.append((time.perf_counter() - started) * 1e3)
    return statistics.median(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", type=Path, default=Path("models/default"))
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    graph = args.bundle / "vision.onnx"
    two, one_a, one_b = session(graph, 2), session(graph, 1), session(graph, 1)
    name = two.get_inputs()[0].name
    images = np.random.default_rng(0).random((5, 3, 224, 224), dtype=np.float32)
    pool = ThreadPoolExecutor(2)

    def one_after_another():
        for i in range(5):
            two.run(None, {name: images[i:i + 1]})

    def one_batch():
        two.run(None, {name: images})

    def side_by_side():
        a = pool.submit(lambda: [one_a.run(None, {name: images[i:i + 1]}) for i in (0, 2, 4)])
        b = pool.submit(lambda: [one_b.run(None, {name: images[i:i + 1]}) for i in (1, 3)])
        a.result()
        b.result()

    for r in range(args.rounds):
        print(f"round {r + 1}: one after another {median_ms(one_after_another):.1f} ms, "
              f"one batch {median_ms(one_batch):.1f} ms, "
              f"two 1-thread sessions side by side {median_ms(side_by_side):.1f} ms")
    two_threads = np.concatenate([two.run(None, {name: images[i:i + 1]})[0] for i in range(5)])
    one_thread = np.concatenate([one_a.run(None, {name: images[i:i + 1]})[0] for i in range(5)])
    print(f"same tokens with 1 and 2 threads: {bool((two_threads == one_thread).all())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
