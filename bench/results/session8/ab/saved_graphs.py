"""Opening the AerialVLA graphs from ONNX Runtime's saved optimised models instead of the bundle's.

Run from the repository root with the set-up's Python:
    ~/.cache/aeronav/venv/bin/python bench/results/session8/ab/saved_graphs.py
It saves each graph optimised at level "all" (specific to this CPU) into a temporary directory, then
opens all six in fresh processes, alternating the bundle's graphs (level "all") and the saved ones
(optimisation off), and prints the opening time and the process's peak RSS of each.
"""
import subprocess
import sys
import tempfile

GRAPHS = ["vision.onnx", "projector.onnx", "text_encoder.onnx", "policy.onnx", "heads.onnx", "sta.onnx"]

CHILD = r"""
import resource, sys, time
import onnxruntime as ort
mode, src = sys.argv[1], sys.argv[2]
graphs = sys.argv[3:]
def options(level):
    o = ort.SessionOptions()
    o.intra_op_num_threads, o.inter_op_num_threads = 2, 1
    o.graph_optimization_level = level
    return o
level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL if mode == "bundle" else ort.GraphOptimizationLevel.ORT_DISABLE_ALL
t = time.perf_counter()
sessions = [ort.InferenceSession(f"{src}/{g}", options(level), providers=["CPUExecutionProvider"]) for g in graphs]
print(f"{mode}: open {1e3 * (time.perf_counter() - t):.0f} ms, peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
"""


def main() -> None:
    import onnxruntime as ort

    ort.set_default_logger_severity(3)
    with tempfile.TemporaryDirectory() as saved:
        for g in GRAPHS:
            o = ort.SessionOptions()
            o.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            o.optimized_model_filepath = f"{saved}/{g}"
            ort.InferenceSession(f"models/default/{g}", o, providers=["CPUExecutionProvider"])
        for _ in range(3):
            for mode, src in (("bundle", "models/default"), ("saved", saved)):
                out = subprocess.run([sys.executable, "-c", CHILD, mode, src, *GRAPHS],
                                     capture_output=True, text=True, check=True)
                print(out.stdout.strip())


if __name__ == "__main__":
    main()
