"""When a search ends: budgets, goals, an exhausted tree, a cancel request.

Budgets are checked between batches (a batch is the unit the store commits), so a search may
overshoot the token or wall-time budget by at most one batch's worth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

from common.schemas import Usage
from services.search.mcts.config import MCTSConfig


class StopReason(StrEnum):
    """Why a search ended; the value lands in ``jobs.stop_reason``."""

    ITERATIONS = "iterations"
    TOKENS = "tokens"
    WALL_TIME = "wall_time"
    GOAL = "goal"  # only with stop_at_goal
    EXHAUSTED = "exhausted"  # nothing left to expand: every leaf is a goal, stop, failure or dead end
    MAX_DEPTH = "max_depth"  # nothing left to expand and at least one branch was cut by max_depth
    CANCELLED = "cancelled"


@dataclass
class SearchProgress:
    """Running totals of one search; the runner keeps them in the job row across resumes."""

    iterations: int = 0  # selections so far (a batch of W leaves makes W)
    nodes: int = 1
    usage: Usage = field(default_factory=Usage)
    elapsed_s: float = 0.0
    goals: int = 0
    best_value: float = 0.0
    cache_hits: int = 0
    cache_misses: int = 0
    cache_saved: int = 0

    @property
    def total_tokens(self) -> int:
        return self.usage.total_tokens


def check_budget(progress: SearchProgress, config: MCTSConfig) -> StopReason | None:
    """The reason to stop now, or None. Order decides when several hold at once."""
    if config.stop_at_goal and progress.goals > 0:
        return StopReason.GOAL
    if progress.iterations >= config.iterations:
        return StopReason.ITERATIONS
    if progress.total_tokens >= config.max_tokens:
        return StopReason.TOKENS
    if progress.elapsed_s >= config.wall_time_s:
        return StopReason.WALL_TIME
    return None
