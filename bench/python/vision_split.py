"""The vision graph cut in two, against the whole graph, as an AerialVLA step runs it: six images (the
view, the global view and four tiles), the whole graph once per image against the stem once per
image and the trunk once over all six (or, with the view apart, the trunk once for the view and once
for the other five). Python onnxruntime with one shared pool of two threads, as aeronav; the rounds
alternate the variants, and each variant's time is also given as a ratio to the whole graph's in the
same round, which takes out the machine's drift.

    $CACHE/venv/bin/python bench/python/vision_split.py --bundle models/default \\
        --cuts _blocks.2.skip_out _blocks.4.skip_out _blocks.7.skip_out _blocks.10.skip_out

Each cut is made here from `vision.onnx` with the builder's own `split_graph`; the tokens of every
variant are checked against the whole graph's, bit for bit, before timing.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from onnxruntime.capi import _pybind_state

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "models"))
from builder.onnx_graph import STEM, split_graph  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bundle", type=Path, default=Path("models/default"))
    parser.add_argument("--cuts", nargs="+", default=["_blocks.7.skip_out"],
                        help="tensors of vision.onnx to cut at (each must have one consumer)")
    parser.add_argument("--rounds", type=int, default=40)
    parser.add_argument("--images", type=int, default=6)
    args = parser.parse_args()

    _pybind_state.set_global_thread_pool_sizes(2, 1)

    def session(model):
        options = ort.SessionOptions()
        options.use_per_session_threads = False
        data = model.SerializeToString() if isinstance(model, onnx.ModelProto) else str(model)
        return ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])

    whole_path = args.bundle / "vision.onnx"
    whole = session(whole_path)
    parts = {}
    for cut in args.cuts:
        stem, trunk = split_graph(onnx.load(whole_path), cut)
        parts[cut] = (session(stem), session(trunk))

    rng = np.random.default_rng(0)
    images = [rng.uniform(-1, 1, (1, 3, 224, 224)).astype(np.float32) for _ in range(args.images)]

    def run_whole():
        return np.concatenate([whole.run(["tokens"], {"pixel_values": x})[0] for x in images])

    def run_split(cut, view_apart):
        stem, trunk = parts[cut]
        stems = [stem.run([STEM], {"pixel_values": x})[0] for x in images]
        if not view_apart:
            return trunk.run(["tokens"], {STEM: np.concatenate(stems)})[0]
        view = trunk.run(["tokens"], {STEM: stems[0]})[0]
        return np.concatenate([view, trunk.run(["tokens"], {STEM: np.concatenate(stems[1:])})[0]])

    variants = {"whole graph, one image per call": run_whole}
    for cut in args.cuts:
        variants[f"{cut}, all in one trunk call"] = lambda c=cut: run_split(c, False)
        variants[f"{cut}, the view's trunk apart"] = lambda c=cut: run_split(c, True)
    expected = run_whole()
    for name, run in variants.items():
        if not np.array_equal(run(), expected):
            print(f"{name}: tokens differ from the whole graph's", file=sys.stderr)
            return 1
    times = {name: [] for name in variants}
    for _ in range(args.rounds):
        for name, run in variants.items():
            start = time.perf_counter()
            run()
            times[name].append((time.perf_counter() - start) * 1e3)
    base = np.array(times["whole graph, one image per call"])
    print(f"{args.images} images, {args.rounds} alternating rounds; tokens equal to the whole graph's bit for bit")
    print("| variant | median ms | ratio to the whole graph in the same round: median (quartiles) |")
    print("|---|---:|---|")
    for name, ms in times.items():
        ratio = np.array(ms) / base
        print(f"| {name} | {np.median(ms):.2f} | {np.median(ratio):.3f} "
              f"({np.percentile(ratio, 25):.3f} – {np.percentile(ratio, 75):.3f}) |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
