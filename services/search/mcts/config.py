"""The knobs the tree search reads: a view of the job spec, whose defaults and bounds it takes."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from common.job_spec import JobSpec
from common.settings import SearchSettings

_SPEC = JobSpec()


def _default(name: str) -> Any:
    return field(default=getattr(_SPEC, name))


@dataclass(frozen=True)
class MCTSConfig:
    iterations: int = _default("iterations")
    max_depth: int = _default("max_depth")
    wall_time_s: float = _default("wall_time_s")
    max_tokens: int = _default("max_tokens")
    stop_at_goal: bool = _default("stop_at_goal")
    seed: int = _default("seed")
    exploration: float = _default("exploration")
    value_threshold: float = _default("value_threshold")
    parallel: int = _default("parallel")  # W: leaves in flight per tree
    k: int = _default("k")  # handed to the proposer with each node (NodeState.k); the search ignores it

    def __post_init__(self) -> None:
        JobSpec(**{f.name: getattr(self, f.name) for f in fields(self)})  # the spec's bounds

    @classmethod
    def of(cls, spec: JobSpec) -> MCTSConfig:
        return cls(**{f.name: getattr(spec, f.name) for f in fields(cls)})

    @classmethod
    def from_settings(cls, settings: SearchSettings, **overrides: object) -> MCTSConfig:
        """The settings' defaults with ``overrides`` (search knobs of the job spec); unknown ones fail."""
        unknown = set(overrides) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown search options: {sorted(unknown)}")
        return cls.of(JobSpec.model_validate(settings.job_defaults().model_dump() | overrides))
