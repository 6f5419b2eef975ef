"""How long ONNX Runtime's intra-op pool keeps its worker spinning after a run: one run of the vision
graph (a batch of two, on a global pool of two threads with spinning allowed, as aeronav's shared
pool), then a sleep of the calling thread, during which any CPU time the process uses is the
worker's. Printed per sleep length: the CPU time used during it (medians of `--repeats`).

    $CACHE/venv/bin/python bench/python/pool_spin.py [--bundle models/default] [--repeats 5]
"""

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
from onnxruntime.capi import _pybind_state


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bundle", type=Path, default=Path("models/default"))
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    _pybind_state.set_global_thread_pool_sizes(2, 1)
    options = ort.SessionOptions()
    options.use_per_session_threads = False
    options.add_session_config_entry("session.intra_op.allow_spinning", "1")
    session = ort.InferenceSession(str(args.bundle / "vision.onnx"), options,
                                   providers=["CPUExecutionProvider"])
    pixels = np.random.default_rng(0).random((2, 3, 224, 224), dtype=np.float32)
    for _ in range(5):
        session.run(None, {"pixel_values": pixels})
    for sleep_ms in (5, 10, 20, 50, 100, 200):
        used = []
        for _ in range(args.repeats):
            session.run(None, {"pixel_values": pixels})
            started = time.process_time()
            time.sleep(sleep_ms / 1e3)
            used.append((time.process_time() - started) * 1e3)
        print(f"sleep {sleep_ms} ms after a run: the process used {statistics.median(used):.1f} ms of CPU time")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
