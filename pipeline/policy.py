"""Stage 5: the policy datasets of the comparison, at an equal number of samples, and their adapters.

- ``synthetic`` (b): the valuable and rollback steps the WebMCTS jobs exported
  (``training.trajectories``), i.e. made in the learnt world;
- ``real`` (c): the steps of the *successful* real episodes of the train seeds (OS-Genesis-style:
  explore the real environment, keep what the task rewarded), in the same policy chat format
  (``common.prompts.policy_messages`` + ``policy_reply``; the random explorer gives no reasoning);
- ``mixed`` (d): half of each.

N is the size of the smaller of (b) and (c) that has any sample; every trained condition gets N
samples drawn with a seeded generator, so the comparison is at an equal number of samples. A
condition without samples is not trained and the report says so. Each adapter is stage 2 of the
curriculum (behaviour cloning) on the base model, after stage 1 on the TextUI data when a teacher
is configured (``pipeline.textui``) and some of its answers survived.
"""

from __future__ import annotations

import json
import random
import time
from pathlib import Path
from typing import Any

from common.prompts import policy_messages, policy_reply
from common.schemas import HistoryStep
from pipeline.config import PipelineConfig
from pipeline.training import base_model_path, train_adapter
from pipeline.world_model import split_episodes
from training.progress import ProgressCallback, no_progress


def real_rows(config: PipelineConfig, collected: dict[str, Any], count: Any) -> list[dict[str, Any]]:
    from common.prompts.fit import fit_policy_chat

    train, _ = split_episodes(config, collected["episodes_file"])
    rows = []
    for episode in (e for e in train if e.success):
        history: list[HistoryStep] = []
        for i, step in enumerate(episode.steps):
            if step.ok:
                messages = [
                    *policy_messages(episode.objective, step.observation_before, step.url_before, history),
                    {"role": "assistant", "content": policy_reply("", step.action)},
                ]
                fitted = fit_policy_chat(messages, max_tokens=config.train.max_length, count=count)
                if fitted is not None:
                    rows.append(
                        {
                            "messages": fitted,
                            "kind": "real",
                            "source": {"task_id": episode.task_id, "seed": episode.seed, "step": i},
                        }
                    )
            history.append(
                HistoryStep(observation=step.observation_before, url=step.url_before, action=step.action)
            )
    return rows


def synthetic_rows(
    config: PipelineConfig, synthesis: dict[str, Any], folder: Path, count: Any
) -> list[dict[str, Any]]:
    from training.trajectories import build_trajectories

    report = build_trajectories(
        [synthesis["export"]], folder, max_tokens=config.train.max_length, count=count
    )
    rows = []
    for kind in report.counts:
        path = folder / f"{kind}.jsonl"
        if path.is_file():
            rows += [
                json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()
            ]
    return rows


def _write(path: Path, rows: list[dict[str, Any]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(r, ensure_ascii=False) + "\n" for r in rows), encoding="utf-8")
    tmp.replace(path)


def run_policy_data(
    config: PipelineConfig, collected: dict[str, Any], synthesis: dict[str, Any], run_dir: Path
) -> dict[str, Any]:
    from common.prompts.fit import load_token_counter

    count = load_token_counter(base_model_path(config))
    data = run_dir / "data"
    pools = {
        "synthetic": synthetic_rows(config, synthesis, data / "trajectories", count),
        "real": real_rows(config, collected, count),
    }
    available = [len(rows) for rows in pools.values() if rows]
    n = min(available) if available else 0
    rng = random.Random(f"{config.seed}:policy-data")
    chosen: dict[str, list[dict[str, Any]]] = {}
    for name, rows in pools.items():
        if rows:
            chosen[name] = rng.sample(rows, n)
    if "synthetic" in chosen and "real" in chosen and n >= 2:
        half = n // 2
        chosen["mixed"] = rng.sample(chosen["synthetic"], half) + rng.sample(chosen["real"], n - half)
    datasets = {}
    for name, rows in chosen.items():
        if name in config.eval.conditions:
            path = data / "policy" / f"{name}.jsonl"
            _write(path, rows)
            datasets[name] = {"path": str(path), "samples": len(rows)}
    return {
        "pool_sizes": {name: len(rows) for name, rows in pools.items()},
        "samples_per_condition": n,
        "datasets": datasets,
        "not_trained": {c: "no samples" for c in config.eval.conditions if c != "base" and c not in datasets},
    }


def run_policy_training(
    config: PipelineConfig,
    name: str,
    dataset: dict[str, Any],
    run_dir: Path,
    textui: dict[str, Any] | None = None,
    on_progress: ProgressCallback = no_progress,
) -> dict[str, Any]:
    started = time.perf_counter()
    files = [Path(f) for f in (textui or {}).get("files", [])]
    trained = train_adapter(
        config,
        f"trajectories-{name}",
        [Path(dataset["path"])],
        run_dir / "adapters" / f"policy-{name}",
        config.train.policy_steps,
        on_progress,
        first=("textui", files, config.train.textui_steps) if files else None,
    )
    return {**trained, "samples": dataset["samples"], "wall_s": time.perf_counter() - started}
