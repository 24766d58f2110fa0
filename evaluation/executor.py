"""Plays a run's episodes in one process: one browser, opened suites and built agents kept for reuse.

Both ways of running an evaluation use it: the CLI's in-process runner plays the pending episodes
one after another, and each Celery worker process keeps one executor for its life (a browser
launched once per process, a model loaded once per policy). ``play`` skips an episode that is
already stored, so a resumed run or a redelivered message does no work twice, and stores the
episode and its trace once.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from common.settings import Settings
from evaluation.agents import Agent, AsyncBridge
from evaluation.loop import TrialSpec, run_episode, trial_seed
from evaluation.policies import build_agent
from evaluation.store import EpisodeKey, EvalStore, RunView
from evaluation.suites import open_suite
from evaluation.task import Episode, EpisodeStep, EvalSuite
from evaluation.traces import trace_path, write_trace

if TYPE_CHECKING:
    from browser_env import BrowserEnv, RunningBrowser

log = logging.getLogger(__name__)
StepHook = Callable[[EpisodeStep], None]


@dataclass(frozen=True)
class Played:
    key: EpisodeKey
    episode: Episode | None  # None: it was stored already
    stored: bool


class EpisodeExecutor:
    def __init__(self, settings: Settings, store: EvalStore, chromium: str | None = None) -> None:
        self.settings = settings
        self.store = store
        self.chromium = chromium
        self._browser: RunningBrowser | None = None
        self._bridge: AsyncBridge | None = None
        self._suites: dict[str, EvalSuite] = {}
        self._envs: dict[str, BrowserEnv] = {}
        self._agents: dict[str, Agent] = {}

    # ------------------------------------------------------------------ reuse
    def browser(self) -> RunningBrowser:
        if self._browser is None:
            from browser_env.launch import launch_chromium

            self._browser = launch_chromium(self.chromium)
        return self._browser

    def bridge(self) -> AsyncBridge:
        if self._bridge is None:
            self._bridge = AsyncBridge()
        return self._bridge

    def suite(self, name: str) -> EvalSuite:
        if name not in self._suites:
            self._suites[name] = open_suite(name, self.settings)
        return self._suites[name]

    def env(self, suite: str) -> BrowserEnv:
        if suite not in self._envs:
            from browser_env import BrowserEnv

            self._envs[suite] = BrowserEnv(self.browser().browser, self.suite(suite).env_config())
        return self._envs[suite]

    def agent(self, run: RunView) -> Agent:
        key = f"{run.suite}|{run.policy.model_dump_json()}"
        if key not in self._agents:
            self._agents[key] = build_agent(run.policy, run.suite, self.settings)
        return self._agents[key]

    # ------------------------------------------------------------------ episodes
    def trace_dir(self, run: RunView) -> Path:
        return Path(run.trace_dir or Path(self.settings.output_dir) / "eval")

    def run_trial(
        self, run: RunView, key: EpisodeKey, on_step: StepHook | None = None
    ) -> tuple[Episode, int]:
        """Play one trial without storing it; returns the episode and the policy's base seed."""
        policy_seed = trial_seed(run.seed, key.problem, key.trial)
        spec = TrialSpec(key.problem, key.trial, policy_seed, run.temperature)
        task = self.suite(run.suite).task(key.task_id)
        episode = run_episode(
            self.env(run.suite), task, self.agent(run), spec, run.rules, self.bridge().run, on_step
        )
        return episode, policy_seed

    def store_trial(self, run: RunView, episode: Episode, policy_seed: int, worker_id: str | None) -> bool:
        path = trace_path(self.trace_dir(run), run.id, episode.task_id, episode.seed, episode.trial)
        meta = {
            "run_id": run.id,
            "policy_seed": policy_seed,
            "temperature": run.temperature,
            "model": run.model,
            "adapter": run.adapter,
        }
        write_trace(path, episode, meta)
        return self.store.record_episode(
            run, episode, policy_seed=policy_seed, worker_id=worker_id, trace_path=str(path)
        )

    def play(
        self,
        run: RunView,
        key: EpisodeKey,
        worker_id: str | None = None,
        on_step: StepHook | None = None,
    ) -> Played:
        if self.store.is_stored(run.id, key):
            return Played(key, None, stored=False)
        episode, policy_seed = self.run_trial(run, key, on_step)
        stored = self.store_trial(run, episode, policy_seed, worker_id)
        return Played(key, episode, stored)

    def close(self) -> None:
        for agent in self._agents.values():
            try:
                self.bridge().run(agent.aclose())
            except Exception:  # closing must not hide the run's own result
                log.warning("closing the policy %s failed", agent.name, exc_info=True)
        self._agents = {}
        for env in self._envs.values():
            env.close()
        self._envs = {}
        for suite in self._suites.values():
            suite.close()
        self._suites = {}
        if self._browser is not None:
            self._browser.close()
            self._browser = None
        if self._bridge is not None:
            self._bridge.close()
            self._bridge = None
