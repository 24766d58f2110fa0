"""Stage 1: real transitions and episodes on MiniWoB++ train seeds (``collection.miniwob``).

The episodes are split by seed: every ``holdout_every``-th seed's episodes are *held out* (never
trained on; they measure the reward model's agreement with the real reward and the world model's
fidelity), the rest are *train* episodes. Its artifacts: the ``collection_runs`` row and its
``transitions`` rows (Postgres), ``collect/episodes.jsonl`` and ``collect/transitions.jsonl``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from pipeline.config import PipelineConfig


def is_holdout(config: PipelineConfig, seed: int) -> bool:
    return (
        seed - config.collect.first_seed
    ) % config.collect.holdout_every == config.collect.holdout_every - 1


def run_collect(
    config: PipelineConfig,
    sessions: sessionmaker[Session],
    run_dir: Path,
    on_episode: Callable[[Any], None] | None = None,
) -> dict[str, Any]:
    from browser_env import BrowserEnv, EnvConfig
    from browser_env.launch import launch_chromium
    from browser_env.miniwob import serve_miniwob
    from collection.miniwob import collect_miniwob
    from collection.store import TransitionStore

    folder = run_dir / "collect"
    folder.mkdir(parents=True, exist_ok=True)
    store = TransitionStore(sessions)
    seeds = list(range(config.collect.first_seed, config.collect.first_seed + config.collect.seeds))
    started = time.perf_counter()
    server = serve_miniwob()
    try:
        with launch_chromium() as running:
            env = BrowserEnv(running.browser, EnvConfig(allowed_hosts=("127.0.0.1",)))
            try:
                run_id, stats = collect_miniwob(
                    env,
                    server,
                    store,
                    config.tasks,
                    seeds,
                    config.collect.steps_per_episode,
                    folder / "episodes.jsonl",
                    seed=config.seed,
                    on_episode=on_episode,
                )
            finally:
                env.close()
    finally:
        server.stop()
    exported = store.export_jsonl(folder / "transitions.jsonl", run_id)
    return {
        "collection_run": run_id,
        "episodes_file": str(folder / "episodes.jsonl"),
        "transitions_file": str(folder / "transitions.jsonl"),
        "transitions": exported,
        "stats": stats,
        "holdout_seeds": [s for s in seeds if is_holdout(config, s)],
        "wall_s": time.perf_counter() - started,
    }
