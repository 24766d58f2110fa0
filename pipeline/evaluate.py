"""Stage 6: each condition's policy on the held-out seeds of the MiniWoB++ suite.

One evaluation run per condition (``evaluation.runner``: rows in ``eval_runs``/``eval_episodes``,
a JSONL trace per episode), all with the same tasks, the first ``seeds_per_task`` held-out seeds,
the same step budget, constrained decoding and run seed; only the adapter differs. The run id is
noted before the first episode, so a killed stage resumes the same run where it stopped.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from common.settings import Settings
from pipeline.config import PipelineConfig
from pipeline.state import RunState
from pipeline.training import base_model_path


def run_evaluation(
    config: PipelineConfig,
    settings: Settings,
    condition: str,
    adapter: str | None,
    state: RunState,
    on_episode: Callable[[Any], None] | None = None,
) -> dict[str, Any]:
    from common.db import make_engine, session_factory
    from evaluation.metrics import per_task_table
    from evaluation.runner import create_run, run_local
    from evaluation.spec import PolicySpec, RunSpec
    from evaluation.store import EvalStore

    stage = f"eval-{condition}"
    started = time.perf_counter()
    engine = make_engine(settings.database_url)
    try:
        store = EvalStore(session_factory(engine))
        run_id = state.scratch(stage).get("run_id")
        if run_id is None:
            spec = RunSpec(
                suite="miniwob",
                split="heldout",
                policy=PolicySpec(
                    kind="model",
                    backend="transformers",
                    model=f"{config.name}:{condition}",
                    model_path=str(base_model_path(config)),
                    adapter_path=adapter,
                    constrain_actions=True,
                    max_tokens=config.eval.max_tokens,
                    device="cpu",
                ),
                max_steps=config.eval.max_steps,
                seed=config.seed,
                tasks=list(config.tasks),
                seeds_per_task=config.eval.seeds_per_task,
                ks=[1],
            )
            run_id = create_run(store, settings, spec)
            state.note(stage, {"run_id": run_id})
        run_local(store, settings, run_id, on_episode=on_episode)
        outcomes = store.outcomes(run_id)
        rows = per_task_table(outcomes, [1])
        run = store.run(run_id)
        return {
            "eval_run": run_id,
            "status": run.status,
            "adapter": adapter,
            "episodes": run.episodes_done,
            "successes": run.successes,
            "errors": run.errors,
            "per_task": [
                {
                    "task_id": r.task_id,
                    "episodes": r.episodes,
                    "successes": r.successes,
                    "errors": r.errors,
                    "success_rate": r.success_rate,
                    "interval": list(r.interval),
                    "mean_steps": r.mean_steps,
                }
                for r in rows
            ],
            "wall_s": time.perf_counter() - started,
        }
    finally:
        engine.dispose()
