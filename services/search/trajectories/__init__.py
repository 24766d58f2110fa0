"""Trajectory collection (paper section 3.3): prune, valuable and rollback extraction, SFT export."""

from services.search.trajectories.compare import ActionView, Comparer, TextSimilarityComparer
from services.search.trajectories.export import jsonl_line, sft_records, step_messages, trajectory_rows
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
    "ExtractionConfig",
    "ExtractionResult",
    "PruneResult",
    "Reflector",
    "TextSimilarityComparer",
    "Trajectory",
    "TrajectoryStep",
    "extract",
    "is_failed",
    "jsonl_line",
    "prune",
    "rollback_trajectories",
    "sft_records",
    "step_messages",
    "trajectory_rows",
    "valuable_trajectories",
]
