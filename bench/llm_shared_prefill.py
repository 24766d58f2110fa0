"""What sharing one prompt prefill across the n samples saves in the transformers backend.

The same n samples of SmolLM2-135M-Instruct on a real WebArena page are drawn twice with the same
seed: once the plain way (``generate(num_return_sequences=n)``, which prefills the prompt once per
row) and once the backend's way (one prefill, its key/value cache repeated for the n rows). Printed
side by side: CPU seconds of this process for each (CPU time, not wall time, because the machine is
shared), their ratio, and whether both drew the same tokens.

    .venv/bin/python bench/llm_shared_prefill.py [--n 4] [--chars 2000] [--max-tokens 8] [--repeats 2]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch

from common.llm.smollm2 import ensure_smollm2_checkpoint
from common.llm.transformers_backend import TransformersBackend
from common.observation import truncate

FIXTURE = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "webarena" / "initial_states.jsonl"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=4)
    parser.add_argument("--chars", type=int, default=2000, help="page prefix length in characters")
    parser.add_argument("--max-tokens", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()

    backend = TransformersBackend(ensure_smollm2_checkpoint(), device="cpu")
    page = json.loads(FIXTURE.read_text(encoding="utf-8").splitlines()[0])
    messages = [{"role": "user", "content": truncate(page["state"], max_chars=args.chars)}]
    prompt = backend.tokenizer.apply_chat_template(messages, tokenize=False, add_generation_prompt=True)
    encoded = backend.tokenizer(prompt, return_tensors="pt", add_special_tokens=False)
    common = {
        "do_sample": True,
        "max_new_tokens": args.max_tokens,
        "top_k": 0,
        "top_p": 1.0,
        "eos_token_id": backend.end_ids,
        "pad_token_id": backend.pad_id,
    }

    def plain() -> torch.Tensor:
        return backend.network.generate(**encoded, num_return_sequences=args.n, **common)

    def shared() -> torch.Tensor:
        return backend.network.generate(**backend._rows_with_shared_prefill(encoded, args.n), **common)

    timings: dict[str, list[float]] = {"plain": [], "shared": []}
    outputs: dict[str, torch.Tensor] = {}
    with torch.inference_mode():
        for _ in range(args.repeats):
            for name, run in (("plain", plain), ("shared", shared)):
                torch.manual_seed(0)
                start = time.process_time()
                outputs[name] = run()
                timings[name].append(time.process_time() - start)
    best = {name: min(values) for name, values in timings.items()}
    print(
        f"prompt {encoded['input_ids'].shape[1]} tokens, n={args.n}, {args.max_tokens} new tokens, "
        f"torch threads {torch.get_num_threads()}"
    )
    print(f"{'':8}{'CPU s (best)':>14}")
    for name, value in best.items():
        print(f"{name:8}{value:>14.2f}")
    print(f"ratio plain/shared: {best['plain'] / best['shared']:.2f}x")
    print(f"same tokens: {torch.equal(outputs['plain'], outputs['shared'])}")


if __name__ == "__main__":
    main()
