"""SmolLM2-135M-Instruct from its GGUF (llama architecture) to an ONNX decoder with a KV cache.

Interface (the layout optimum and onnxruntime-genai use, but for logits of the last position only):
  inputs  input_ids [batch, seq] int64, attention_mask [batch, total_seq] int64,
          position_ids [batch, seq] int64,
          past_key_values.{i}.key / .value [batch, kv_heads, past_seq, head_dim] float32
  outputs logits [batch, 1, vocab] float32 (the last position of each row),
          present.{i}.key / .value [batch, kv_heads, total_seq, head_dim] float32
with total_seq = past_seq + seq. Slot j of the cache attends to slot k when k <= past_seq + j
(causal over cache slots) and attention_mask[b, k] == 1 (left padding); RoPE uses position_ids,
so a left-padded row passes position ids that start at 0 on its first real token.

The rotary trap: llama.cpp's converter permutes the rows of Q and K inside each head so that
rotary pairs are adjacent (interleaved). We un-permute them back to the Hugging Face half-split
layout, so cached keys are exactly what a transformers/optimum export would cache.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import gguf
import numpy as np
import onnx

from .onnx_graph import GraphBuilder


class DecoderBuildError(ValueError):
    pass


@dataclass(frozen=True)
class LlamaConfig:
    layers: int
    width: int
    ffn: int
    heads: int
    kv_heads: int
    head_dim: int
    vocab: int
    rms_eps: float
    rope_base: float
    context_length: int

    @property
    def group(self) -> int:
        return self.heads // self.kv_heads


def read_config(reader: gguf.GGUFReader) -> LlamaConfig:
    def get(key):
        field = reader.fields.get(key)
        if field is None:
            raise DecoderBuildError(f"GGUF metadata has no key {key!r}")
        return field.contents()

    arch = get("general.architecture")
    if arch != "llama":
        raise DecoderBuildError(f"general.architecture is {arch!r}, only 'llama' is handled")
    width = int(get("llama.embedding_length"))
    heads = int(get("llama.attention.head_count"))
    head_dim = width // heads
    rope_dims = int(get("llama.rope.dimension_count"))
    if rope_dims != head_dim:
        raise DecoderBuildError(f"partial rotary ({rope_dims} of {head_dim} dims) is not handled")
    vocab_field = reader.fields.get("llama.vocab_size")
    vocab = int(vocab_field.contents()) if vocab_field else len(get("tokenizer.ggml.tokens"))
    return LlamaConfig(
        layers=int(get("llama.block_count")),
        width=width,
        ffn=int(get("llama.feed_forward_length")),
        heads=heads,
        kv_heads=int(get("llama.attention.head_count_kv")),
        head_dim=head_dim,
        vocab=vocab,
        rms_eps=float(get("llama.attention.layer_norm_rms_epsilon")),
        rope_base=float(get("llama.rope.freq_base")),
        context_length=int(get("llama.context_length")),
    )


def dequantised_tensors(reader: gguf.GGUFReader) -> dict[str, np.ndarray]:
    """Every tensor as float32 in numpy order (GGUF dims reversed): linear weights are [out, in]."""
    out = {}
    for tensor in reader.tensors:
        values = gguf.quants.dequantize(tensor.data, tensor.tensor_type)
        shape = tuple(int(d) for d in reversed(tensor.shape.tolist()))
        out[tensor.name] = np.ascontiguousarray(values.reshape(shape), dtype=np.float32)
    return out


def unpermute_rows(weight: np.ndarray, heads: int) -> np.ndarray:
    """Undo llama.cpp's Q/K row permutation: interleaved rotary pairs -> half-split (HF) layout."""
    rows, cols = weight.shape
    head_dim = rows // heads
    return np.ascontiguousarray(
        weight.reshape(heads, head_dim // 2, 2, cols).swapaxes(1, 2).reshape(rows, cols)
    )


def rope_inv_freq(config: LlamaConfig) -> np.ndarray:
    exponents = np.arange(0, config.head_dim, 2, dtype=np.float64) / config.head_dim
    return (1.0 / (config.rope_base ** exponents)).astype(np.float32)


def layer_names(i: int) -> dict[str, str]:
    p = f"blk.{i}."
    return {k: p + k + ".weight" for k in (
        "attn_norm", "attn_q", "attn_k", "attn_v", "attn_output", "ffn_norm", "ffn_gate", "ffn_up", "ffn_down")}


# --- linear layers: fp32 MatMul or 4-bit MatMulNBits ----------------------------------------------

class Fp32Linear:
    def __init__(self, g: GraphBuilder):
        self.g = g

    def __call__(self, x: str, name: str, weight: np.ndarray, raw=None) -> str:
        return self.g.op("MatMul", [x, self.g.weight(name + ".weight_t", weight.T)], name=name)


Q4_BLOCK = 32  # weights per Q4_1 block


def q4_1_blocks(tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw Q4_1 blocks of a GGUF tensor: codes [rows, blocks, 32] uint8, scale d and min m [rows, blocks]."""
    raw = np.asarray(tensor.data, dtype=np.uint8)
    rows = raw.shape[0]
    blocks = raw.reshape(rows, -1, 20)  # f16 d, f16 m, 16 bytes of nibbles
    d = blocks[..., 0:2].copy().view(np.float16)[..., 0].astype(np.float32)
    m = blocks[..., 2:4].copy().view(np.float16)[..., 0].astype(np.float32)
    qs = blocks[..., 4:20]
    codes = np.concatenate([qs & 0x0F, qs >> 4], axis=-1)  # element j < 16 in the low nibble of byte j
    return codes, d, m


def q8_0_blocks(tensor) -> tuple[np.ndarray, np.ndarray]:
    """Raw Q8_0 blocks of a GGUF tensor: codes [rows, blocks, 32] int8 and scale d [rows, blocks] float32."""
    raw = np.asarray(tensor.data, dtype=np.uint8)
    blocks = raw.reshape(raw.shape[0], -1, 34)  # f16 d, 32 signed bytes
    d = blocks[..., 0:2].copy().view(np.float16)[..., 0].astype(np.float32)
    return np.ascontiguousarray(blocks[..., 2:34]).view(np.int8), d


def checked_blocks(name: str, weight: np.ndarray, raw: tuple) -> tuple:
    """N, K and the Q4_1 blocks (codes, d, m) of a linear layer, which must cover its weight."""
    n, k = weight.shape
    codes, d, m = raw
    if codes.shape != (n, k // Q4_BLOCK, Q4_BLOCK):
        raise DecoderBuildError(f"{name}: Q4_1 blocks {codes.shape} do not match weight {weight.shape}")
    return n, k, codes, d, m


class Q4Linear:
    """com.microsoft MatMulNBits (bits 4, block 32) for every Q4_1 linear layer, from the GGUF codes.

    Q4_1 dequantises as w = d * q + m per block of 32 along K; MatMulNBits as (q - z) * s with an
    integer zero point z. ONNX Runtime's fast CPU path needs uint8 zero points, and -m / d is rarely
    an integer, so the codes q and scales d are kept as they are, z = round(-m / d) clipped to 0..15,
    and the remainder r = m + z * d (constant over a block) is added back exactly:
        y[n] = MatMulNBits(x)[n] + sum_b r[n, b] * sum_{k in block b} x[k]
    (a small [K/32, N] MatMul on the per-block sums of x, shared by the layers that read the same x).
    ``zero_points="float"`` instead passes z = -m / d as float zero points (exact without the
    correction, but ONNX Runtime 1.31 has no fast kernel for it: slower than fp32 here).
    ``accuracy_level=4`` lets the kernel quantise activations to int8 per block: ≈ 20 % faster decoding
    here, but logits move by up to ~1 (measured), so the default keeps fp32 activations (no attribute).
    """

    BLOCK = Q4_BLOCK

    def __init__(self, g: GraphBuilder, zero_points: str = "uint8", accuracy_level: int | None = None,
                 flat: bool = False):
        if zero_points not in ("uint8", "float"):
            raise DecoderBuildError(f"zero_points {zero_points!r}: expected 'uint8' or 'float'")
        self.g = g
        self.flat = flat  # inputs are token rows [M, K]: the correction is one Gemm that adds into y
        self.zero_points = zero_points
        self.accuracy_level = accuracy_level
        self._block_sums: dict[str, str] = {}

    @staticmethod
    def _pack(codes: np.ndarray) -> np.ndarray:
        return (codes[..., 0::2] | (codes[..., 1::2] << 4)).astype(np.uint8)  # low nibble first along K

    def block_sums(self, x: str, k: int) -> str:
        """Sums of `x` over each block of 32 along K: [B, S, K / 32], or [M, K / 32] for flat rows."""
        if x not in self._block_sums:
            shape = [-1, k // self.BLOCK, self.BLOCK] if self.flat else [0, 0, k // self.BLOCK, self.BLOCK]
            shaped = self.g.op("Reshape", [x, self.g.const(shape)], name=x + "_blocks")
            self._block_sums[x] = self.g.op("ReduceSum", [shaped, self.g.const([-1])], name=x + "_block_sums", keepdims=0)
        return self._block_sums[x]

    def __call__(self, x: str, name: str, weight: np.ndarray, raw=None) -> str:
        if raw is None:
            return Fp32Linear(self.g)(x, name, weight)
        n, k, codes, d, m = checked_blocks(name, weight, raw)
        d64, m64 = d.astype(np.float64), m.astype(np.float64)
        safe_d = np.where(d64 != 0, d64, 1.0)
        attrs = {"K": k, "N": n, "bits": 4, "block_size": self.BLOCK}
        if self.accuracy_level is not None:
            attrs["accuracy_level"] = self.accuracy_level
        if self.zero_points == "float":
            zero = np.where(d64 != 0, -m64 / safe_d, -1.0)  # d == 0: codes 0, zero -1, scale m
            scale = np.where(d64 != 0, d64, m64)
            codes = np.where((d64 != 0)[..., None], codes, 0).astype(np.uint8)
            zero_points = zero.astype(np.float32).reshape(-1)
            remainder = None
        else:
            zero = np.where(d64 != 0, np.clip(np.round(-m64 / safe_d), 0, 15), 0).astype(np.uint8)
            scale = d64
            remainder = m64 + zero.astype(np.float64) * d64  # exact weight minus MatMulNBits' weight
            if zero.shape[1] % 2:
                zero = np.concatenate([zero, np.zeros((n, 1), np.uint8)], axis=1)
            zero_points = self._pack(zero).reshape(-1)
        y = self.g.op(
            "MatMulNBits",
            [x, self.g.weight(name + ".qweight", self._pack(codes)),
             self.g.weight(name + ".scales", scale.astype(np.float32).reshape(-1)),
             self.g.weight(name + ".zero_points", zero_points)],
            name=name, domain="com.microsoft", **attrs,
        )
        if remainder is not None:
            offsets = self.g.weight(name + ".block_offsets_t", remainder.T.astype(np.float32))
            if self.flat:
                return self.g.op("Gemm", [self.block_sums(x, k), offsets, y], name=name + "_exact")
            correction = self.g.op("MatMul", [self.block_sums(x, k), offsets], name=name + "_offset")
            y = self.g.op("Add", [y, correction], name=name + "_exact")
        return y


class AeronavQ80Embedding:
    """The tied token embedding in the GGUF's own Q8_0 blocks, as the decoder's input and output
    layer, with aeronav's operator ``ai.aeronav.MatMulQ8_0`` (runtime/core/src/gguf_kernels.rs)
    for the output: codes int8 [vocab, width/32, 32] and scales float32 [vocab, width/32]. Each
    weight is d * q, exact in float32 (an f16 times a byte), so the input rows equal the float32
    table's and the output layer reads 30 MB per token instead of 113."""

    DOMAIN = "ai.aeronav"
    OPERATOR = "MatMulQ8_0"

    def __init__(self, g: GraphBuilder, codes: np.ndarray, d: np.ndarray, width: int):
        if codes.shape[1:] != (width // Q4_BLOCK, Q4_BLOCK) or d.shape != codes.shape[:2]:
            raise DecoderBuildError(f"token_embd.weight: Q8_0 blocks {codes.shape} do not cover width {width}")
        self.g, self.width = g, width
        self.codes = g.weight("token_embd.codes", codes)
        self.scales = g.weight("token_embd.scales", d.astype(np.float32))

    def rows(self, ids: str) -> str:
        """The embedding rows of ``ids`` [B, S]: [B, S, width], float32."""
        g = self.g
        codes = g.op("Cast", [g.op("Gather", [self.codes, ids], name="embed_codes", axis=0)], name="embed_codes_f",
                     to=onnx.TensorProto.FLOAT)  # [B, S, blocks, 32]
        scales = g.op("Unsqueeze", [g.op("Gather", [self.scales, ids], name="embed_scales", axis=0), g.const([-1])],
                      name="embed_scales_4d")  # [B, S, blocks, 1]
        return g.op("Reshape", [g.op("Mul", [codes, scales], name="embed_blocks"), g.const([0, 0, self.width])],
                    name="embed_tokens")

    def logits(self, rows: str) -> str:
        """The tied output layer over ``rows`` [B, width]: [B, vocab]."""
        return self.g.op(self.OPERATOR, [rows, self.codes, self.scales], name="lm_head", domain=self.DOMAIN)


class AeronavQ41Linear:
    """aeronav's own kernel, the custom operator ``ai.aeronav.MatMulQ4_1``
    (runtime/core/src/gguf_kernels.rs), for every Q4_1 linear layer: it takes the GGUF blocks as they
    are, codes [N, K/32, 16] (byte j: code j in the low nibble, code j + 16 in the high one, GGUF's
    own order) and each block's d and m as f32 [N, K/32, 2], and computes d * q + m exactly, so no
    zero point or correction is needed. ONNX Runtime runs the graph only in a process that registers
    the operator (aeronav does in every session; plain onnxruntime refuses the graph)."""

    DOMAIN = "ai.aeronav"
    OPERATOR = "MatMulQ4_1"
    BLOCK = Q4_BLOCK

    def __init__(self, g: GraphBuilder):
        self.g = g

    def __call__(self, x: str, name: str, weight: np.ndarray, raw=None, **attributes) -> str:
        """``attributes``: the operator's (``epilogue="swiglu"``), only for a Q4_1 layer."""
        if raw is None:
            if attributes:
                raise DecoderBuildError(f"{name}: operator attributes {sorted(attributes)} for a layer that is not Q4_1")
            return Fp32Linear(self.g)(x, name, weight)
        return self.g.op(self.OPERATOR, [x, *self._blocks(name, weight, raw)], name=name, domain=self.DOMAIN,
                         **attributes)

    def _blocks(self, name: str, weight: np.ndarray, raw) -> list[str]:
        """The layer's packed codes and scale_min initializers."""
        _, _, codes, d, m = checked_blocks(name, weight, raw)
        half = self.BLOCK // 2
        packed = (codes[..., :half] | (codes[..., half:] << 4)).astype(np.uint8)
        scale_min = np.stack([d, m], axis=-1).astype(np.float32)
        return [self.g.weight(name + ".codes", packed), self.g.weight(name + ".scale_min", scale_min)]

    def normed(self, x: str, skip: str, gamma: str, epsilon: float, name: str, weight: np.ndarray, raw,
               **attributes) -> tuple[str, str]:
        """The Q4_1 layer over rms_norm(x + skip) * gamma, with ``prologue="skip_rms_norm"``: the
        norm of SkipSimplifiedLayerNormalization in the layer's node. Returns its products and the
        sum x + skip."""
        inputs = [x, *self._blocks(name, weight, raw), skip, gamma]
        y, total = self.g.op(self.OPERATOR, inputs, name=name, domain=self.DOMAIN, outputs=2,
                             out=[name + "_out", name + "_sum"], prologue="skip_rms_norm",
                             epsilon=float(epsilon), **attributes)
        return y, total


def q8_1_round_trip(x: np.ndarray) -> np.ndarray:
    """What ``MatMulQ4_1`` with ``activations="q8_1"`` multiplies instead of ``x`` (float32, last
    axis a multiple of 32): per block of 32, d = amax / 127 and x' = d * rint(x * (127 / amax)),
    ties to even, in float32; a block of zeros stays zero."""
    blocks = x.astype(np.float32).reshape(*x.shape[:-1], -1, Q4_BLOCK)
    amax = np.abs(blocks).max(axis=-1, keepdims=True)
    safe = np.where(amax > 0, amax, np.float32(1))
    codes = np.clip(np.rint(blocks * (np.float32(127) / safe)), -127, 127)
    rounded = np.where(amax > 0, (amax / np.float32(127)) * codes, np.float32(0))
    return rounded.astype(np.float32).reshape(x.shape)


def set_q4_activations(model: onnx.ModelProto, activations: str) -> int:
    """Sets the ``activations`` attribute of every ``MatMulQ4_1`` node (``"f32"`` removes it): with
    ``"q8_1"`` the kernel rounds each block of 32 inputs to 8-bit codes first (``q8_1_round_trip``),
    llama.cpp's pairing for Q4_1, so that one token's products are integer dot products. Returns
    how many nodes it set."""
    if activations not in Q4_ACTIVATIONS:
        raise DecoderBuildError(f"activations {activations!r}: expected one of {Q4_ACTIVATIONS}")
    count = 0
    for node in model.graph.node:
        if node.op_type != AeronavQ41Linear.OPERATOR or node.domain != AeronavQ41Linear.DOMAIN:
            continue
        kept = [a for a in node.attribute if a.name != "activations"]
        del node.attribute[:]
        node.attribute.extend(kept)
        if activations != "f32":
            node.attribute.append(onnx.helper.make_attribute("activations", activations))
        count += 1
    if count == 0:
        raise DecoderBuildError(f"no {AeronavQ41Linear.OPERATOR} node to set activations on")
    return count


def stacked_linear(linear, x: str, name: str, parts: list[tuple[np.ndarray, tuple | None]], **attributes) -> str:
    """Linear layers that read the same `x` as one layer over their rows stacked along N: each output
    column is the same dot product, and one kernel call (with one block-offset correction) replaces
    several small ones, whose per-call cost dominates decoding one token. ``attributes`` go to the
    4-bit layer's operator."""
    weight = np.concatenate([w for w, _ in parts], axis=0)
    raws = [raw for _, raw in parts]
    if all(raw is None for raw in raws):
        return linear(x, name, weight, **attributes)
    if any(raw is None for raw in raws):
        raise DecoderBuildError(f"{name}: stacking 4-bit layers with layers that are not Q4_1")
    return linear(x, name, weight, tuple(np.concatenate([r[j] for r in raws], axis=0) for j in range(3)),
                  **attributes)


def fused_q4(g: GraphBuilder, linear: "Q4Linear", x: str, name: str, parts: list[tuple[np.ndarray, tuple]]) -> list[str]:
    """`stacked_linear`, split back into one output per layer."""
    if len(parts) == 1 or any(raw is None for _, raw in parts):
        return [linear(x, f"{name}.{i}", w, raw) for i, (w, raw) in enumerate(parts)]
    y = stacked_linear(linear, x, name, parts)
    sizes = [w.shape[0] for w, _ in parts]
    return g.op("Split", [y, g.const(sizes)], name=name + "_split", outputs=len(parts), axis=-1)


# --- graph -----------------------------------------------------------------------------------------

def io_specs(config: LlamaConfig) -> tuple[list[dict], list[dict]]:
    """Manifest input/output specs, in graph order."""
    kv = ["batch", config.kv_heads, "past_seq", config.head_dim]
    inputs = [
        {"name": "input_ids", "dtype": "int64", "shape": ["batch", "seq"]},
        {"name": "attention_mask", "dtype": "int64", "shape": ["batch", "total_seq"]},
        {"name": "position_ids", "dtype": "int64", "shape": ["batch", "seq"]},
    ]
    outputs = [{"name": "logits", "dtype": "float32", "shape": ["batch", 1, config.vocab]}]
    for i in range(config.layers):
        for part in ("key", "value"):
            inputs.append({"name": f"past_key_values.{i}.{part}", "dtype": "float32", "shape": kv})
            outputs.append({"name": f"present.{i}.{part}", "dtype": "float32",
                            "shape": ["batch", config.kv_heads, "total_seq", config.head_dim]})
    return inputs, outputs


ATTENTION_KINDS = ("fused", "ops")
# Which kernel runs a fused layer attention: ONNX Runtime's com.microsoft.GroupQueryAttention, or
# aeronav's ai.aeronav.CachedAttention (runtime/core/src/attention.rs), which takes the same inputs.
ATTENTION_OPS = ("onnxruntime", "aeronav")
Q4_KERNELS = ("matmulnbits", "aeronav")
Q4_ACTIVATIONS = ("f32", "q8_1")


def build_decoder(reader: gguf.GGUFReader, quantised: bool = False, q4_zero_points: str = "uint8",
                  q4_accuracy_level: int | None = None,
                  attention: str = "fused", q4_kernel: str = "matmulnbits",
                  attention_op: str = "onnxruntime",
                  swiglu_epilogue: bool = True, attention_rows: bool = True,
                  norm_prologue: bool = True) -> tuple[onnx.ModelProto, LlamaConfig]:
    """The decoder graph. ``attention="fused"`` runs each layer's rotary embedding, cache append and
    grouped-query attention as one com.microsoft ``GroupQueryAttention`` node; ``"ops"`` spells
    them out in standard ONNX operators (about 30 nodes a layer, whose per-node cost dominated
    decoding one token). Both keep the interface above, padding included: the fused kernel masks
    causally itself and takes the padding mask as an additive ``attention_bias``. With ``quantised``,
    ``q4_kernel`` picks ONNX Runtime's ``MatMulNBits`` (``Q4Linear``) or aeronav's own operator
    (``AeronavQ41Linear``). ``attention_op="aeronav"`` (fused only) gives each layer's attention to
    aeronav's ``ai.aeronav.CachedAttention``, with the inputs GroupQueryAttention takes here. With
    aeronav's 4-bit operator and ``swiglu_epilogue`` (fused only), each feed-forward's gate and up
    layers are one ``MatMulQ4_1`` with ``epilogue="swiglu"``, which gives silu(gate) * up itself:
    no split, activation and product nodes (three per layer, whose per-node cost on one token is
    about that of the layer's products). With ``attention_rows``, aeronav's attention operator takes
    and gives token rows [B * S, ...], without the two reshapes a layer GroupQueryAttention needs.
    With aeronav's 4-bit operator and ``norm_prologue`` (fused only), the residual sum and RMS norm
    before each layer's qkv and gate/up products (all but the first layer's input norm and the
    final norm) are that product's ``prologue="skip_rms_norm"``, not a
    SkipSimplifiedLayerNormalization node of their own: the same bits, two nodes a layer fewer."""
    if q4_kernel not in Q4_KERNELS:
        raise DecoderBuildError(f"q4_kernel {q4_kernel!r}: expected one of {Q4_KERNELS}")
    if attention not in ATTENTION_KINDS:
        raise DecoderBuildError(f"attention {attention!r}: expected one of {ATTENTION_KINDS}")
    if attention_op not in ATTENTION_OPS or (attention_op == "aeronav" and attention != "fused"):
        raise DecoderBuildError(f"attention_op {attention_op!r}: expected one of {ATTENTION_OPS}, "
                                "and 'aeronav' only with attention='fused'")
    config = read_config(reader)
    weights = dequantised_tensors(reader)
    raw_tensors = {t.name: t for t in reader.tensors}
    if "output.weight" in weights:
        raise DecoderBuildError("GGUF has a separate output.weight; this builder assumes tied embeddings")
    g = GraphBuilder("smollm2_decoder")
    if not quantised:
        linear = Fp32Linear(g)
    elif q4_kernel == "aeronav":
        linear = AeronavQ41Linear(g)
    else:
        linear = Q4Linear(g, q4_zero_points, q4_accuracy_level, flat=attention == "fused")
    c = config
    f32 = np.float32

    in_specs, out_specs = io_specs(config)
    for spec in in_specs:
        g.input(spec["name"], spec["dtype"], spec["shape"])

    embed_tensor = raw_tensors["token_embd.weight"]
    q8_embedding = None
    if quantised and q4_kernel == "aeronav" and embed_tensor.tensor_type == gguf.GGMLQuantizationType.Q8_0:
        q8_embedding = AeronavQ80Embedding(g, *q8_0_blocks(embed_tensor), config.width)
        hidden = q8_embedding.rows("input_ids")
    else:
        embed = g.weight("token_embd.weight", weights["token_embd.weight"])
        hidden = g.op("Gather", [embed, "input_ids"], name="embed_tokens", axis=0)

    seq_len = g.op("Shape", ["input_ids"], name="seq_len", start=1, end=2)
    mask_len = g.op("Shape", ["attention_mask"], name="mask_len", start=1, end=2)
    padding = g.op("Cast", ["attention_mask"], name="mask_bool", to=onnx.TensorProto.BOOL)
    masked = g.const(np.finfo(np.float32).min, f32)
    if attention == "fused":
        # GroupQueryAttention masks causally itself. Its seqlens_k (the last valid slot of each
        # row) describes right padding only, so every row is given the full length and the
        # padding goes in as an additive bias [B, 1, S, T]; its rotary tables cover every
        # position of the context, [context, head_dim / 2].
        batch = g.op("Shape", ["attention_mask"], name="batch", start=0, end=1)
        total_i32 = g.op("Cast", [g.op("Squeeze", [mask_len, g.const([0])], name="mask_len_scalar")],
                         name="total_len_i32", to=onnx.TensorProto.INT32)
        seqlens_k = g.op("Expand", [g.op("Sub", [total_i32, g.const(1, np.int32)], name="last_slot"), batch],
                         name="seqlens_k")
        table = np.outer(np.arange(c.context_length, dtype=np.float64), rope_inv_freq(c).astype(np.float64))
        cos_cache = g.weight("rope_cos_cache", np.cos(table).astype(f32))
        sin_cache = g.weight("rope_sin_cache", np.sin(table).astype(f32))
        row_bias = g.op("Where", [g.op("Unsqueeze", [padding, g.const([1, 2])], name="mask_4d"), g.const(0.0, f32), masked],
                        name="padding_bias_row")  # [B, 1, 1, T]
        bias_shape = g.op("Concat", [batch, g.const([1]), seq_len, mask_len], name="bias_shape", axis=0)
        padding_bias = g.op("Expand", [row_bias, bias_shape], name="padding_bias")
    else:
        # Cache-slot causal mask combined with the padding mask, as an additive bias [B, 1, 1, S, T].
        zero, one = g.const(0), g.const(1)
        past_len = g.op("Shape", ["past_key_values.0.key"], name="past_len", start=2, end=3)
        total_len = g.op("Add", [seq_len, past_len], name="total_len")
        key_slots = g.op("Range", [zero, g.op("Squeeze", [total_len, g.const([0])]), one], name="key_slots")
        query_slots = g.op("Add", [g.op("Range", [zero, g.op("Squeeze", [seq_len, g.const([0])]), one], name="query_range"),
                                   past_len], name="query_slots")
        causal = g.op("LessOrEqual", [key_slots, g.op("Unsqueeze", [query_slots, g.const([1])])], name="causal")  # [S, T]
        allowed = g.op("And", [g.op("Unsqueeze", [padding, g.const([1, 2, 3])], name="mask_5d"), causal],
                       name="allowed")  # [B, 1, 1, S, T]
        bias = g.op("Where", [allowed, g.const(0.0, f32), masked], name="attn_bias")

        # RoPE tables from position_ids: cos/sin [B, 1, S, head_dim] (half-split layout).
        positions = g.op("Cast", ["position_ids"], name="positions_f", to=onnx.TensorProto.FLOAT)
        angles = g.op("Mul", [g.op("Unsqueeze", [positions, g.const([2])]), g.weight("rope_inv_freq", rope_inv_freq(c))],
                      name="rope_angles")
        angles = g.op("Concat", [angles, angles], name="rope_angles_full", axis=-1)
        cos = g.op("Unsqueeze", [g.op("Cos", [angles], name="rope_cos"), g.const([1])])
        sin = g.op("Unsqueeze", [g.op("Sin", [angles], name="rope_sin"), g.const([1])])
    half = c.head_dim // 2

    def rms_norm(x: str, weight_name: str, name: str) -> str:
        squared = g.op("Pow", [x, g.const(2.0, f32)], name=name + "_sq")
        variance = g.op("ReduceMean", [squared], name=name + "_mean", axes=[-1], keepdims=1)
        denom = g.op("Sqrt", [g.op("Add", [variance, g.const(c.rms_eps, f32)], name=name + "_eps")], name=name + "_sqrt")
        normed = g.op("Div", [x, denom], name=name + "_div")
        return g.op("Mul", [normed, g.weight(weight_name, weights[weight_name])], name=name)

    def rotate(x: str, name: str) -> str:
        first, second = g.op("Split", [x, g.const([half, half])], name=name + "_split", outputs=2, axis=-1)
        rotated = g.op("Concat", [g.op("Neg", [second], name=name + "_neg"), first], name=name + "_rot", axis=-1)
        return g.op("Add", [g.op("Mul", [x, cos], name=name + "_cos"), g.op("Mul", [rotated, sin], name=name + "_sin")],
                    name=name)

    def raw_of(name):
        if not quantised:
            return None
        tensor = raw_tensors[name]
        return q4_1_blocks(tensor) if tensor.tensor_type == gguf.GGMLQuantizationType.Q4_1 else None

    def gated_down(gate: str, up: str, n: dict, p: str) -> str:
        """down_proj(SiLU(gate) * up)."""
        act = g.op("Mul", [gate, g.op("Sigmoid", [gate], name=p + "gate_sigmoid")], name=p + "silu")
        return linear(g.op("Mul", [act, up], name=p + "gated"), p + "down_proj", weights[n["ffn_down"]], raw_of(n["ffn_down"]))

    def feed_forward(hidden: str, n: dict, p: str) -> str:
        x = rms_norm(hidden, n["ffn_norm"], p + "post_attention_norm")
        if quantised:
            gate, up = fused_q4(g, linear, x, p + "gate_up_proj",
                                [(weights[n["ffn_gate"]], raw_of(n["ffn_gate"])), (weights[n["ffn_up"]], raw_of(n["ffn_up"]))])
        else:
            gate = linear(x, p + "gate_proj", weights[n["ffn_gate"]], raw_of(n["ffn_gate"]))
            up = linear(x, p + "up_proj", weights[n["ffn_up"]], raw_of(n["ffn_up"]))
        return g.op("Add", [hidden, gated_down(gate, up, n, p)], name=p + "ffn_residual")

    def finish(flat: str) -> tuple[onnx.ModelProto, LlamaConfig]:
        """The tied lm_head over the last position of each row of the final normed token rows
        [B * S, width], and the model. Only the last position picks the next token; the lm_head of
        every prompt position was a third of a 131-token prefill."""
        rows_shape = g.op("Concat", [g.op("Shape", ["input_ids"], name="ids_batch", start=0, end=1), g.const([-1, c.width])],
                          name="final_rows_shape", axis=0)
        per_row = g.op("Reshape", [flat, rows_shape], name="final_rows")  # [B, S, width]
        last = g.op("Reshape", [g.op("Gather", [per_row, g.const([-1])], name="final_last", axis=1),  # [B, 1, width]
                                g.const([-1, c.width])], name="final_last_rows")  # [B, width]
        if q8_embedding is not None:
            logits = q8_embedding.logits(last)
        else:
            logits = g.op("Gemm", [last, embed], name="lm_head", transB=1)  # tied: reuse the embedding matrix
        g.op("Unsqueeze", [logits, g.const([1])], name="logits_3d", out="logits")
        for spec in out_specs:
            g.outputs.append(onnx.helper.make_tensor_value_info(
                spec["name"], onnx.TensorProto.FLOAT, spec["shape"]))
        extra = {"com.microsoft": 1} if quantised or attention == "fused" else None
        kind = " — fp32"
        if (quantised and q4_kernel == "aeronav") or attention_op == "aeronav":
            extra = {**(extra or {}), AeronavQ41Linear.DOMAIN: 1}
        if quantised and q4_kernel == "aeronav":
            kind = " — 4-bit ai.aeronav.MatMulQ4_1" + (", 8-bit ai.aeronav.MatMulQ8_0 output" if q8_embedding else "")
        elif quantised:
            kind = " — 4-bit MatMulNBits"
        if attention_op == "aeronav":
            kind += ", ai.aeronav.CachedAttention"
        doc = "SmolLM2-135M-Instruct decoder with KV cache, converted from GGUF Q4_1 (aeronav builder)"
        return g.model(extra_opsets=extra, doc=doc + kind), config

    def qkv_weights(n: dict) -> list[tuple[np.ndarray, tuple | None]]:
        wq = unpermute_rows(weights[n["attn_q"]], c.heads)
        wk = unpermute_rows(weights[n["attn_k"]], c.kv_heads)
        raw_q, raw_k = raw_of(n["attn_q"]), raw_of(n["attn_k"])
        if raw_q is not None:
            raw_q = tuple(unpermute_rows(a.reshape(a.shape[0], -1), c.heads).reshape(a.shape) for a in raw_q)
            raw_k = tuple(unpermute_rows(a.reshape(a.shape[0], -1), c.kv_heads).reshape(a.shape) for a in raw_k)
        return [(wq, raw_q), (wk, raw_k), (weights[n["attn_v"]], raw_of(n["attn_v"]))]

    def skip_norm(hidden: str, delta: str, weight_name: str, name: str) -> tuple[str, str]:
        """RMS norm of hidden + delta, and that sum: one com.microsoft node."""
        normed, total = g.op("SkipSimplifiedLayerNormalization", [hidden, delta, g.weight(weight_name, weights[weight_name])],
                             name=name, domain="com.microsoft", outputs=4,
                             out=[name + "_out", "", "", name + "_sum"], epsilon=c.rms_eps)[::3]
        return normed, total

    if attention == "fused":
        # Token rows [B * S, width] throughout, so each 4-bit layer's block-offset correction is a
        # Gemm that adds into the kernel's output; [B, S, ...] only around the attention.
        rows = g.op("Reshape", [hidden, g.const([-1, c.width])], name="token_rows")
        rows_attention = attention_op == "aeronav" and attention_rows
        if not rows_attention:
            batch_seq = g.op("Shape", ["input_ids"], name="batch_seq")
            per_token = g.op("Concat", [batch_seq, g.const([-1])], name="per_token_shape", axis=0)
        x = rms_norm(rows, layer_names(0)["attn_norm"], "layers.0.input_norm")
        delta = None
        prologue = norm_prologue and isinstance(linear, AeronavQ41Linear)

        def normed_linear(hidden: str, delta: str, weight_name: str, norm_name: str, name: str, parts,
                          **attributes) -> tuple[str, str]:
            """skip_norm, then stacked_linear over the normed rows: one node where the prologue can
            take the norm. Returns the products and the residual sum."""
            raws = [raw for _, raw in parts]
            if prologue and all(raw is not None for raw in raws):
                weight = np.concatenate([w for w, _ in parts], axis=0)
                raw = tuple(np.concatenate([r[j] for r in raws], axis=0) for j in range(3))
                return linear.normed(hidden, delta, g.weight(weight_name, weights[weight_name]), c.rms_eps,
                                     name, weight, raw, **attributes)
            x, total = skip_norm(hidden, delta, weight_name, norm_name)
            return stacked_linear(linear, x, name, parts, **attributes), total

        for i in range(c.layers):
            n = layer_names(i)
            p = f"layers.{i}."
            if delta is None:
                qkv = stacked_linear(linear, x, p + "qkv_proj", qkv_weights(n))
            else:
                qkv, rows = normed_linear(rows, delta, n["attn_norm"], p + "input_norm", p + "qkv_proj", qkv_weights(n))
            # aeronav's operator takes the token rows as they are; GroupQueryAttention wants [B, S, ...].
            tokens = qkv if rows_attention else g.op("Reshape", [qkv, per_token], name=p + "qkv_tokens")
            inputs = [tokens, "", "",
                      f"past_key_values.{i}.key", f"past_key_values.{i}.value", seqlens_k, total_i32,
                      cos_cache, sin_cache, "", padding_bias]
            outputs = [p + "context", f"present.{i}.key", f"present.{i}.value"]
            if attention_op == "aeronav":
                # Always rotary, in GroupQueryAttention's half-split layout; the output is token rows.
                context, _, _ = g.op("CachedAttention", inputs, name=p + "attention", domain=AeronavQ41Linear.DOMAIN,
                                     outputs=3, out=outputs, num_heads=c.heads, kv_num_heads=c.kv_heads)
                if not rows_attention:
                    context = g.op("Reshape", [context, g.const([-1, c.width])], name=p + "context_rows")
            else:
                context, _, _ = g.op("GroupQueryAttention", inputs, name=p + "attention", domain="com.microsoft",
                                     outputs=3, out=outputs, num_heads=c.heads, kv_num_heads=c.kv_heads,
                                     do_rotary=1, rotary_interleaved=0)
                context = g.op("Reshape", [context, g.const([-1, c.width])], name=p + "context_rows")
            attn = linear(context, p + "o_proj", weights[n["attn_output"]], raw_of(n["attn_output"]))
            gate_up = [(weights[n["ffn_gate"]], raw_of(n["ffn_gate"])), (weights[n["ffn_up"]], raw_of(n["ffn_up"]))]
            if swiglu_epilogue and isinstance(linear, AeronavQ41Linear) and all(raw is not None for _, raw in gate_up):
                gated, rows = normed_linear(rows, attn, n["ffn_norm"], p + "post_attention_norm", p + "gate_up_proj",
                                            gate_up, epilogue="swiglu")
                delta = linear(gated, p + "down_proj", weights[n["ffn_down"]], raw_of(n["ffn_down"]))
            else:
                x, rows = skip_norm(rows, attn, n["ffn_norm"], p + "post_attention_norm")
                gate, up = g.op("Split", [stacked_linear(linear, x, p + "gate_up_proj", gate_up),
                                          g.const([c.ffn, c.ffn])], name=p + "gate_up_split", outputs=2, axis=-1)
                delta = gated_down(gate, up, n, p)
        flat, _ = skip_norm(rows, delta, "output_norm.weight", "final_norm")
        return finish(flat)

    scale = f32(1.0 / np.sqrt(c.head_dim))
    for i in range(c.layers):
        n = layer_names(i)
        p = f"layers.{i}."
        x = rms_norm(hidden, n["attn_norm"], p + "input_norm")
        parts = qkv_weights(n)
        if quantised:
            q, k, v = fused_q4(g, linear, x, p + "qkv_proj", parts)
        else:
            q, k, v = (linear(x, p + f"{part}_proj", w, raw) for part, (w, raw) in zip("qkv", parts))
        q = g.op("Transpose", [g.op("Reshape", [q, g.const([0, 0, c.heads, c.head_dim])])], perm=[0, 2, 1, 3], name=p + "q_heads")
        k = g.op("Transpose", [g.op("Reshape", [k, g.const([0, 0, c.kv_heads, c.head_dim])])], perm=[0, 2, 1, 3], name=p + "k_heads")
        v = g.op("Transpose", [g.op("Reshape", [v, g.const([0, 0, c.kv_heads, c.head_dim])])], perm=[0, 2, 1, 3], name=p + "v_heads")
        q = rotate(q, p + "q_rope")
        k = rotate(k, p + "k_rope")
        present_k = g.op("Concat", [f"past_key_values.{i}.key", k], name=p + "present_k", out=f"present.{i}.key", axis=2)
        present_v = g.op("Concat", [f"past_key_values.{i}.value", v], name=p + "present_v", out=f"present.{i}.value", axis=2)
        # GQA without copying the cache: query heads h = kv * group + r share kv head `kv`.
        q = g.op("Mul", [q, g.const(scale, f32)], name=p + "q_scaled")
        q = g.op("Reshape", [q, g.const([0, c.kv_heads, c.group, -1, c.head_dim])], name=p + "q_groups")
        k_t = g.op("Unsqueeze", [g.op("Transpose", [present_k], perm=[0, 1, 3, 2], name=p + "k_t"), g.const([2])])
        scores = g.op("MatMul", [q, k_t], name=p + "scores")  # [B, kv, group, S, T]
        probs = g.op("Softmax", [g.op("Add", [scores, bias], name=p + "masked")], name=p + "probs", axis=-1)
        context = g.op("MatMul", [probs, g.op("Unsqueeze", [present_v, g.const([2])])], name=p + "context")
        context = g.op("Reshape", [context, g.const([0, c.heads, -1, c.head_dim])], name=p + "context_heads")
        context = g.op("Transpose", [context], perm=[0, 2, 1, 3], name=p + "context_seq")
        context = g.op("Reshape", [context, g.const([0, 0, c.width])], name=p + "context_flat")
        attn = linear(context, p + "o_proj", weights[n["attn_output"]], raw_of(n["attn_output"]))
        hidden = g.op("Add", [hidden, attn], name=p + "attn_residual")
        hidden = feed_forward(hidden, n, p)

    hidden = rms_norm(hidden, "output_norm.weight", "final_norm")
    return finish(g.op("Reshape", [hidden, g.const([-1, c.width])], name="final_flat"))


def check_aeronav_q4_weights(model: onnx.ModelProto, reader: gguf.GGUFReader) -> int:
    """Every ``ai.aeronav.MatMulQ4_1`` layer of ``model`` dequantised from its packed initializers
    (d * q + m in f32, as the kernel computes it) against the GGUF's own dequantisation of the same
    rows, stacked as the graph stacks them, and the ``ai.aeronav.MatMulQ8_0`` output layer's
    (d * q) against the token embedding's; raises unless they are equal. Returns the layers checked."""
    weights = dequantised_tensors(reader)
    inits = {t.name: t for t in model.graph.initializer}
    config = read_config(reader)
    checked = 0
    for node in model.graph.node:
        if node.op_type == AeronavQ80Embedding.OPERATOR:
            codes = onnx.numpy_helper.to_array(inits[node.input[1]]).astype(np.float32)
            scales = onnx.numpy_helper.to_array(inits[node.input[2]])
            got = (scales[..., None] * codes).reshape(codes.shape[0], -1)
            if not np.array_equal(got, weights["token_embd.weight"]):
                raise DecoderBuildError(f"{node.name}: Q8_0 weights differ from the GGUF's token embedding")
            checked += 1
        if node.op_type != AeronavQ41Linear.OPERATOR:
            continue
        codes = onnx.numpy_helper.to_array(inits[node.input[1]])
        scale_min = onnx.numpy_helper.to_array(inits[node.input[2]])
        q = np.concatenate([codes & 0x0F, codes >> 4], axis=-1).astype(np.float32)
        got = (scale_min[..., :1] * q + scale_min[..., 1:]).reshape(codes.shape[0], -1)
        layer, proj = node.name.split(".")[1], node.name.split(".")[2]
        n = layer_names(int(layer))
        parts = {"qkv_proj": [("attn_q", config.heads), ("attn_k", config.kv_heads), ("attn_v", None)],
                 "gate_up_proj": [("ffn_gate", None), ("ffn_up", None)],
                 "o_proj": [("attn_output", None)], "down_proj": [("ffn_down", None)]}[proj]
        want = np.concatenate([unpermute_rows(weights[n[key]], heads) if heads else weights[n[key]]
                               for key, heads in parts], axis=0).astype(np.float32)
        if got.shape != want.shape or not np.array_equal(got, want):
            diff = np.abs(got - want).max() if got.shape == want.shape else f"shape {got.shape} against {want.shape}"
            raise DecoderBuildError(f"{node.name}: packed Q4_1 weights differ from the GGUF's ({diff})")
        checked += 1
    if checked == 0:
        raise DecoderBuildError(f"no {AeronavQ41Linear.OPERATOR} layer in the graph")
    return checked


def save_with_external_data(model: onnx.ModelProto, path: Path, data_name: str) -> None:
    data_path = path.parent / data_name
    if data_path.exists():
        data_path.unlink()  # onnx appends to an existing data file
    onnx.save_model(model, str(path), save_as_external_data=True, all_tensors_to_one_file=True,
                    location=data_name, size_threshold=1024, convert_attribute=False)
