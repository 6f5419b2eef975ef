"""Int8 activations (`accuracy_level = 4`) on some of the q4 decoder's MatMulNBits, measured.

    python models/builder/parity/decoder_accuracy_level.py [--bundle models/default] [--rounds 12]

For each set of projections ("all", "qkv+gate_up", "qkv+gate_up+o", "down"), a copy of the bundle's
q4 decoder graph with `accuracy_level = 4` on those `MatMulNBits` (the weights are the same file's)
is opened next to the unchanged graph. Printed per set: the largest |logit difference| from the
unchanged graph on a 131-token prompt, the greedy answer to "What is the capital of France?" (the
set-up's check wants "Paris" in it), and the decode speed relative to the unchanged graph
(16 cached steps per round, the graphs in rotating order, median of the per-round ratios).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from builder.parity.check_decoder import OrtDecoder  # noqa: E402
from builder.parity.gguf_reference import chat_prompt  # noqa: E402

SETS = {
    "all": ("qkv_proj", "o_proj", "gate_up_proj", "down_proj"),
    "qkv+gate_up": ("qkv_proj", "gate_up_proj"),
    "qkv+gate_up+o": ("qkv_proj", "gate_up_proj", "o_proj"),
    "down": ("down_proj",),
}
PROMPT_TOKENS = 131


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", type=Path, default=Path(__file__).resolve().parents[2] / "default")
    parser.add_argument("--rounds", type=int, default=12)
    args = parser.parse_args()
    import onnx
    from tokenizers import Tokenizer

    graph = args.bundle / "decoder_q4.onnx"
    if not graph.is_file():
        print(f"decoder_accuracy_level: {graph}: no such graph", file=sys.stderr)
        return 2
    tokenizer = Tokenizer.from_file(str(args.bundle / "decoder_tokenizer.json"))
    france = tokenizer.encode(chat_prompt("What is the capital of France?"), add_special_tokens=False).ids
    prompt = np.random.default_rng(0).integers(100, 40000, size=(1, PROMPT_TOKENS))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # ONNX Runtime reads external data only from the graph's own directory.
        shutil.copy(args.bundle / "decoder_q4.onnx.data", tmp / "decoder_q4.onnx.data")
        paths = {"unchanged": tmp / "unchanged.onnx"}
        shutil.copy(graph, paths["unchanged"])
        for name, kinds in SETS.items():
            model = onnx.load(str(graph), load_external_data=False)
            for node in model.graph.node:
                if node.op_type == "MatMulNBits" and node.name.endswith(kinds):
                    node.attribute.append(onnx.helper.make_attribute("accuracy_level", 4))
            paths[name] = tmp / f"{name.replace('+', '_')}.onnx"
            onnx.save(model, str(paths[name]))
        decoders = {name: OrtDecoder(p) for name, p in paths.items()}
        prefilled = {name: d.step(prompt, np.ones_like(prompt), np.arange(PROMPT_TOKENS)[None], d.empty_past(1))
                     for name, d in decoders.items()}
        base_logits = prefilled["unchanged"][0]
        for name in paths:
            answer = tokenizer.decode(decoders[name].greedy(france, 24, {0, 2}), skip_special_tokens=True)
            gap = float(np.abs(prefilled[name][0] - base_logits).max())
            print(f"{name}: max |logit difference| {gap:.3f}; France: {answer!r}")
        rates = {name: [] for name in paths}
        for r in range(args.rounds):
            names = list(paths)
            names = names[r % len(names):] + names[:r % len(names)]
            for name in names:
                logits, past = prefilled[name]
                started = time.perf_counter()
                for k in range(16):
                    token = int(np.argmax(logits[0, -1]))
                    position = PROMPT_TOKENS + k
                    logits, past = decoders[name].step(np.asarray([[token]], np.int64),
                                                       np.ones((1, position + 1), np.int64),
                                                       np.asarray([[position]], np.int64), past)
                rates[name].append(16 / (time.perf_counter() - started))
        base = np.asarray(rates["unchanged"])
        for name in paths:
            ratio = np.asarray(rates[name]) / base
            print(f"{name}: decode {np.median(rates[name]):.1f} tokens/s, speed / unchanged: median "
                  f"{np.median(ratio):.3f} (quartiles {np.quantile(ratio, 0.25):.3f} - {np.quantile(ratio, 0.75):.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
