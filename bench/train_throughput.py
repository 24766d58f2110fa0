"""LoRA training throughput of SmolLM2-135M-Instruct on this machine, at two sequence lengths.

The model and LoRA are the trainer's own (``websynth train``'s defaults: r 16 on the seven
projection layers, AdamW); each optimiser step runs forward, backward and the update on one
sequence of real WebArena page text tokenized to the length. Both lengths run in the same process,
one after the other, after one warm-up step each, under each torch thread count. Printed: tokens
per second of wall time and of this process's CPU time, the ratios between the lengths and between
the thread counts, and the load average (the machine is shared: on a loaded two-core machine two
OpenMP threads spin-wait for each other, so one thread can be faster).

    .venv/bin/python bench/train_throughput.py [--lengths 512 1024] [--steps 4] [--threads 1 2]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch
from peft import LoraConfig, get_peft_model
from transformers import AutoModelForCausalLM, AutoTokenizer

from common.llm.smollm2 import ensure_smollm2_checkpoint
from training.config import DEFAULT_TARGETS

FIXTURE = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "webarena" / "initial_states.jsonl"


def measure(model, optimizer, ids: torch.Tensor, steps: int) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of ``steps`` optimiser steps on ``ids`` (after one warm-up)."""

    def step() -> None:
        loss = model(input_ids=ids, labels=ids).loss
        loss.backward()
        optimizer.step()
        optimizer.zero_grad()

    step()
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        step()
    return time.perf_counter() - wall, time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lengths", type=int, nargs="+", default=[512, 1024])
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument(
        "--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts to compare"
    )
    args = parser.parse_args()
    torch.manual_seed(0)

    path = ensure_smollm2_checkpoint()
    tokenizer = AutoTokenizer.from_pretrained(path)
    text = "\n".join(json.loads(line)["state"] for line in FIXTURE.read_text(encoding="utf-8").splitlines())
    tokens = tokenizer(text, add_special_tokens=False)["input_ids"]
    model = get_peft_model(
        AutoModelForCausalLM.from_pretrained(path, dtype=torch.float32),
        LoraConfig(
            r=16, lora_alpha=32, lora_dropout=0.05, target_modules=DEFAULT_TARGETS, task_type="CAUSAL_LM"
        ),
    )
    model.train()
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)

    print(f"SmolLM2-135M-Instruct + LoRA r16, {args.steps} steps per length and thread count")
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    rates = {}
    for threads in args.threads:
        torch.set_num_threads(threads)
        for length in args.lengths:
            ids = torch.tensor([tokens[:length]])
            wall, cpu = measure(model, optimizer, ids, args.steps)
            done = length * args.steps
            rates[threads, length] = done / wall
            print(
                f"{threads} thread(s), seq {length:>5}: {done / wall:7.1f} tokens/s wall, "
                f"{done / cpu:7.1f} tokens/CPU-s ({wall / args.steps:.2f} s wall per step)"
            )
    a, b = args.lengths[0], args.lengths[-1]
    for threads in args.threads:
        ratio = rates[threads, b] / rates[threads, a]
        print(f"{threads} thread(s): wall tokens/s ratio seq {b} / seq {a}: {ratio:.2f}")
    if len(args.threads) > 1:
        t0, t1 = args.threads[0], args.threads[-1]
        print(f"seq {a}: wall tokens/s ratio {t1} threads / {t0}: {rates[t1, a] / rates[t0, a]:.2f}")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
