"""Trajectory collection (paper section 3.3): prune, valuable and rollback extraction, SFT export."""

from services.search.trajectories.compare import ActionView, Comparer, JudgeComparer, TextSimilarityComparer
from services.search.trajectories.export import (
    ExportStats,
    fit_records,
    jsonl_line,
    sft_records,
    step_messages,
    trajectory_rows,
)
from services.search.trajectories.extract import (
    ExtractionConfig,
    ExtractionResult,
    Reflector,
    Trajectory,
    TrajectoryStep,
    extract,
    is_failed,
    rollback_trajectories,
    valuable_trajectories,
)
from services.search.trajectories.prune import PruneResult, prune

__all__ = [
    "ActionView",
    "Comparer",
    "ExportStats",
    "ExtractionConfig",
    "ExtractionResult",
    "JudgeComparer",
    "PruneResult",
    "Reflector",
    "TextSimilarityComparer",
    "Trajectory",
    "TrajectoryStep",
    "extract",
    "fit_records",
    "is_failed",
    "jsonl_line",
    "prune",
    "rollback_trajectories",
    "sft_records",
    "step_messages",
    "trajectory_rows",
    "valuable_trajectories",
]
