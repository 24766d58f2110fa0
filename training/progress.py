"""What the builders and the trainer report while they work, for a progress bar or a job row."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Progress:
    phase: str  # what is running: a dataset kind, or "stage 1/2 textui"
    done: int
    total: int | None
    metrics: dict[str, float] = field(default_factory=dict)  # e.g. loss, eval_loss, learning_rate


ProgressCallback = Callable[[Progress], None]


def no_progress(_: Progress) -> None:
    return None
