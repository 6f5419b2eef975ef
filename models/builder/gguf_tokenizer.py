"""Build a Hugging Face ``tokenizer.json`` from a GGUF file's BPE metadata.

The GGUF of SmolLM2 carries the whole byte-level BPE tokenizer (tokens, merges,
token types) but no tokenizer.json. The layout below is the one REFERENCE §3
found to match llama.cpp's own tokenizer: no normalizer, pre-tokenizer
Sequence[Digits(individual_digits), ByteLevel(no prefix space, regex)],
ByteLevel decoder, and every control token registered as a special added token
so ChatML markers are matched before BPE runs.
"""

from __future__ import annotations

from pathlib import Path

import gguf

GGUF_TOKEN_NORMAL = 1
GGUF_TOKEN_CONTROL = 3
GGUF_TOKEN_USER_DEFINED = 4


class TokenizerBuildError(ValueError):
    pass


def field_value(reader: gguf.GGUFReader, key: str):
    field = reader.fields.get(key)
    if field is None:
        raise TokenizerBuildError(f"GGUF metadata has no key {key!r}")
    return field.contents()


def build_tokenizer(reader: gguf.GGUFReader):
    """Return a ``tokenizers.Tokenizer`` equivalent to the GGUF's BPE tokenizer."""
    from tokenizers import AddedToken, Tokenizer, decoders, models, pre_tokenizers

    model_kind = field_value(reader, "tokenizer.ggml.model")
    if model_kind != "gpt2":
        raise TokenizerBuildError(f"tokenizer.ggml.model is {model_kind!r}; only byte-level BPE ('gpt2') is handled")
    tokens = field_value(reader, "tokenizer.ggml.tokens")
    token_types = field_value(reader, "tokenizer.ggml.token_type")
    merges_raw = field_value(reader, "tokenizer.ggml.merges")
    if len(tokens) != len(token_types):
        raise TokenizerBuildError(f"{len(tokens)} tokens but {len(token_types)} token types")
    vocab = {}
    for index, token in enumerate(tokens):
        if token in vocab:
            raise TokenizerBuildError(f"token {token!r} appears twice (ids {vocab[token]} and {index})")
        vocab[token] = index
    merges = []
    for line in merges_raw:
        parts = line.split(" ")
        if len(parts) != 2:
            raise TokenizerBuildError(f"merge {line!r} does not split into two symbols")
        merges.append((parts[0], parts[1]))

    tokenizer = Tokenizer(models.BPE(vocab=vocab, merges=merges, fuse_unk=False, byte_fallback=False))
    tokenizer.pre_tokenizer = pre_tokenizers.Sequence(
        [
            pre_tokenizers.Digits(individual_digits=True),
            pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=True),
        ]
    )
    tokenizer.decoder = decoders.ByteLevel()
    special = [
        AddedToken(tokens[i], special=True, normalized=False, single_word=False, lstrip=False, rstrip=False)
        for i, kind in enumerate(token_types)
        if kind in (GGUF_TOKEN_CONTROL, GGUF_TOKEN_USER_DEFINED)
    ]
    tokenizer.add_special_tokens(special)
    for added in special:
        expected = vocab[added.content]
        found = tokenizer.token_to_id(added.content)
        if found != expected:
            raise TokenizerBuildError(f"special token {added.content!r} got id {found}, GGUF says {expected}")
    if tokenizer.get_vocab_size(with_added_tokens=True) != len(tokens):
        raise TokenizerBuildError(
            f"tokenizer has {tokenizer.get_vocab_size(with_added_tokens=True)} tokens, GGUF has {len(tokens)}"
        )
    return tokenizer


# Hand-checked against REFERENCE §3 (llama.cpp's tokenizer gives the same ids).
KNOWN_ENCODINGS = (
    ("<|im_start|>user\nHi<|im_end|>\n", [1, 4093, 198, 26843, 2, 198]),
)

ROUND_TRIP_TEXTS = (
    "<|im_start|>system\nYou are a helpful AI assistant named SmolLM, trained by Hugging Face<|im_end|>\n"
    "<|im_start|>user\nWhat is the capital of France?<|im_end|>\n<|im_start|>assistant\n",
    "Fly 250 m north-east, then descend to 40.5 m.",
    "  leading spaces, tabs\tand\nnewlines\n\n",
    "Ünïcödé — 東京タワー, Привет, 😀👍",
    "12345678901234567890",
)


def check_tokenizer(tokenizer) -> dict:
    """Known encodings and decode(encode(x)) == x; returns a summary for the build report."""
    for text, ids in KNOWN_ENCODINGS:
        found = tokenizer.encode(text, add_special_tokens=False).ids
        if found != ids:
            raise TokenizerBuildError(f"{text!r} encodes to {found}, expected {ids}")
    for text in ROUND_TRIP_TEXTS:
        ids = tokenizer.encode(text, add_special_tokens=False).ids
        back = tokenizer.decode(ids, skip_special_tokens=False)
        if back != text:
            raise TokenizerBuildError(f"round trip of {text!r} gave {back!r}")
    digits = tokenizer.encode("2048", add_special_tokens=False).tokens
    if digits != ["2", "0", "4", "8"]:
        raise TokenizerBuildError(f"digits are not split individually: {digits}")
    return {"known_encodings": len(KNOWN_ENCODINGS), "round_trips": len(ROUND_TRIP_TEXTS)}


def write_tokenizer(reader: gguf.GGUFReader, out: Path) -> dict:
    tokenizer = build_tokenizer(reader)
    summary = check_tokenizer(tokenizer)
    tokenizer.save(str(out), pretty=False)
    # Reload what was written: the file, not the in-memory object, is what ships.
    from tokenizers import Tokenizer

    summary.update(check_tokenizer(Tokenizer.from_file(str(out))))
    return summary
