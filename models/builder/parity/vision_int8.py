"""Would an int8 vision graph pay? ONNX Runtime static quantisation of the bundle's vision graph, measured.

    python models/builder/parity/vision_int8.py --calibrate DUMP... --evaluate DUMP... [--bundle models/default]

DUMP folders come from `aeronav bench dump` (views and CityNav landmark maps as .npy). The script
quantises the vision graph (QDQ, per-channel int8 weights, uint8 activations, MinMax ranges) with
every third image of the `--calibrate` dumps, then, on the `--evaluate` dumps' images:
- times batch-2 runs of the fp32 and int8 graphs interleaved (2 intra-op threads, level "all", one
  global pool as aeronav), and prints the median of each and of the per-round ratios;
- prints the median and largest relative error of the int8 tokens, ||int8 - fp32|| / ||fp32|| per
  image;
- replays each CityNav `--evaluate` dump through the Python reference on a copy of the bundle with
  the int8 graph as `vision`, and prints the reference's decision check against the decisions
  aeronav made with the fp32 graph (the first mismatch ends the comparison's meaning: the action
  queue differs from there on).
Nothing is written to the bundle.
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT / "bench" / "python"))

import aeronav_reference as ref  # noqa: E402


def images(dumps: list[str]) -> list[str]:
    files: list[str] = []
    for d in dumps:
        files += sorted(glob.glob(os.path.join(d, "views", "*.npy")))
        files += sorted(glob.glob(os.path.join(d, "maps", "*.npy")))
    return files


def quantize(fp32_path: Path, out: Path, calibration: list[str], pp: dict) -> None:
    from onnxruntime.quantization import (CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType,
                                          quantize_static)
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.files = iter(calibration)

        def get_next(self):
            f = next(self.files, None)
            return None if f is None else {"pixel_values": ref.preprocess(np.load(f), pp)[None]}

    pre = out.with_name("pre.onnx")
    quant_pre_process(str(fp32_path), str(pre), skip_symbolic_shape=True)
    quantize_static(str(pre), str(out), Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                    calibrate_method=CalibrationMethod.MinMax)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", type=Path, default=ROOT / "models" / "default")
    parser.add_argument("--calibrate", nargs="+", required=True)
    parser.add_argument("--evaluate", nargs="+", required=True)
    parser.add_argument("--rounds", type=int, default=30)
    # Internal: the quantisation runs in a child process, since its calibration sessions need
    # per-session thread pools and the timing below wants aeronav's global pool.
    parser.add_argument("--quantize-into", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    import onnxruntime as ort
    from onnxruntime.capi import _pybind_state

    manifest = json.loads((args.bundle / "manifest.json").read_text())
    spec = manifest["graphs"]["vision"]
    pp = spec["preprocess"]
    calibration = images(args.calibrate)[::3]
    evaluation = images(args.evaluate)[::8]
    if not calibration or not evaluation:
        print("vision_int8: no .npy images in the dumps given", file=sys.stderr)
        return 2

    fp32_path = args.bundle / spec["file"]
    if args.quantize_into:
        quantize(fp32_path, args.quantize_into, calibration, pp)
        return 0
    _pybind_state.set_global_thread_pool_sizes(2, 1)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        int8_path = tmp / "vision_int8.onnx"
        subprocess.run([sys.executable, __file__, "--bundle", str(args.bundle), "--calibrate", *args.calibrate,
                        "--evaluate", *args.evaluate, "--quantize-into", str(int8_path)], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        print(f"calibrated on {len(calibration)} images; int8 graph {int8_path.stat().st_size / 1e6:.1f} MB, "
              f"fp32 {fp32_path.stat().st_size / 1e6:.1f} MB")

        def session(path):
            so = ort.SessionOptions()
            so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            so.use_per_session_threads = False
            return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])

        fp32, int8 = session(fp32_path), session(int8_path)
        x = np.stack([ref.preprocess(np.load(f), pp) for f in evaluation])
        a = fp32.run(None, {"pixel_values": x})[0]
        b = int8.run(None, {"pixel_values": x})[0]
        rel = np.linalg.norm(a - b, axis=(1, 2)) / np.linalg.norm(a, axis=(1, 2))
        print(f"tokens on {len(evaluation)} images: relative error median {np.median(rel):.3f}, "
              f"largest {rel.max():.3f}")

        pair = x[:2]
        times = {"fp32": [], "int8": []}
        for r in range(args.rounds):
            order = [("fp32", fp32), ("int8", int8)]
            for name, s in (order if r % 2 == 0 else order[::-1]):
                started = time.perf_counter()
                s.run(None, {"pixel_values": pair})
                times[name].append((time.perf_counter() - started) * 1e3)
        ratios = np.asarray(times["fp32"]) / np.asarray(times["int8"])
        print(f"batch 2: fp32 {np.median(times['fp32']):.2f} ms, int8 {np.median(times['int8']):.2f} ms "
              f"(median of {args.rounds} interleaved rounds); fp32 / int8 per round: median {np.median(ratios):.2f}, "
              f"quartiles {np.quantile(ratios, 0.25):.2f} - {np.quantile(ratios, 0.75):.2f}")

        # The bundle with the int8 graph as `vision`, its other files linked.
        bundle = tmp / "bundle"
        bundle.mkdir()
        for f in args.bundle.iterdir():
            if f.is_file() and f.name not in ("manifest.json", spec["file"]):
                os.symlink(f.resolve(), bundle / f.name)
        (bundle / spec["file"]).write_bytes(int8_path.read_bytes())
        manifest["graphs"]["vision"]["sha256"] = hashlib.sha256(int8_path.read_bytes()).hexdigest()
        (bundle / "manifest.json").write_text(json.dumps(manifest, indent=1))
        for d in args.evaluate:
            meta = json.loads(Path(d, "meta.json").read_text())
            if meta["pipeline"] != "citynav":
                continue
            out = subprocess.run([sys.executable, str(ROOT / "bench" / "python" / "aeronav_reference.py"),
                                  "replay", "--dump", d, "--bundle", str(bundle)],
                                 capture_output=True, text=True)
            lines = [line for line in out.stderr.splitlines() if not line.startswith("\x1b") and "W:onnx" not in line]
            print(f"{d}: " + " | ".join(lines[:3]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
