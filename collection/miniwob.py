"""MiniWoB++ as a collection source: random exploration from a task's train seed, with its reward.

Each episode starts the task at one seed in the browser (``MiniWoBTask.reset``) and takes up to
``steps_per_episode`` random actions (``collection.explore.choose_action``), stopping when the task
says it is done or the page leaves the task. Executed steps go to the transitions table in the
collector's format (one ``collection_runs`` row for the whole source), and each episode's
objective, steps and real reward go to an episodes JSONL file, which the reward model learns
from and the real-data baseline is cut from. The generator of an episode is
``random.Random(f"{seed}:{task}:{task_seed}")``, so any episode can be replayed alone.
"""

from __future__ import annotations

import json
import random
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from browser_env import BrowserEnv, StaticServer
from browser_env.miniwob import MiniWoBTask
from collection.explore import choose_action
from collection.records import TransitionRecord
from collection.store import TransitionStore


@dataclass
class EpisodeStep:
    url_before: str
    observation_before: str
    action: str
    url_after: str
    observation_after: str
    ok: bool


@dataclass
class MiniWoBEpisode:
    """One explored episode with the task's own verdict (``raw_reward`` 1 is a success)."""

    task_id: str
    seed: int
    objective: str
    steps: list[EpisodeStep] = field(default_factory=list)
    done: bool = False
    raw_reward: float = 0.0
    reason: str | None = None

    @property
    def success(self) -> bool:
        return self.done and self.raw_reward == 1.0

    def to_json(self) -> str:
        return json.dumps({**asdict(self), "success": self.success}, ensure_ascii=False)

    @classmethod
    def from_dict(cls, row: dict[str, Any]) -> MiniWoBEpisode:
        steps = [EpisodeStep(**s) for s in row["steps"]]
        keep = {k: row[k] for k in ("task_id", "seed", "objective", "done", "raw_reward", "reason")}
        return cls(steps=steps, **keep)


def load_episodes(path: str | Path) -> list[MiniWoBEpisode]:
    with open(path, encoding="utf-8") as src:
        return [MiniWoBEpisode.from_dict(json.loads(line)) for line in src if line.strip()]


def explore_episode(
    env: BrowserEnv, task: MiniWoBTask, seed: int, steps: int, rng: random.Random
) -> MiniWoBEpisode:
    """Random actions from the task's start page until it is done, it is left, or ``steps`` run out."""
    before = task.reset(seed)
    episode = MiniWoBEpisode(task.task, seed, task.utterance)
    for _ in range(steps):
        action = choose_action(before.observation, rng, can_go_back=False)
        result = env.step(action)
        after = result.snapshot
        episode.steps.append(
            EpisodeStep(
                before.url, before.text, str(result.action or action), after.url, after.text, result.ok
            )
        )
        before = after
        if env.page.url.split("#")[0].split("?")[0] != task.url:
            episode.reason = f"left the task page (to {env.page.url})"
            break
        reward = task.reward()
        if reward.done:
            episode.done, episode.raw_reward, episode.reason = True, reward.raw_reward, reward.reason
            break
    return episode


def collect_miniwob(
    env: BrowserEnv,
    server: StaticServer,
    store: TransitionStore,
    tasks: Sequence[str],
    seeds: Sequence[int],
    steps_per_episode: int,
    episodes_path: Path,
    *,
    seed: int = 0,
    on_episode: Callable[[MiniWoBEpisode], None] | None = None,
) -> tuple[str, dict[str, Any]]:
    """Explore every (task, seed); returns the collection run id and its counts (saved on the row).

    The episodes file is written to a temporary name and renamed at the end, so a killed run
    leaves no half-written file (a rerun explores again; the transitions table counts repeats).
    """
    run_id = store.start_run(
        seed,
        {
            "source": "miniwob",
            "tasks": list(tasks),
            "seeds": list(seeds),
            "steps_per_episode": steps_per_episode,
            "allowed_hosts": list(env.config.allowed_hosts),
        },
    )
    stats: dict[str, Any] = {"episodes": 0, "steps": 0, "stored": 0, "duplicates": 0, "failed": 0}
    successes: dict[str, int] = {t: 0 for t in tasks}
    tmp = episodes_path.with_suffix(".jsonl.tmp")
    try:
        with tmp.open("w", encoding="utf-8") as out:
            for task_id in tasks:
                task = MiniWoBTask(env, server, task_id)
                for task_seed in seeds:
                    rng = random.Random(f"{seed}:{task_id}:{task_seed}")
                    episode = explore_episode(env, task, task_seed, steps_per_episode, rng)
                    _store_steps(store, run_id, stats, episode, index=stats["episodes"], start_url=task.url)
                    stats["episodes"] += 1
                    successes[task_id] += int(episode.success)
                    out.write(episode.to_json() + "\n")
                    if on_episode is not None:
                        on_episode(episode)
    except BaseException as exc:
        store.finish_run(run_id, "failed", {**stats, "error": f"{type(exc).__name__}: {exc}"})
        tmp.unlink(missing_ok=True)
        raise
    tmp.replace(episodes_path)
    stats["successes"] = successes
    store.finish_run(run_id, "succeeded", stats)
    return run_id, stats


def _store_steps(
    store: TransitionStore,
    run_id: str,
    stats: dict[str, Any],
    episode: MiniWoBEpisode,
    index: int,
    start_url: str,
) -> None:
    for number, step in enumerate(episode.steps):
        stats["steps"] += 1
        if not step.ok:
            stats["failed"] += 1
            continue
        new = store.add(
            TransitionRecord.observed(
                run_id=run_id,
                episode_index=index,
                step_index=number,
                start_url=start_url,
                url_before=step.url_before,
                observation_before=step.observation_before,
                action=step.action,
                url_after=step.url_after,
                observation_after=step.observation_after,
                duration_s=0.0,
            )
        )
        stats["stored" if new else "duplicates"] += 1
