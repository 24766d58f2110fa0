"""One episode: a task started in the browser, the policy acting one action per step, the task's verdict.

The loop is WebArena's ``run.py: test`` for one config: before each step the early-stop rules
are checked (the step budget among them); the policy gets the objective, the current page and
the earlier steps; a step without a valid action executes nothing but counts; ``stop [answer]``
ends the episode, and so does the environment (``EvalTask.ended``). The verdict is asked for
while the final page is still open.

Nothing raises out of :func:`run_episode` for a problem of the policy, the task or the site: a
task that cannot start or be evaluated ends the episode with ``StopReason.ERROR`` and a policy
that cannot answer with ``StopReason.POLICY_ERROR``, both with their message in ``error``, so a
run records them and goes on.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

from evaluation.agents import Agent, AgentError, AgentInput, Decision
from evaluation.early_stop import EarlyStopRules, early_stop
from evaluation.task import Episode, EpisodeStep, EvalTask, Problem, StopReason, Verdict

if TYPE_CHECKING:
    from browser_env import BrowserEnv, Snapshot

T = TypeVar("T")
Runner = Callable[[Coroutine[Any, Any, T]], T]


@dataclass(frozen=True)
class TrialSpec:
    """One trial of a problem: the policy's base seed and temperature for it."""

    problem: Problem
    trial: int
    policy_seed: int
    temperature: float | None = None


def trial_seed(run_seed: int, problem: Problem, trial: int) -> int:
    """The policy's base seed for a trial: stable across processes and resumes, distinct per trial."""
    digest = hashlib.sha256(f"{run_seed}:{problem.task_id}:{problem.seed}:{trial}".encode()).digest()
    return int.from_bytes(digest[:4], "big") & 0x7FFFFFFF


def step_seed(policy_seed: int, step: int) -> int:
    """The sampling seed of one step of a trial."""
    digest = hashlib.sha256(f"{policy_seed}:step:{step}".encode()).digest()
    return int.from_bytes(digest[:4], "big") & 0x7FFFFFFF


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0]}" if text else type(exc).__name__


def run_episode(
    env: BrowserEnv,
    task: EvalTask,
    agent: Agent,
    spec: TrialSpec,
    rules: EarlyStopRules,
    run: Runner,
    on_step: Callable[[EpisodeStep], None] | None = None,
) -> Episode:
    """Play one trial of ``task`` with ``agent`` in ``env``; ``run`` awaits the agent's coroutines."""
    started = time.perf_counter()
    episode = Episode(
        suite=task.suite,
        task_id=task.task_id,
        seed=spec.problem.seed,
        trial=spec.trial,
        objective="",
        start_url="",
    )
    try:
        start = task.start(env, spec.problem.seed)
    except Exception as exc:  # the site, the task's setup: recorded, never the policy's fault
        return _ended(episode, StopReason.ERROR, f"the task could not start: {_first_line(exc)}", started)
    episode.objective, episode.start_url = start.objective, start.snapshot.url
    snapshot = start.snapshot
    try:
        snapshot = _play(env, task, agent, spec, rules, run, episode, snapshot, on_step)
    except Exception as exc:  # the browser itself failed under the episode
        _finish(episode, snapshot)
        return _ended(episode, StopReason.ERROR, f"the browser failed: {_first_line(exc)}", started)
    _finish(episode, snapshot)
    if episode.stop_reason is not StopReason.POLICY_ERROR:
        try:
            episode.verdict = task.evaluate(env, episode)
        except Exception as exc:
            episode.error = f"the task could not be evaluated: {_first_line(exc)}"
            episode.stop_detail = episode.stop_detail or episode.error
            episode.stop_reason = StopReason.ERROR
    if episode.verdict is None:
        episode.verdict = Verdict(score=0.0, success=False, reason=episode.error or "no verdict")
    episode.duration_s = time.perf_counter() - started
    return episode


def _play(
    env: BrowserEnv,
    task: EvalTask,
    agent: Agent,
    spec: TrialSpec,
    rules: EarlyStopRules,
    run: Runner,
    episode: Episode,
    snapshot: Snapshot,
    on_step: Callable[[EpisodeStep], None] | None,
) -> Snapshot:
    while True:
        stop = early_stop(episode.steps, rules)
        if stop is not None:
            episode.stop_reason, episode.stop_detail = stop
            return snapshot
        index = len(episode.steps)
        request = AgentInput(
            objective=episode.objective,
            observation=snapshot.text,
            url=snapshot.url,
            history=episode.history(),
            seed=step_seed(spec.policy_seed, index),
            temperature=spec.temperature,
        )
        asked = time.perf_counter()
        try:
            decision: Decision = run(agent.act(request))
        except Exception as exc:  # AgentError: the service or backend; anything else: a bug in the agent
            message = str(exc) if isinstance(exc, AgentError) else f"the policy failed: {_first_line(exc)}"
            episode.stop_reason, episode.error, episode.stop_detail = (
                StopReason.POLICY_ERROR,
                message,
                message,
            )
            return snapshot
        policy_s = time.perf_counter() - asked
        common = {
            "index": index,
            "url": snapshot.url,
            "observation": snapshot.text,
            "reasoning": decision.reasoning,
            "raw": decision.raw,
            "policy_latency_s": policy_s,
            "prompt_tokens": decision.usage.prompt_tokens,
            "completion_tokens": decision.usage.completion_tokens,
        }
        if decision.action is None:
            step = EpisodeStep(action=None, ok=False, error=decision.error or "no valid action", **common)
            episode.steps.append(step)
            if on_step:
                on_step(step)
            continue
        result = env.step(decision.action)
        action = str(result.action) if result.action is not None else decision.action
        step = EpisodeStep(
            action=action, ok=result.ok, error=result.error, env_latency_s=result.duration_s, **common
        )
        episode.steps.append(step)
        if on_step:
            on_step(step)
        snapshot = result.snapshot
        if result.done:
            episode.stop_reason, episode.answer = StopReason.STOP, result.answer
            episode.stop_detail = f"the agent stopped: {action}"
            return snapshot
        if task.ended(env, result):
            episode.stop_reason, episode.stop_detail = StopReason.ENDED, "the environment ended the episode"
            return snapshot


def _finish(episode: Episode, snapshot: Snapshot) -> None:
    episode.final_url, episode.final_observation = snapshot.url, snapshot.text


def _ended(episode: Episode, reason: StopReason, error: str, started: float) -> Episode:
    episode.stop_reason, episode.error, episode.stop_detail = reason, error, error
    episode.verdict = Verdict(score=0.0, success=False, reason=error)
    episode.duration_s = time.perf_counter() - started
    return episode
