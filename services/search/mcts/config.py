"""The knobs of one search; a job's settings override the SearchSettings defaults."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

from common.settings import SearchSettings


@dataclass(frozen=True)
class MCTSConfig:
    k: int = 3  # distinct candidate actions asked for per expansion (paper: at least 3)
    exploration: float = 1.0  # epsilon in U = v + epsilon * sqrt(ln n_P / n_C)
    iterations: int = 30
    max_depth: int = 8  # a node at this depth is a leaf; the root is depth 0
    wall_time_s: float = 1800.0
    max_tokens: int = 2_000_000
    value_threshold: float = 0.9  # a child whose reward value reaches this is a goal leaf
    seed: int = 0
    stop_at_goal: bool = False  # end the search (StopReason.GOAL) at the first goal leaf

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            wanted = {"int": int, "float": (int, float), "bool": bool}[str(f.type)]
            if (isinstance(value, bool) and f.type != "bool") or not isinstance(value, wanted):
                raise ValueError(f"{f.name} must be {f.type}, got {value!r}")
        for name in ("iterations", "max_tokens", "wall_time_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must not be negative")
        if self.k < 1:
            raise ValueError("k must be at least 1")
        if self.max_depth < 1:
            raise ValueError("max_depth must be at least 1")
        if self.exploration < 0:
            raise ValueError("exploration must not be negative")
        if not 0.0 <= self.value_threshold <= 1.0:
            raise ValueError("value_threshold must lie in [0, 1]")

    @classmethod
    def from_settings(cls, settings: SearchSettings, **overrides: object) -> MCTSConfig:
        """Defaults from ``settings``; ``overrides`` (a job's budgets, k) win. Unknown keys fail."""
        names = {f.name for f in fields(cls)}
        unknown = set(overrides) - names
        if unknown:
            raise ValueError(f"unknown search options: {sorted(unknown)}")
        base = cls(**{name: getattr(settings, name) for name in names if hasattr(settings, name)})
        return replace(base, **overrides)  # type: ignore[arg-type]
