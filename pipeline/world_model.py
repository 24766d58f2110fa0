"""Stage 2: world-model data from the train episodes, the world-model adapter, and its fidelity.

The rows are ``training.world_model``'s (the service's own prompt and reply format) built from the
train episodes' executed steps, with the task's utterance as the objective, because the search
always sends one. Fidelity: the trained world model and the copy-the-page floor
(``evaluation.fidelity.CopyPageWorldModel``) predict the held-out episodes' real transitions, and
both are scored against the real next pages (``evaluation.fidelity``).
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path
from typing import Any

from collection.miniwob import MiniWoBEpisode, load_episodes
from common.settings import Settings, WorldModelSettings
from pipeline.config import PipelineConfig
from pipeline.models import local_backend
from pipeline.training import base_model_path, train_adapter
from training.progress import ProgressCallback, no_progress
from training.transitions import Transition


def split_episodes(
    config: PipelineConfig, episodes_file: str
) -> tuple[list[MiniWoBEpisode], list[MiniWoBEpisode]]:
    """(train, held-out) episodes by seed (see ``pipeline.collect.is_holdout``)."""
    from pipeline.collect import is_holdout

    episodes = load_episodes(episodes_file)
    train = [e for e in episodes if not is_holdout(config, e.seed)]
    held = [e for e in episodes if is_holdout(config, e.seed)]
    return train, held


def episode_transitions(episodes: list[MiniWoBEpisode]) -> list[Transition]:
    return [
        Transition(
            url_before=s.url_before,
            observation_before=s.observation_before,
            action=s.action,
            url_after=s.url_after,
            observation_after=s.observation_after,
            objective=e.objective,
            source=f"miniwob:{e.task_id}:{e.seed}#{i}",
        )
        for e in episodes
        for i, s in enumerate(e.steps)
        if s.ok
    ]


def run_world_model(
    config: PipelineConfig,
    collected: dict[str, Any],
    run_dir: Path,
    on_progress: ProgressCallback = no_progress,
) -> dict[str, Any]:
    from common.prompts.fit import load_token_counter
    from training.world_model import build_world_model

    started = time.perf_counter()
    train, _ = split_episodes(config, collected["episodes_file"])
    data_dir = run_dir / "data" / "world_model"
    count = load_token_counter(base_model_path(config))
    report = build_world_model(
        episode_transitions(train), data_dir, max_tokens=config.train.max_length, count=count
    )
    rows = report.counts.get("world_model", 0)
    if rows == 0:
        raise RuntimeError(f"no world-model rows from the train episodes (dropped: {dict(report.dropped)})")
    trained = train_adapter(
        config,
        "world_model",
        [data_dir / "world_model.jsonl"],
        run_dir / "adapters" / "world_model",
        config.train.world_model_steps,
        on_progress,
    )
    return {
        "dataset": str(data_dir / "world_model.jsonl"),
        "rows": rows,
        "dropped": dict(report.dropped),
        **trained,
        "wall_s": time.perf_counter() - started,
    }


def run_fidelity(config: PipelineConfig, collected: dict[str, Any], wm: dict[str, Any]) -> dict[str, Any]:
    """The trained world model and the copy floor on held-out real transitions (first N)."""
    from evaluation.fidelity import CopyPageWorldModel, RealTransition, evaluate_fidelity
    from evaluation.models import Meter, MeteredPredictor, RolePredictor, roles_from_settings

    _, held = split_episodes(config, collected["episodes_file"])
    transitions = [
        RealTransition(
            source=t.source,
            objective=t.objective,
            url_before=t.url_before,
            observation_before=t.observation_before,
            action=t.action,
            url_after=t.url_after,
            observation_after=t.observation_after,
        )
        for t in episode_transitions(held)
    ][: config.fidelity.transitions]
    if not transitions:
        return {"transitions": 0, "note": "no held-out transitions"}
    settings = Settings(
        _env_file=None,
        world_model=WorldModelSettings(
            llm=local_backend(config, "world_model", wm["adapter"], config.fidelity.max_tokens)
        ),
    )

    async def go() -> dict[str, Any]:
        meter = Meter()
        roles = roles_from_settings(settings, ("world_model",), meter)
        try:
            trained = await evaluate_fidelity(
                transitions,
                MeteredPredictor(RolePredictor(roles.world_model.predict), meter),  # type: ignore[union-attr]
                None,
                world_model="trained world model",
            )
            calls = meter.to_dict()
            floor = await evaluate_fidelity(transitions, CopyPageWorldModel(), None, world_model="copy floor")
        finally:
            await roles.aclose()
        return {"trained": trained.summary(), "copy_floor": floor.summary(), "calls": calls}

    started = time.perf_counter()
    result = asyncio.run(go())
    return {**result, "transitions": len(transitions), "wall_s": time.perf_counter() - started}
