"""MiniWoB++ tasks as episodes of :class:`~browser_env.env.BrowserEnv`, with the task's own reward.

The ``miniwob`` package on PyPI ships the benchmark's HTML tasks (``miniwob/html/miniwob/*.html``);
we serve that folder on loopback and drive a task with WebArena actions. The page keeps its reward
in globals that ``core.endEpisode`` sets: ``WOB_RAW_REWARD_GLOBAL`` (the task's reward, 1 for a
success, -1 or 0 otherwise), ``WOB_REWARD_GLOBAL`` (the same scaled down by the time taken) and
``WOB_DONE_GLOBAL``. ``reset`` does what the package's own Selenium driver does (seed
``Math.seedrandom``, ``core.startEpisodeReal()``, wait for ``WOB_TASK_READY``) but first raises
``core.EPISODE_MAX_TIME`` to a day, so a slow agent is not cut off after the default 10 s and the
time-scaled reward stays within a hair of the raw one. The benchmark's reward display and click
visualiser (outside the task area, with a ticking countdown) are hidden so they do not enter the
observation.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

from browser_env.env import BrowserEnv, Snapshot, StepResult
from browser_env.server import StaticServer
from common.actions import Action

EPISODE_MAX_TIME_MS = 24 * 3600 * 1000  # below setTimeout's 2**31 - 1 ms limit
_HIDE_HARNESS_CSS = "#reward-display, #click-canvas { display: none !important; }"
_READY_TIMEOUT_MS = 5_000


def miniwob_html_dir() -> Path:
    """The ``html`` folder of the installed ``miniwob`` package (tasks under ``miniwob/``)."""
    spec = importlib.util.find_spec("miniwob")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("the miniwob package is not installed: pip install 'websynthesis[browser]'")
    html = Path(next(iter(spec.submodule_search_locations))) / "html"
    if not (html / "miniwob").is_dir():
        raise RuntimeError(f"the miniwob package has no HTML tasks at {html / 'miniwob'}")
    return html


def list_tasks() -> list[str]:
    """Names of the MiniWoB++ tasks the package ships (``click-button``, ``enter-text``, ...)."""
    return sorted(p.stem for p in (miniwob_html_dir() / "miniwob").glob("*.html"))


def serve_miniwob(host: str = "127.0.0.1", port: int = 0) -> StaticServer:
    """A started loopback server for the package's ``html`` folder."""
    return StaticServer(miniwob_html_dir(), host=host, port=port).start()


@dataclass(frozen=True)
class MiniWoBReward:
    """The task's reward globals after a step."""

    raw_reward: float  # WOB_RAW_REWARD_GLOBAL: 1 on success
    reward: float  # WOB_REWARD_GLOBAL: raw reward scaled by the time taken
    done: bool  # WOB_DONE_GLOBAL
    reason: str | None  # WOB_REWARD_REASON, when the task gives one


@dataclass(frozen=True)
class MiniWoBStep:
    result: StepResult
    reward: MiniWoBReward

    @property
    def done(self) -> bool:
        return self.reward.done


class MiniWoBTask:
    """One MiniWoB++ task in the environment: ``reset(seed)``, then ``step`` until ``done``."""

    def __init__(self, env: BrowserEnv, server: StaticServer, task: str) -> None:
        if task not in list_tasks():
            raise ValueError(f"unknown MiniWoB++ task {task!r}; see browser_env.miniwob.list_tasks()")
        self.env = env
        self.task = task
        self.url = server.url(f"miniwob/{task}.html")
        self.utterance: str = ""

    def reset(self, seed: int | str) -> Snapshot:
        """Start a new episode of the task, generated from ``seed``; returns the first observation.

        ``seed`` reaches ``Math.seedrandom`` as the ``miniwob`` package passes it (a number stays a
        number), so a seed gives the same problem here as in the package's own environment.
        """
        try:
            current = self.env.page.url
        except RuntimeError:  # the environment has no page yet
            current = None
        if current != self.url:
            self.env.reset(self.url)
            self.env.page.add_style_tag(content=_HIDE_HARNESS_CSS)
        page = self.env.page
        page.evaluate(
            """([seed, maxTime]) => {
                Math.seedrandom(seed);
                core.EPISODE_MAX_TIME = maxTime;
                core.startEpisodeReal();
            }""",
            [seed, EPISODE_MAX_TIME_MS],
        )
        page.wait_for_function("() => WOB_TASK_READY === true", timeout=_READY_TIMEOUT_MS)
        self.utterance = str(page.evaluate("() => core.getUtterance()"))
        return self.env.observe()

    def observe(self) -> Snapshot:
        return self.env.observe()

    def step(self, action: Action | str) -> MiniWoBStep:
        result = self.env.step(action)
        return MiniWoBStep(result=result, reward=self.reward())

    def reward(self) -> MiniWoBReward:
        values = self.env.page.evaluate(
            """() => ({raw: WOB_RAW_REWARD_GLOBAL, reward: WOB_REWARD_GLOBAL,
                       done: WOB_DONE_GLOBAL, reason: WOB_REWARD_REASON})"""
        )
        reason = values.get("reason")
        return MiniWoBReward(
            raw_reward=float(values["raw"]),
            reward=float(values["reward"]),
            done=bool(values["done"]),
            reason=None if reason is None else str(reason),
        )
