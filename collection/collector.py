"""The collection loop: episodes of random exploration in the browser, each step stored.

Every episode starts in a fresh browser context (no cookies or history) at one of the start URLs
and takes ``steps_per_episode`` actions. The generator of episode ``i`` is
``random.Random(f"{seed}:{i}")``, so a run is reproducible and any single episode can be replayed
on its own. An action that cannot run (a hidden element, a refused URL) uses up its step but is
not stored: the transitions table holds only actions that executed.
"""

from __future__ import annotations

import random
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

from browser_env.allowlist import hosts_of
from browser_env.env import BrowserEnv, RefusedRequest, Snapshot, StepResult
from collection.explore import ActionWeights, choose_action
from collection.records import TransitionRecord
from collection.store import TransitionStore
from common.actions import ActionType


@dataclass(frozen=True)
class CollectConfig:
    """What to explore and for how long."""

    start_urls: tuple[str, ...]
    episodes: int = 10
    steps_per_episode: int = 10
    seed: int = 0
    words: tuple[str, ...] = ()  # text to type; empty: the page's own words
    weights: ActionWeights = field(default_factory=ActionWeights)

    def __post_init__(self) -> None:
        if not self.start_urls:
            raise ValueError("give at least one start URL")
        if self.episodes < 1 or self.steps_per_episode < 1:
            raise ValueError(
                "episodes and steps_per_episode must be >= 1, "
                f"got {self.episodes} and {self.steps_per_episode}"
            )

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


@dataclass
class CollectStats:
    """Counts of one run; ``steps == stored + duplicates + failed`` always holds."""

    episodes: int = 0
    steps: int = 0
    stored: int = 0  # new transitions written
    duplicates: int = 0  # transitions already stored: their seen_count went up
    failed: int = 0  # actions that could not run (not stored)
    refused: int = 0  # requests and connections the allowlist refused (loading a start page too)
    refused_hosts: dict[str, int] = field(default_factory=dict)  # host:port -> refusals

    def as_dict(self) -> dict[str, object]:
        return asdict(self)

    def add_refusals(self, refusals: list[RefusedRequest]) -> None:
        for refused in refusals:
            host = next(iter(hosts_of([refused.url])), refused.url)
            self.refused_hosts[host] = self.refused_hosts.get(host, 0) + 1


@dataclass(frozen=True)
class StepEvent:
    """Reported after every step, for progress display."""

    episode: int
    step: int
    action: str
    before: Snapshot
    result: StepResult
    new: bool | None  # None when the action failed and nothing was stored
    stats: CollectStats


def collect(
    env: BrowserEnv,
    store: TransitionStore,
    config: CollectConfig,
    on_step: Callable[[StepEvent], None] | None = None,
) -> tuple[str, CollectStats]:
    """Run the whole budget; returns the run id and its counts (also saved on the run row)."""
    run_id = store.start_run(
        config.seed,
        {
            **config.as_dict(),
            "screenshots": env.config.screenshots,
            "allowed_hosts": list(env.config.allowed_hosts),
        },
    )
    stats = CollectStats()
    try:
        for episode in range(config.episodes):
            _episode(env, store, config, run_id, episode, stats, on_step)
            stats.episodes += 1
    except BaseException as exc:
        store.finish_run(run_id, "failed", {**stats.as_dict(), "error": f"{type(exc).__name__}: {exc}"})
        raise
    store.finish_run(run_id, "succeeded", stats.as_dict())
    return run_id, stats


def _episode(
    env: BrowserEnv,
    store: TransitionStore,
    config: CollectConfig,
    run_id: str,
    episode: int,
    stats: CollectStats,
    on_step: Callable[[StepEvent], None] | None,
) -> None:
    # The environment's list of refusals since its reset is what is counted, not each step's share:
    # it also holds what was refused while the start page loaded (or the start URL itself, when it
    # redirects off the allowlist) and what the refusing proxy recorded between two steps.
    refused_before = stats.refused
    try:
        _steps(env, store, config, run_id, episode, stats, on_step, refused_before)
    finally:
        stats.refused = refused_before + len(env.refused)
        stats.add_refusals(env.refused)


def _steps(
    env: BrowserEnv,
    store: TransitionStore,
    config: CollectConfig,
    run_id: str,
    episode: int,
    stats: CollectStats,
    on_step: Callable[[StepEvent], None] | None,
    refused_before: int,
) -> None:
    rng = random.Random(f"{config.seed}:{episode}")
    start_url = rng.choice(config.start_urls)
    before = env.reset(start_url)  # with screenshots when the environment is set to take them
    back_depth = 0  # pages we could go back to
    for step in range(config.steps_per_episode):
        action = choose_action(
            before.observation, rng, config.weights, config.words or None, can_go_back=back_depth > 0
        )
        result = env.step(action)
        stats.steps += 1
        stats.refused = refused_before + len(env.refused)
        after = result.snapshot
        new: bool | None = None
        if not result.ok:
            stats.failed += 1
        else:
            if action.type is ActionType.GO_BACK:
                back_depth = max(0, back_depth - 1)
            elif after.url != before.url:
                back_depth += 1
            text = str(action)
            new = store.add(
                TransitionRecord.observed(
                    run_id=run_id,
                    episode_index=episode,
                    step_index=step,
                    start_url=start_url,
                    url_before=before.url,
                    observation_before=before.text,
                    action=text,
                    url_after=after.url,
                    observation_after=after.text,
                    screenshot_before=before.screenshot,
                    screenshot_after=after.screenshot,
                    duration_s=result.duration_s,
                )
            )
            if new:
                stats.stored += 1
            else:
                stats.duplicates += 1
        if on_step is not None:
            on_step(StepEvent(episode, step, str(action), before, result, new, stats))
        before = after
