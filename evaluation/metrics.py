"""Success rates with Wilson intervals, Pass@k, and the per-task table.

- **Success rate** = successful episodes / episodes, with the 95% **Wilson score interval**
  (it stays inside [0, 1] and is sensible at 0 or n successes, where the normal interval
  collapses to a point). Episodes of one problem are counted as independent draws.
- **Pass@k** as the paper reports it (Table 1: "a task is considered successfully completed if at
  least one of the sampled trials passes"): per problem with n trials of which c succeeded, the
  unbiased estimator of Chen et al. (2021), ``1 - C(n-c, k) / C(n, k)``; with n == k it is exactly
  "any of the k trials passed", and Pass@1 is c / n. It is averaged over a task's problems (per
  task) and over all problems (overall). A problem with fewer than k trials has no Pass@k.
- Errored episodes (the task or the policy service failed) count as failures and are reported
  beside the rates, so an outage cannot make a policy look better.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

Z_95 = 1.959963984540054  # the 0.975 quantile of the standard normal
OVERALL = "Overall"


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """The Wilson score interval for a binomial proportion; (0, 1) when n == 0."""
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, n], got {successes} of {n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def pass_at_k(n: int, c: int, k: int) -> float:
    """The unbiased Pass@k of one problem with ``n`` trials of which ``c`` passed (needs n >= k)."""
    if not 0 <= c <= n:
        raise ValueError(f"c must be in [0, n], got {c} of {n}")
    if not 1 <= k <= n:
        raise ValueError(f"Pass@{k} needs at least {k} trials, got {n}")
    if n - c < k:
        return 1.0
    return 1.0 - math.comb(n - c, k) / math.comb(n, k)


@dataclass(frozen=True)
class Outcome:
    """One stored episode, as the metrics see it."""

    task_id: str
    seed: int
    trial: int
    success: bool
    errored: bool = False
    steps: int = 0


@dataclass
class Row:
    """One line of the per-task table (or the overall line)."""

    task_id: str
    problems: int
    episodes: int
    successes: int
    errors: int
    mean_steps: float
    pass_at: dict[int, float | None] = field(default_factory=dict)

    @property
    def success_rate(self) -> float:
        return self.successes / self.episodes if self.episodes else 0.0

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.episodes)


def _row(task_id: str, outcomes: Sequence[Outcome], ks: Sequence[int]) -> Row:
    by_problem: dict[tuple[str, int], list[Outcome]] = defaultdict(list)
    for o in outcomes:
        by_problem[(o.task_id, o.seed)].append(o)
    pass_at: dict[int, float | None] = {}
    for k in ks:
        values = [
            pass_at_k(len(trials), sum(t.success for t in trials), k)
            for trials in by_problem.values()
            if len(trials) >= k
        ]
        pass_at[k] = sum(values) / len(values) if values and len(values) == len(by_problem) else None
    return Row(
        task_id=task_id,
        problems=len(by_problem),
        episodes=len(outcomes),
        successes=sum(o.success for o in outcomes),
        errors=sum(o.errored for o in outcomes),
        mean_steps=sum(o.steps for o in outcomes) / len(outcomes) if outcomes else 0.0,
        pass_at=pass_at,
    )


def per_task_table(outcomes: Iterable[Outcome], ks: Sequence[int] = (1, 3)) -> list[Row]:
    """One row per task (in order of first appearance) and the overall row last.

    Pass@k is None for a task where some problem has fewer than k trials.
    """
    by_task: dict[str, list[Outcome]] = defaultdict(list)
    everything: list[Outcome] = []
    for o in outcomes:
        by_task[o.task_id].append(o)
        everything.append(o)
    rows = [_row(task, items, ks) for task, items in by_task.items()]
    rows.append(_row(OVERALL, everything, ks))
    return rows


def pass_at_curve(outcomes: Iterable[Outcome], max_k: int) -> list[tuple[int, float]]:
    """Overall Pass@k for k = 1..max_k (the k every problem has trials for)."""
    items = list(outcomes)
    curve = []
    for k in range(1, max_k + 1):
        value = _row(OVERALL, items, (k,)).pass_at[k]
        if value is None:
            break
        curve.append((k, value))
    return curve
