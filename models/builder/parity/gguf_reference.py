"""A plain numpy forward of SmolLM2 from the dequantised GGUF weights (no ONNX), with greedy generation.

Independent of the ONNX converter on purpose: it keeps llama.cpp's permuted Q/K rows and rotates
*adjacent* (interleaved) pairs, which is what those rows mean, while the ONNX graph un-permutes the
rows and rotates the two halves. Both are the same function; a mistake in either shows up as a
token mismatch.

    python models/builder/parity/gguf_reference.py --gguf PATH --tokenizer models/default/decoder_tokenizer.json \
        --prompt "Hello" [--chat] [--max-new 16] [--q4-activations q8_1]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import gguf  # noqa: E402

from builder import smollm  # noqa: E402  (config reading and dequantisation only)


class GgufReference:
    def __init__(self, gguf_path: Path, rope_layout: str = "interleaved", q4_activations: str = "f32"):
        """``rope_layout="half"`` applies the half-split rotation to the permuted rows: the trap of
        REFERENCE §3, kept as a negative control that the parity check must be able to tell apart.
        ``q4_activations="q8_1"`` rounds the inputs of the Q4_1 layers as aeronav's ``MatMulQ4_1``
        with that attribute does (``smollm.q8_1_round_trip``)."""
        if rope_layout not in ("interleaved", "half"):
            raise ValueError(f"rope_layout {rope_layout!r}: expected 'interleaved' or 'half'")
        if q4_activations not in smollm.Q4_ACTIVATIONS:
            raise ValueError(f"q4_activations {q4_activations!r}: expected one of {smollm.Q4_ACTIVATIONS}")
        self.rope_layout = rope_layout
        reader = gguf.GGUFReader(str(gguf_path))
        self.config = smollm.read_config(reader)
        self.w = smollm.dequantised_tensors(reader)
        self.q4_layers = {t.name for t in reader.tensors if t.tensor_type == gguf.GGMLQuantizationType.Q4_1}
        # What the Q4_1 layers' inputs go through first (None: nothing).
        self.round_inputs = smollm.q8_1_round_trip if q4_activations == "q8_1" else None
        c = self.config
        exponents = np.arange(0, c.head_dim, 2, dtype=np.float64) / c.head_dim
        self.inv_freq = (1.0 / (c.rope_base ** exponents)).astype(np.float32)

    def _rms(self, x: np.ndarray, weight: np.ndarray) -> np.ndarray:
        variance = np.mean(x * x, axis=-1, keepdims=True)
        return (x / np.sqrt(variance + np.float32(self.config.rms_eps))) * weight

    def _rope(self, x: np.ndarray, positions: np.ndarray) -> np.ndarray:
        # x [heads, seq, head_dim]; pair i rotates by position * inv_freq[i]. In the GGUF's row order
        # pair i is (2i, 2i+1); the "half" layout pairs (i, i + head_dim/2) instead.
        angles = positions.astype(np.float32)[:, None] * self.inv_freq[None, :]  # [seq, half]
        cos, sin = np.cos(angles), np.sin(angles)
        if self.rope_layout == "interleaved":
            first, second = x[..., 0::2], x[..., 1::2]
        else:
            half = x.shape[-1] // 2
            first, second = x[..., :half], x[..., half:]
        out = np.empty_like(x)
        if self.rope_layout == "interleaved":
            out[..., 0::2] = first * cos - second * sin
            out[..., 1::2] = first * sin + second * cos
        else:
            half = x.shape[-1] // 2
            out[..., :half] = first * cos - second * sin
            out[..., half:] = first * sin + second * cos
        return out

    def _linear(self, x: np.ndarray, name: str) -> np.ndarray:
        if self.round_inputs is not None and name in self.q4_layers:
            x = self.round_inputs(x)
        return x @ self.w[name].T

    def forward(self, tokens: list[int], cache: list | None, start: int) -> tuple[np.ndarray, list]:
        """Logits [len(tokens), vocab] for tokens at positions start.., extending the cache."""
        c = self.config
        w = self.w
        seq = len(tokens)
        positions = np.arange(start, start + seq)
        h = w["token_embd.weight"][np.asarray(tokens)]
        cache = cache if cache is not None else [(np.zeros((c.kv_heads, 0, c.head_dim), np.float32),) * 2 for _ in range(c.layers)]
        new_cache = []
        for i in range(c.layers):
            p = f"blk.{i}."
            x = self._rms(h, w[p + "attn_norm.weight"])
            q = self._linear(x, p + "attn_q.weight").reshape(seq, c.heads, c.head_dim).transpose(1, 0, 2)
            k = self._linear(x, p + "attn_k.weight").reshape(seq, c.kv_heads, c.head_dim).transpose(1, 0, 2)
            v = self._linear(x, p + "attn_v.weight").reshape(seq, c.kv_heads, c.head_dim).transpose(1, 0, 2)
            q = self._rope(q, positions)
            k = self._rope(k, positions)
            k_all = np.concatenate([cache[i][0], k], axis=1)
            v_all = np.concatenate([cache[i][1], v], axis=1)
            new_cache.append((k_all, v_all))
            total = k_all.shape[1]
            heads_out = np.empty((c.heads, seq, c.head_dim), np.float32)
            allowed = np.arange(total)[None, :] <= (positions[:, None])  # cache slot == position here
            for head in range(c.heads):
                kv = head // c.group
                scores = (q[head] @ k_all[kv].T) / np.float32(np.sqrt(c.head_dim))
                scores = np.where(allowed, scores, -np.inf)
                scores = scores - scores.max(axis=-1, keepdims=True)
                probs = np.exp(scores)
                probs /= probs.sum(axis=-1, keepdims=True)
                heads_out[head] = probs @ v_all[kv]
            attn = self._linear(heads_out.transpose(1, 0, 2).reshape(seq, c.width), p + "attn_output.weight")
            h = h + attn
            x = self._rms(h, w[p + "ffn_norm.weight"])
            gate = self._linear(x, p + "ffn_gate.weight")
            up = self._linear(x, p + "ffn_up.weight")
            h = h + self._linear((gate / (1.0 + np.exp(-gate))) * up, p + "ffn_down.weight")
        h = self._rms(h, w["output_norm.weight"])
        return h @ w["token_embd.weight"].T, new_cache

    def greedy(self, prompt: list[int], max_new: int, stop_ids: set[int]) -> list[int]:
        logits, cache = self.forward(prompt, None, 0)
        generated = []
        position = len(prompt)
        token = int(np.argmax(logits[-1]))
        while True:
            generated.append(token)
            if token in stop_ids or len(generated) >= max_new:
                return generated
            logits, cache = self.forward([token], cache, position)
            position += 1
            token = int(np.argmax(logits[-1]))


def chat_prompt(user: str) -> str:
    """SmolLM2's ChatML template with its default system prompt and the generation prompt."""
    return (
        "<|im_start|>system\nYou are a helpful AI assistant named SmolLM, trained by Hugging Face<|im_end|>\n"
        f"<|im_start|>user\n{user}<|im_end|>\n<|im_start|>assistant\n"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gguf", required=True, type=Path)
    parser.add_argument("--tokenizer", required=True, type=Path, help="decoder_tokenizer.json")
    parser.add_argument("--prompt", required=True)
    parser.add_argument("--chat", action="store_true")
    parser.add_argument("--max-new", type=int, default=16)
    parser.add_argument("--q4-activations", choices=smollm.Q4_ACTIVATIONS, default="f32",
                        help="q8_1: round the Q4_1 layers' inputs as MatMulQ4_1 with that attribute does")
    args = parser.parse_args()
    from tokenizers import Tokenizer

    tokenizer = Tokenizer.from_file(str(args.tokenizer))
    text = chat_prompt(args.prompt) if args.chat else args.prompt
    ids = tokenizer.encode(text, add_special_tokens=False).ids
    reference = GgufReference(args.gguf, q4_activations=args.q4_activations)
    out = reference.greedy(ids, args.max_new, {0, 2})
    print(out)
    print(repr(tokenizer.decode(out, skip_special_tokens=True)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
