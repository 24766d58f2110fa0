"""Stage 4: WebMCTS jobs on train-seed tasks in the learnt world, then their export.

The three model services run as real HTTP servers on loopback (as ``websynth demo`` runs them):
the policy is the base model (replies constrained to valid actions), the world model and the
reward are the base model with the adapters of stages 2 and 3 (the reward: the judge, when one is
configured). Each job's objective and start
page come from the live task: the task is started at its seed in the browser and its utterance
and first accessibility tree are submitted. Jobs are rows of the search tables (the configured
database); a job id is noted as soon as it exists, so a killed stage resumes the same jobs
(``run_job`` continues a job from its stored tree). Valuable and rollback trajectories are
exported to ``synthesis/export.jsonl`` (``websynth export``'s records).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from contextlib import ExitStack
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from common.settings import PolicySettings, RewardSettings, SearchSettings, Settings, WorldModelSettings
from pipeline.config import PipelineConfig
from pipeline.models import local_backend, reward_backend
from pipeline.state import RunState

STAGE = "synthesize"
TERMINAL = ("succeeded", "failed", "cancelled")


def synthesis_settings(
    config: PipelineConfig, database_url: str, wm_adapter: str, reward: dict[str, Any]
) -> Settings:
    s = config.synthesis
    return Settings(
        _env_file=None,
        database_url=database_url,
        policy=PolicySettings(
            port=0,
            llm=local_backend(config, "policy", None, s.policy_max_tokens),
            constrain_actions=True,
            samples_per_round=s.k,
            max_rounds=1,
        ),
        world_model=WorldModelSettings(
            port=0, llm=local_backend(config, "world_model", wm_adapter, s.world_model_max_tokens)
        ),
        reward=RewardSettings(port=0, llm=reward_backend(config, reward, s.reward_max_tokens)),
        search=SearchSettings(
            iterations=s.iterations,
            max_depth=s.max_depth,
            parallel=s.parallel,
            k=s.k,
            wall_time_s=s.wall_time_s,
            seed=config.seed,
            service_wait_s=60.0,
        ),
    )


def collection_port(collected: dict[str, Any]) -> int:
    """The port the collection served MiniWoB++ on (0 when unknown)."""
    from urllib.parse import urlsplit

    from collection.miniwob import load_episodes

    for episode in load_episodes(collected["episodes_file"]):
        for step in episode.steps:
            return urlsplit(step.url_before).port or 0
    return 0


def start_tasks(config: PipelineConfig, port: int = 0) -> list[dict[str, Any]]:
    """Each (task, train seed) started in the browser: its utterance, URL and first page.

    MiniWoB++ is served on ``port`` when it is free: the collection's, so the start URLs are the
    URLs the world model learnt (a task's page never leaves its URL), not a new random port.
    """
    from browser_env import BrowserEnv, EnvConfig
    from browser_env.launch import launch_chromium
    from browser_env.miniwob import MiniWoBTask, serve_miniwob

    s = config.synthesis
    starts = []
    try:
        server = serve_miniwob(port=port)
    except OSError:
        server = serve_miniwob()
    try:
        with launch_chromium() as running:
            env = BrowserEnv(running.browser, EnvConfig(allowed_hosts=("127.0.0.1",)))
            try:
                for task_id in config.tasks:
                    task = MiniWoBTask(env, server, task_id)
                    for seed in range(s.first_seed, s.first_seed + s.seeds_per_task):
                        snapshot = task.reset(seed)
                        starts.append(
                            {
                                "task_id": task_id,
                                "seed": seed,
                                "objective": task.utterance,
                                "start_url": snapshot.url,
                                "observation": snapshot.text,
                            }
                        )
            finally:
                env.close()
    finally:
        server.stop()
    return starts


def run_synthesis(
    config: PipelineConfig,
    sessions: sessionmaker[Session],
    database_url: str,
    collected: dict[str, Any],
    wm: dict[str, Any],
    reward: dict[str, Any],
    state: RunState,
    on_job: Callable[[str, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    from cli.demo import Ports, start_services
    from services.search.environment import job_environment, memory_page_cache
    from services.search.jobs import JobService
    from services.search.runner import run_job
    from services.search.schemas import JobCreate

    started = time.perf_counter()
    settings = synthesis_settings(config, database_url, wm["adapter"], reward)
    service = JobService(sessions, settings, enqueue=lambda *_: None)
    noted = state.scratch(STAGE)
    starts = noted.get("starts") or start_tasks(config, collection_port(collected))
    state.note(STAGE, {"starts": starts})
    jobs: dict[str, str] = dict(noted.get("jobs", {}))
    with ExitStack() as stack:
        start_services(stack, settings, Ports(0, 0, 0))
        env = job_environment(settings, sessions, open_cache=memory_page_cache)
        for start in starts:
            key = f"{start['task_id']}:{start['seed']}"
            if key not in jobs:
                job = service.submit(
                    JobCreate(
                        objective=start["objective"],
                        start_url=start["start_url"],
                        observation=start["observation"],
                        task_id=key,
                        closing_step=False,  # MiniWoB++ ends on the task's reward, not on a stop
                    )
                )
                jobs[key] = job.id
                state.note(STAGE, {"jobs": jobs})
            if service.get(jobs[key]).status not in TERMINAL:
                asyncio.run(run_job(jobs[key], env, worker_id="pipeline"))
            if on_job is not None:
                on_job(key, service.get(jobs[key]).model_dump())
    folder = state.run_dir / "synthesis"
    folder.mkdir(parents=True, exist_ok=True)
    export = folder / "export.jsonl"
    lines = 0
    with export.with_suffix(".tmp").open("w", encoding="utf-8") as out:
        for job_id in jobs.values():
            # a MiniWoB++ episode ends on the task's own reward, not on `stop [answer]`: a
            # trajectory whose last step completed the task is whole without a closing stop
            for line in service.export_lines(job_id=job_id, unfinished=True):
                if line.strip():
                    out.write(line if line.endswith("\n") else line + "\n")
                    lines += 1
    export.with_suffix(".tmp").replace(export)
    summaries = {key: _summary(service, job_id) for key, job_id in jobs.items()}
    cost = {
        name: sum(s[name] for s in summaries.values())
        for name in (
            "model_calls",
            "model_failures",
            "prompt_tokens",
            "completion_tokens",
            "nodes",
            "trajectories",
        )
    }
    return {
        "jobs": summaries,
        "export": str(export),
        "export_records": lines,
        "cost": cost,
        "browser_steps": len(starts),  # one task start per job: the search never touches the browser again
        "wall_s": time.perf_counter() - started,
    }


def _summary(service: Any, job_id: str) -> dict[str, Any]:
    job = service.get(job_id).model_dump()
    kinds = [t.kind for t in service.trajectories(job_id).items]
    cost = job.get("cost") or {}
    return {
        "id": job["id"],
        "status": job["status"],
        "stop_reason": job.get("stop_reason"),
        "error": job.get("error"),
        "model_calls": cost.get("model_calls", 0),
        "model_failures": cost.get("model_failures", 0),
        "prompt_tokens": cost.get("prompt_tokens", 0),
        "completion_tokens": cost.get("completion_tokens", 0),
        "nodes": job.get("nodes", 0),
        "iterations": job.get("iterations", 0),
        "trajectories": len(kinds),
        "valuable": kinds.count("valuable"),
        "rollback": kinds.count("rollback"),
        "best_value": job.get("best_value"),
    }
