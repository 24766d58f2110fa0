"""The stages in order, each skipped when its record exists (``pipeline.state``).

``run_pipeline(config)`` is what ``websynth pipeline CONFIG`` calls; tests call it directly. A
stage that raises leaves no record, so the next run starts there again (stages that can resume
halfway, the trainer's checkpoints, the noted search jobs and evaluation runs, do so).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common.settings import Settings
from pipeline.config import PipelineConfig
from pipeline.state import RunState

Say = Callable[[str], None]


@dataclass
class PipelineResult:
    run_dir: Path
    report: Path
    stages: dict[str, dict[str, Any] | None]
    skipped: list[str]


def stage_names(config: PipelineConfig) -> list[str]:
    trained = [c for c in config.eval.conditions if c != "base"]
    return [
        "collect",
        *(["textui"] if config.teacher is not None else []),
        "world-model",
        "fidelity",
        "reward",
        "agreement",
        "synthesize",
        "policy-data",
        *(f"train-{c}" for c in trained),
        *(f"eval-{c}" for c in config.eval.conditions),
    ]


def run_pipeline(
    config: PipelineConfig,
    *,
    say: Say = lambda _msg: None,
    on_progress: Callable[[Any], None] = lambda _p: None,
) -> PipelineResult:
    from common.db import make_engine, session_factory
    from common.db.migrate import upgrade
    from pipeline.models import set_threads

    set_threads(config.threads)
    settings = Settings()
    database_url = config.database_url or settings.database_url
    settings = settings.model_copy(update={"database_url": database_url, "output_dir": str(config.run_dir)})
    state = RunState(config.run_dir)
    upgrade(database_url)
    engine = make_engine(database_url)
    sessions = session_factory(engine)
    stages: dict[str, dict[str, Any] | None] = {name: state.done(name) for name in stage_names(config)}
    skipped = [name for name, value in stages.items() if value is not None]

    def stage(name: str, work: Callable[[], dict[str, Any] | None]) -> None:
        if stages.get(name) is not None:
            say(f"{name}: done before, skipped")
            return
        say(f"{name}: running")
        started = time.perf_counter()
        result = work()
        if result is None:  # nothing to do (a condition without samples): no record either
            return
        stages[name] = state.finish(name, result)
        say(f"{name}: done in {time.perf_counter() - started:.0f} s")

    try:
        from pipeline.collect import run_collect
        from pipeline.evaluate import run_evaluation
        from pipeline.policy import run_policy_data, run_policy_training
        from pipeline.reward import run_agreement, run_reward
        from pipeline.synthesize import run_synthesis
        from pipeline.textui import run_textui
        from pipeline.world_model import run_fidelity, run_world_model

        stage("collect", lambda: run_collect(config, sessions, config.run_dir))
        if config.teacher is not None:
            stage("textui", lambda: run_textui(config, stages["collect"], config.run_dir, on_progress))
        stage("world-model", lambda: run_world_model(config, stages["collect"], config.run_dir, on_progress))
        stage("fidelity", lambda: run_fidelity(config, stages["collect"], stages["world-model"]))
        stage("reward", lambda: run_reward(config, stages["collect"], config.run_dir, on_progress))
        stage("agreement", lambda: run_agreement(config, stages["collect"], stages["reward"]))
        stage(
            "synthesize",
            lambda: run_synthesis(
                config, sessions, database_url, stages["collect"], stages["world-model"], stages["reward"],
                state,
                on_job=lambda key, job: say(f"synthesize: job {key} {job['status']}"),
            ),
        )  # fmt: skip
        stage(
            "policy-data",
            lambda: run_policy_data(config, stages["collect"], stages["synthesize"], config.run_dir),
        )
        datasets = stages["policy-data"]["datasets"]  # type: ignore[index]
        for condition in config.eval.conditions:
            if condition != "base" and condition in datasets:
                stage(
                    f"train-{condition}",
                    lambda c=condition: run_policy_training(
                        config, c, datasets[c], config.run_dir, stages.get("textui"), on_progress
                    ),
                )
        for condition in config.eval.conditions:
            trained = stages.get(f"train-{condition}")
            if condition != "base" and trained is None:
                continue
            stage(
                f"eval-{condition}",
                lambda c=condition, t=trained: run_evaluation(
                    config, settings, c, t["adapter"] if t else None, state
                ),
            )
    finally:
        engine.dispose()
        report = write_pipeline_report(config, stages)
    return PipelineResult(config.run_dir, report, stages, skipped)


def write_pipeline_report(config: PipelineConfig, stages: dict[str, dict[str, Any] | None]) -> Path:
    from pipeline.report import write_report

    path = write_report(config, stages, config.run_dir / "report.md")
    if config.report_path is not None:
        write_report(config, stages, config.report_path)
    return path
