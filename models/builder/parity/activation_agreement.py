"""How much rounding the Q4_1 layers' inputs moves SmolLM2's next-token choices, in the numpy GGUF
reference (``gguf_reference.py``): each prompt's greedy continuation with float inputs, then the
whole sequence teacher-forced once per treatment of the inputs, counting the continuation's positions
where the most likely next token stays the same.

    python models/builder/parity/activation_agreement.py --gguf PATH --tokenizer models/default/decoder_tokenizer.json \
        [--new 32]

Treatments: ``q8_1`` (``smollm.q8_1_round_trip``, what ``MatMulQ4_1`` with ``activations="q8_1"``
multiplies) and, as a scale for how fragile the choices are, ``f16`` (the inputs rounded to half
precision, an error about 30 times smaller).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from builder import smollm  # noqa: E402
from gguf_reference import GgufReference, chat_prompt  # noqa: E402

PROMPTS = [
    "What is the capital of France?",
    "Name three animals that live in the ocean.",
    "Explain in one sentence why the sky is blue.",
    "Write a short poem about rain.",
    "How many legs does a spider have?",
    "Give me a tip for learning to cook.",
    "What does a drone pilot check before take-off?",
    "You are a drone pilot talking to your commander.\nYour task: fly to the red-roofed warehouse past the pond\n"
    "Conversation so far:\n(none)\nYou are not sure where to go. Write one short question to the commander about where to fly next.",
    "You are a drone pilot talking to your commander.\nYour task: find the white building next to the parking lot\n"
    "Conversation so far:\nPilot: Is it north of the road?\nCommander: Yes, just past the trees.\n"
    "You are not sure where to go. Write one short question to the commander about where to fly next.",
    "You are a drone pilot talking to your commander.\nYour task: land near the tall tower by the river bend\n"
    "Conversation so far:\n(none)\nYou are not sure where to go. Write one short question to the commander about where to fly next.",
]


TREATMENTS = {
    "q8_1": smollm.q8_1_round_trip,
    "f16": lambda x: x.astype(np.float16).astype(np.float32),
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gguf", required=True, type=Path)
    parser.add_argument("--tokenizer", required=True, type=Path, help="decoder_tokenizer.json")
    parser.add_argument("--new", type=int, default=32, help="tokens of greedy continuation per prompt")
    args = parser.parse_args()
    from tokenizers import Tokenizer

    tokenizer = Tokenizer.from_file(str(args.tokenizer))
    reference = GgufReference(args.gguf)
    counts = {name: [0, 0] for name in TREATMENTS}
    first = {name: 0 for name in TREATMENTS}
    for prompt in PROMPTS:
        ids = tokenizer.encode(chat_prompt(prompt), add_special_tokens=False).ids
        reference.round_inputs = None
        continuation = reference.greedy(ids, args.new, {0, 2})
        sequence = ids + continuation
        logits, _ = reference.forward(sequence[:-1], None, 0)
        base = np.argmax(logits[len(ids) - 1:], axis=-1)
        print(f"{prompt.splitlines()[-1][:60]!r}: {tokenizer.decode(continuation, skip_special_tokens=True)!r}",
              flush=True)
        for name, treat in TREATMENTS.items():
            reference.round_inputs = treat
            treated, _ = reference.forward(sequence[:-1], None, 0)
            same = np.argmax(treated[len(ids) - 1:], axis=-1) == base
            counts[name][0] += int(same.sum())
            counts[name][1] += len(same)
            first[name] += int(same[0])
            if not same[0]:
                row = logits[len(ids) - 1]
                best, second = np.argsort(row)[::-1][:2]
                print(f"  {name}: the first answer token changes; with float inputs its two best, "
                      f"{tokenizer.decode([int(best)])!r} and {tokenizer.decode([int(second)])!r}, are "
                      f"{row[best] - row[second]:.3f} apart")
    for name, (same, total) in counts.items():
        print(f"{name}: {same} of {total} next-token choices unchanged ({100 * same / total:.1f} %); "
              f"first answer token unchanged for {first[name]} of {len(PROMPTS)} prompts")
    return 0


if __name__ == "__main__":
    sys.exit(main())
