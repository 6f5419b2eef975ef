"""Decoding with the attention's cache kept in place, against passing each `present` on as the next
`past`, on a decoder graph that plain onnxruntime runs (the default bundle's fp32 `decoder.onnx` or
`decoder_q4.onnx`): the measurement behind aeronav's `generation.cache_in_place` (session 16).

    $CACHE/venv/bin/python bench/python/kv_share_probe.py [--graph models/default/decoder.onnx]
        [--prompt-tokens 150] [--tokens 40] [--rounds 5]

Passed on, every token's `present` comes back as `past`, and `GroupQueryAttention` copies each
layer's whole cache into its new `present`. Kept in place, the same greedy decoding runs with one
buffer per layer and part, as long as the context needs, bound through an IoBinding as both `past`
and `present`: the operator then sees the same memory and writes only the new token's key and
value. Prints, per round, ms per token of each way (after the same
prefill) and whether they decoded the same tokens.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import onnxruntime as ort


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--graph", default="models/default/decoder.onnx")
    parser.add_argument("--prompt-tokens", type=int, default=150)
    parser.add_argument("--tokens", type=int, default=40)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()

    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    options.inter_op_num_threads = 1
    session = ort.InferenceSession(args.graph, options, providers=["CPUExecutionProvider"])
    layers = sum(1 for i in session.get_inputs() if i.name.startswith("past_key_values.") and i.name.endswith(".key"))
    kv_shape = next(i.shape for i in session.get_inputs() if i.name == "past_key_values.0.key")
    heads, head_dim = kv_shape[1], kv_shape[3]
    names = [f"past_key_values.{i}.{part}" for i in range(layers) for part in ("key", "value")]
    prompt = list(range(100, 100 + args.prompt_tokens))
    capacity = args.prompt_tokens + args.tokens + 1

    def feeds(ids, start, past):
        total = start + len(ids)
        f = {"input_ids": np.array([ids], np.int64), "attention_mask": np.ones((1, total), np.int64),
             "position_ids": np.arange(start, total, dtype=np.int64)[None]}
        f.update(zip(names, past))
        return f

    def prefill():
        empty = [np.zeros((1, heads, 0, head_dim), np.float32) for _ in names]
        out = session.run(None, feeds(prompt, 0, empty))
        return int(out[0][0, -1].argmax()), out[1:]

    def copied():
        token, past = prefill()
        tokens = [token]
        start = time.perf_counter()
        for k in range(args.tokens):
            out = session.run(None, feeds([token], len(prompt) + k, past))
            token, past = int(out[0][0, -1].argmax()), out[1:]
            tokens.append(token)
        return (time.perf_counter() - start) / args.tokens * 1e3, tokens

    def in_place():
        token, past = prefill()
        tokens = [token]
        buffers = []
        for p in past:
            b = np.zeros((1, heads, capacity, head_dim), np.float32)
            b[:, :, :p.shape[2]] = p
            buffers.append(ort.OrtValue.ortvalue_from_numpy(b))
        binding = session.io_binding()
        for name, value in zip(names, buffers):
            binding.bind_ortvalue_input(name, value)
            binding.bind_output(name.replace("past_key_values", "present"), "cpu", 0, np.float32,
                                [1, heads, capacity, head_dim], value.data_ptr())
        binding.bind_output("logits", "cpu")  # bound last: the last of get_outputs()
        start = time.perf_counter()
        for k in range(args.tokens):
            position = len(prompt) + k
            binding.bind_cpu_input("input_ids", np.array([[token]], np.int64))
            binding.bind_cpu_input("attention_mask", np.ones((1, position + 1), np.int64))
            binding.bind_cpu_input("position_ids", np.array([[position]], np.int64))
            session.run_with_iobinding(binding)
            token = int(binding.get_outputs()[-1].numpy()[0, -1].argmax())
            tokens.append(token)
        return (time.perf_counter() - start) / args.tokens * 1e3, tokens

    for r in range(args.rounds):
        a, ta = copied()
        b, tb = in_place()
        print(f"round {r + 1}: cache copied {a:.2f} ms/token, cache in place {b:.2f} ms/token, "
              f"same tokens: {ta == tb}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
