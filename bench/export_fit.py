"""How much of an SFT export fits a trainer's context: one export file's records, unfitted and
fitted (``fit_records``, what ``websynth export --max-tokens`` runs) into several budgets side by
side, counted under SmolLM2's tokenizer (or ``--tokenizer``).

    ./websynth demo && .venv/bin/python bench/export_fit.py websynth-out/sft.jsonl [--budgets 1024 2048]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

if __name__ == "__main__" and not __package__:
    sys.path[0] = str(Path(__file__).resolve().parents[1])

from common.llm.smollm2 import ensure_smollm2_checkpoint
from common.prompts.fit import load_token_counter
from services.search.trajectories import ExportStats, fit_records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("export", type=Path, help="a websynth export (JSONL)")
    parser.add_argument("--budgets", type=int, nargs="+", default=[1024, 1536, 2048, 4096])
    parser.add_argument("--tokenizer", type=Path, default=None, help="default: SmolLM2-135M-Instruct")
    args = parser.parse_args()
    count = load_token_counter(args.tokenizer or ensure_smollm2_checkpoint())
    records = [json.loads(line) for line in args.export.read_text(encoding="utf-8").splitlines() if line]
    lengths = sorted(count(r["messages"]) for r in records)
    print(
        f"{len(records)} records, tokens: min {lengths[0]}, median {statistics.median(lengths):.0f}, "
        f"max {lengths[-1]}"
    )
    print("budget  kept  cut  dropped  kept/all  longest")
    for budget in args.budgets:
        stats = ExportStats()
        kept = list(fit_records(records, stats, max_tokens=budget, count=count))
        dropped = sum(stats.dropped.values())
        print(
            f"{budget:6d}  {len(kept):4d}  {stats.fitted:3d}  {dropped:7d}  "
            f"{len(kept) / max(1, len(records)):8.2f}  {stats.longest_tokens}"
        )


if __name__ == "__main__":
    main()
