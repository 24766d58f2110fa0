"""What a regex constraint costs per generated token in the transformers backend.

SmolLM2-135M-Instruct answers a real WebArena page twice with the same seed, n and max_tokens:
free, and under the policy's action constraint (free reasoning, the summary phrase, then an
action on one of the page's element ids). Printed side by side: CPU seconds of this process per
generated token for each (CPU time, because the machine is shared), their ratio, and whether every
constrained reply matched the pattern. The first constrained call also builds the vocabulary trie;
it is timed separately.

    .venv/bin/python bench/llm_constraint.py [--n 2] [--max-tokens 160] [--chars 1000]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import regex

from common.llm.constraints import TokenTrie
from common.llm.smollm2 import ensure_smollm2_checkpoint
from common.llm.transformers_backend import TransformersBackend
from common.observation import parse_observation, truncate
from services.policy.constraint import action_constraint

FIXTURE = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "webarena" / "initial_states.jsonl"
SYSTEM = (
    "You are a web agent. Think, then end with: "
    "In summary, the next action I will perform is ```click [id]```"
)


async def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2)
    parser.add_argument("--max-tokens", type=int, default=160)
    parser.add_argument("--chars", type=int, default=1000, help="page prefix length in characters")
    args = parser.parse_args()

    backend = TransformersBackend(ensure_smollm2_checkpoint(), device="cpu")
    page = json.loads(FIXTURE.read_text(encoding="utf-8").splitlines()[0])
    text = truncate(page["state"], max_chars=args.chars)
    messages = [{"role": "system", "content": SYSTEM}, {"role": "user", "content": text}]
    constraint = action_constraint(parse_observation(text), args.max_tokens)

    start = time.process_time()
    backend._trie = TokenTrie(backend.tokenizer, backend.network.config.vocab_size)
    trie_s = time.process_time() - start

    per_token: dict[str, float] = {}
    replies: dict[str, list[str]] = {}
    for name, kwargs in (("free", {}), ("constrained", {"constraint": constraint})):
        start = time.process_time()
        generation = await backend.generate(messages, n=args.n, max_tokens=args.max_tokens, seed=0, **kwargs)
        per_token[name] = (time.process_time() - start) / generation.completion_tokens
        replies[name] = generation.texts
    matched = sum(bool(regex.fullmatch(constraint.regex, t)) for t in replies["constrained"])
    print(f"n={args.n}, max_tokens={args.max_tokens}, vocabulary trie built in {trie_s:.2f} CPU s")
    print(f"{'':12}{'CPU s / token':>14}")
    for name, value in per_token.items():
        print(f"{name:12}{value:>14.3f}")
    print(f"ratio constrained/free: {per_token['constrained'] / per_token['free']:.2f}x")
    print(f"constrained replies matching the pattern: {matched}/{args.n}")


if __name__ == "__main__":
    asyncio.run(main())
