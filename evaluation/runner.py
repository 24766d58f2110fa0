"""Create an evaluation run, then play it in this process or fan it out over Celery.

``create_run`` fixes the run's problems from the suite (split, task filter, the first N seeds
per task) and stores the row; nothing is played yet. ``run_local`` plays the run's pending
episodes one after another in this process (the laptop path); ``submit`` sends one Celery task
per pending episode to the evaluation queue. Both only ever look at *pending* episodes (those
not stored yet), so running either again on a killed or half-finished run resumes it.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from common.settings import Settings
from evaluation.early_stop import EarlyStopRules
from evaluation.executor import EpisodeExecutor, Played, StepHook
from evaluation.spec import RunSpec
from evaluation.store import EpisodeKey, EvalStore, RunView
from evaluation.suites import UnknownSuiteError, open_suite
from evaluation.task import Problem


class RunSpecError(ValueError):
    """The spec names something the suite does not have; the message says what to change."""


def _select(problems: list[Problem], spec: RunSpec, suite: str) -> list[Problem]:
    if spec.tasks:
        known = {p.task_id for p in problems}
        unknown = [t for t in spec.tasks if t not in known]
        if unknown:
            raise RunSpecError(
                f"the {suite} suite has no task {', '.join(unknown)}; its tasks: {', '.join(sorted(known))}"
            )
        wanted = set(spec.tasks)
        problems = [p for p in problems if p.task_id in wanted]
    if spec.seeds_per_task:
        kept: list[Problem] = []
        count: dict[str, int] = {}
        for p in problems:
            if count.get(p.task_id, 0) < spec.seeds_per_task:
                kept.append(p)
                count[p.task_id] = count.get(p.task_id, 0) + 1
        problems = kept
    return problems


def create_run(store: EvalStore, settings: Settings, spec: RunSpec, mode: str = "local") -> str:
    """Store a new run for ``spec``; raises :class:`RunSpecError` for a suite, split or task it lacks."""
    try:
        suite = open_suite(spec.suite, settings)
    except UnknownSuiteError as exc:
        raise RunSpecError(str(exc)) from None
    try:
        splits = suite.splits()
        split = spec.split or splits[0]
        if split not in splits:
            raise RunSpecError(
                f"the {spec.suite} suite has no split {split!r}; its splits: {', '.join(splits)}"
            )
        problems = _select(suite.problems(split), spec, spec.suite)
        max_steps = spec.max_steps or settings.eval.max_steps or suite.default_max_steps
    finally:
        suite.close()
    rules = EarlyStopRules(
        max_steps=max_steps,
        parsing_failures=spec.parsing_failure_threshold or settings.eval.parsing_failure_threshold,
        repeated_actions=spec.repeating_action_threshold or settings.eval.repeating_action_threshold,
    )
    trace_dir = settings.eval.trace_dir or str(Path(settings.output_dir) / "eval")
    return store.create_run(spec, split=split, problems=problems, rules=rules, mode=mode, trace_dir=trace_dir)


def run_local(
    store: EvalStore,
    settings: Settings,
    run_id: str,
    *,
    executor: EpisodeExecutor | None = None,
    on_episode: Callable[[Played], None] | None = None,
    on_step: StepHook | None = None,
    worker_id: str | None = "local",
) -> RunView:
    """Play every pending episode of the run here; a run interrupted midway resumes where it stopped."""
    run = store.view(run_id)
    store.mark_running(run_id, mode="local")
    own = executor is None
    executor = executor or EpisodeExecutor(settings, store)
    try:
        for key in store.pending(run):
            played = executor.play(run, key, worker_id=worker_id, on_step=on_step)
            if on_episode:
                on_episode(played)
    finally:
        if own:
            executor.close()
    return run


def submit(store: EvalStore, run_id: str, send: Callable[[str, EpisodeKey], None]) -> int:
    """Send each pending episode of the run with ``send(run_id, key)``; returns how many were sent."""
    run = store.view(run_id)
    store.mark_running(run_id, mode="celery")
    pending = store.pending(run)
    for key in pending:
        send(run_id, key)
    return len(pending)
