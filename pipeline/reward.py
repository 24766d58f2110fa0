"""Stage 3: the reward model, learnt from real episodes and their real MiniWoB++ rewards.

No rule about any task is written here: each train episode's steps become rows of the reward
role's own prompt (``common.prompts.reward_messages``: objective, the trajectory so far, the page
the step led to), labelled from the task's reward for the whole episode:

- the last step of a successful episode (raw reward 1): score 5, "this action completes the task";
- an earlier step of a successful episode: 4, progress;
- a step of an episode the task ended in failure: 1;
- a step of an episode the step budget cut before the task ended: 2 (no evidence either way).

The search reads value >= ``value_threshold`` (0.9: only a 5) as a goal. Agreement is measured on
the held-out episodes (seeds never trained on): the reward model scores each one's last step, a
5 counts as "success", compared with the task's own verdict; the report gives accuracy, the
confusion counts and the majority-class rate beside it.

With a ``judge`` in the config (an LLM behind an OpenAI-compatible endpoint, the paper's way) no
reward model is trained: the judge is scored for agreement the same way and scores the search.
"""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import Any

from collection.miniwob import MiniWoBEpisode
from common.prompts import REWARD, reward_messages
from common.schemas import HistoryStep
from common.settings import RewardSettings, Settings
from pipeline.config import PipelineConfig
from pipeline.models import reward_backend
from pipeline.training import base_model_path, train_adapter
from pipeline.world_model import split_episodes
from training.progress import ProgressCallback, no_progress
from training.records import over_budget

LABELS = {
    5: "This action completes the task.",
    4: "This action makes progress toward the task.",
    2: "The task is not complete yet.",
    1: "This action does not accomplish the task.",
}


def step_label(episode: MiniWoBEpisode, index: int) -> int:
    if episode.success:
        return 5 if index == len(episode.steps) - 1 else 4
    return 1 if episode.done else 2


def trajectory(episode: MiniWoBEpisode, upto: int) -> list[HistoryStep]:
    return [
        HistoryStep(observation=s.observation_before, url=s.url_before, action=s.action)
        for s in episode.steps[: upto + 1]
    ]


def reward_rows(episodes: list[MiniWoBEpisode]) -> list[dict[str, Any]]:
    rows = []
    for episode in episodes:
        for i, step in enumerate(episode.steps):
            score = step_label(episode, i)
            messages = reward_messages(
                episode.objective, trajectory(episode, i), step.observation_after, step.url_after
            )
            reply = f"Reason: {LABELS[score]}\nScore: {score}"
            rows.append(
                {
                    "messages": [*messages, {"role": "assistant", "content": reply}],
                    "kind": "reward",
                    "prompt_version": REWARD.version,
                    "source": {"task_id": episode.task_id, "seed": episode.seed, "step": i, "score": score},
                }
            )
    return rows


def run_reward(
    config: PipelineConfig,
    collected: dict[str, Any],
    run_dir: Path,
    on_progress: ProgressCallback = no_progress,
) -> dict[str, Any]:
    from common.prompts.fit import load_token_counter

    started = time.perf_counter()
    if config.judge is not None:  # the judge is the reward model: nothing to train
        judge = f"{config.judge.backend}/{config.judge.model}"
        return {"judge": judge, "adapter": None, "rows": 0, "wall_s": 0.0}
    train, _ = split_episodes(config, collected["episodes_file"])
    count = load_token_counter(base_model_path(config))
    rows = [r for r in reward_rows(train) if not over_budget(r["messages"], config.train.max_length, count)]
    if not rows:
        raise RuntimeError("no reward rows fit the token budget")
    data = run_dir / "data" / "reward" / "reward.jsonl"
    data.parent.mkdir(parents=True, exist_ok=True)
    tmp = data.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(r, ensure_ascii=False) + "\n" for r in rows), encoding="utf-8")
    tmp.replace(data)
    labels: dict[str, int] = {}
    for r in rows:
        key = str(r["source"]["score"])
        labels[key] = labels.get(key, 0) + 1
    trained = train_adapter(
        config, "reward", [data], run_dir / "adapters" / "reward", config.train.reward_steps, on_progress
    )
    return {
        "dataset": str(data),
        "rows": len(rows),
        "labels": labels,
        **trained,
        "wall_s": time.perf_counter() - started,
    }


def balanced(episodes: list[MiniWoBEpisode], limit: int) -> list[MiniWoBEpisode]:
    """The first ``limit`` episodes taking each task in turn (so every task is represented)."""
    by_task: dict[str, list[MiniWoBEpisode]] = {}
    for episode in episodes:
        by_task.setdefault(episode.task_id, []).append(episode)
    queues = list(by_task.values())
    out: list[MiniWoBEpisode] = []
    while len(out) < limit and any(queues):
        for queue in queues:
            if queue and len(out) < limit:
                out.append(queue.pop(0))
    return out


def run_agreement(
    config: PipelineConfig, collected: dict[str, Any], reward: dict[str, Any]
) -> dict[str, Any]:
    """The reward model's verdict on the held-out episodes' last steps against the real reward."""
    from evaluation.models import Meter, MeteredScorer, RoleScorer, roles_from_settings
    from services.search.mcts.interfaces import ScoreInput

    _, held = split_episodes(config, collected["episodes_file"])
    held = balanced([e for e in held if e.steps], config.reward.episodes)
    settings = Settings(
        _env_file=None,
        reward=RewardSettings(llm=reward_backend(config, reward, config.reward.max_tokens)),
    )

    async def go() -> tuple[list[Any], dict[str, Any]]:
        meter = Meter()
        roles = roles_from_settings(settings, ("reward",), meter)
        scorer = MeteredScorer(RoleScorer(roles.reward.score), meter)  # type: ignore[union-attr]
        out = []
        try:
            for n, episode in enumerate(held):
                last = episode.steps[-1]
                item = ScoreInput(
                    trajectory=trajectory(episode, len(episode.steps) - 1),
                    observation=last.observation_after,
                    url=last.url_after,
                    seed=config.seed + n,
                )
                out.append((await scorer.score(episode.objective, [item]))[0])
        finally:
            await roles.aclose()
        return out, meter.to_dict()

    started = time.perf_counter()
    scores, calls = asyncio.run(go())
    rows = []
    tp = fp = tn = fn = failed = 0
    for episode, score in zip(held, scores, strict=True):
        if isinstance(score, Exception):
            failed += 1
            predicted = None
        else:
            predicted = score.score == 5
        real = episode.success
        if predicted is None:
            pass
        elif predicted and real:
            tp += 1
        elif predicted:
            fp += 1
        elif real:
            fn += 1
        else:
            tn += 1
        rows.append(
            {
                "task_id": episode.task_id,
                "seed": episode.seed,
                "real_success": real,
                "score": None if isinstance(score, Exception) else score.score,
                "error": str(score)[:200] if isinstance(score, Exception) else None,
            }
        )
    n = len(held)
    positives = sum(e.success for e in held)
    return {
        "episodes": n,
        "agreement": (tp + tn) / n if n else None,  # a failed score counts as disagreement
        "tp": tp,
        "fp": fp,
        "tn": tn,
        "fn": fn,
        "failed": failed,
        "real_successes": positives,
        "majority_rate": max(positives, n - positives) / n if n else None,
        "calls": calls,
        "rows": rows,
        "wall_s": time.perf_counter() - started,
    }
