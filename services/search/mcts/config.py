"""The knobs the tree search reads: a view of the job spec (defaults and bounds live there)."""

from __future__ import annotations

from dataclasses import dataclass, fields

from common.job_spec import JobSpec


@dataclass(frozen=True)
class MCTSConfig:
    iterations: int
    max_depth: int
    wall_time_s: float
    max_tokens: int
    stop_at_goal: bool
    seed: int
    exploration: float
    value_threshold: float
    parallel: int  # W: leaves in flight per tree

    @classmethod
    def of(cls, spec: JobSpec) -> MCTSConfig:
        return cls(**{f.name: getattr(spec, f.name) for f in fields(cls)})
