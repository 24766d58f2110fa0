"""What a benchmark plugs into the evaluation harness: suites of tasks; a task starts, ends, judges.

The harness (``evaluation.loop``) owns the agent loop: it asks a task to start an episode in a
:class:`~browser_env.BrowserEnv`, lets the policy act one action per step, asks the task after
every step whether the environment ended the episode, applies the step budget and WebArena's
early-stop rules, and finally asks the task for its :class:`Verdict`. A benchmark therefore
implements two small protocols and nothing of the loop:

- :class:`EvalTask`: one task (a MiniWoB++ task family, one WebArena config). ``start`` opens
  the start page (log in, seed the generator, ...) and returns the objective and first
  observation; ``ended`` says whether the environment itself ended the episode after a step
  (MiniWoB's done flag; WebArena never does); ``evaluate`` scores the finished episode while
  its page is still open (``program_html`` reads the live page).
- :class:`EvalSuite`: a named, fixed list of problems per split (``train``, ``heldout``, or a
  benchmark's own), the browser configuration its tasks need, and the task objects. A suite is
  made by a factory ``(Settings) -> EvalSuite`` registered by dotted path in
  ``evaluation.suites.SUITES``; it may hold servers (a loopback site) until ``close()``.

A problem is ``(task_id, seed)``: the seed is the task's own (MiniWoB's ``Math.seedrandom``);
a benchmark whose tasks take no seed uses 0. Trials of one problem differ in the policy's
sampling seed (and temperature); Pass@k counts a problem solved when any of its k trials is.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from common.schemas import HistoryStep

if TYPE_CHECKING:  # the browser extra is imported only where an episode runs
    from browser_env import BrowserEnv, EnvConfig, Snapshot, StepResult


@dataclass(frozen=True, order=True)
class Problem:
    """One problem of a suite: a task and the seed that generates its instance."""

    task_id: str
    seed: int = 0


@dataclass(frozen=True)
class TaskStart:
    """What the agent is given at step 0: the objective (MiniWoB's utterance, WebArena's intent)."""

    objective: str
    snapshot: Snapshot


@dataclass(frozen=True)
class Verdict:
    """A task's judgement of a finished episode.

    ``score`` is in [0, 1]; ``success`` is what success rates and Pass@k count (MiniWoB: the
    task's raw reward == 1; WebArena: the evaluator's score == 1). ``details`` keeps what a
    reader needs to audit the verdict (the raw reward, the evaluator's sub-scores).
    """

    score: float
    success: bool
    reason: str = ""
    details: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 0.0 <= self.score <= 1.0:
            raise ValueError(f"a verdict's score must be in [0, 1], got {self.score}")


class StopReason(enum.StrEnum):
    """Why an episode ended."""

    STOP = "stop"  # the agent issued stop [answer]
    ENDED = "ended"  # the environment ended it (EvalTask.ended)
    MAX_STEPS = "max_steps"  # the step budget ran out
    PARSE_FAILURES = "parse_failures"  # WebArena early stop: consecutive steps without a valid action
    REPEATED_ACTION = "repeated_action"  # WebArena early stop: the same action again and again
    POLICY_ERROR = "policy_error"  # the policy could not answer (service down, backend error)
    ERROR = "error"  # the task could not start or be evaluated (the harness or the site failed)


@dataclass(frozen=True)
class EpisodeStep:
    """One step: the page the policy saw, what it replied, what the browser did with it.

    ``action`` is the canonical action, or None when the policy gave no valid action (a parse
    failure in WebArena's sense: nothing is executed, the step still counts). ``ok`` is False for
    a parse failure and for an action the browser could not run (``error`` says why).
    """

    index: int
    url: str
    observation: str
    action: str | None
    reasoning: str = ""
    raw: str = ""
    ok: bool = True
    error: str | None = None
    policy_latency_s: float = 0.0
    env_latency_s: float = 0.0
    prompt_tokens: int = 0
    completion_tokens: int = 0


@dataclass
class Episode:
    """A finished (or finishing) episode; the harness fills it, ``EvalTask.evaluate`` reads it."""

    suite: str
    task_id: str
    seed: int
    trial: int
    objective: str
    start_url: str
    steps: list[EpisodeStep] = field(default_factory=list)
    stop_reason: StopReason | None = None
    stop_detail: str = ""
    answer: str | None = None  # the answer of the agent's stop action, None if it never stopped
    final_url: str = ""
    final_observation: str = ""
    duration_s: float = 0.0
    verdict: Verdict | None = None
    error: str | None = None  # set with StopReason.ERROR / POLICY_ERROR

    def history(self) -> list[HistoryStep]:
        """The earlier steps as the policy prompt shows them: only actions that were taken."""
        return [
            HistoryStep(observation=s.observation, url=s.url, reasoning=s.reasoning, action=s.action)
            for s in self.steps
            if s.action is not None
        ]

    @property
    def success(self) -> bool:
        return self.verdict is not None and self.verdict.success


@runtime_checkable
class EvalTask(Protocol):
    """One task of a suite. Methods run in the browser's thread (Playwright's sync API)."""

    suite: str
    task_id: str

    def start(self, env: BrowserEnv, seed: int) -> TaskStart:
        """Open the task's start state for ``seed``; raise for a setup failure (site down)."""
        ...

    def ended(self, env: BrowserEnv, step: StepResult) -> bool:
        """Whether the environment ended the episode with this step (not the agent's stop)."""
        ...

    def evaluate(self, env: BrowserEnv, episode: Episode) -> Verdict:
        """Judge the finished episode; ``env`` still shows its final page."""
        ...


@runtime_checkable
class EvalSuite(Protocol):
    """A named benchmark: fixed problems per split, the browser setup, the tasks."""

    name: str
    default_max_steps: int  # the step budget a run uses unless told otherwise

    def splits(self) -> tuple[str, ...]:
        """The split names ``problems`` accepts; the first is the default."""
        ...

    def problems(self, split: str) -> list[Problem]:
        """The split's problems in a fixed order; an unknown split raises ``ValueError``."""
        ...

    def env_config(self) -> EnvConfig:
        """How the browser context must be set up (the hosts the tasks may load)."""
        ...

    def task(self, task_id: str) -> EvalTask:
        """The task object; an unknown id raises ``KeyError`` naming the suite's tasks."""
        ...

    def close(self) -> None:
        """Release what the suite started (loopback servers)."""
        ...
