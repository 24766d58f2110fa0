"""Persistence: SQLAlchemy 2 models, engines and sessions, and the Alembic migrations runner."""

from common.db.base import Base
from common.db.models import (
    CallOutcome,
    CollectionRun,
    EvalEpisode,
    EvalRun,
    EvalRunStatus,
    EvalStep,
    Job,
    JobStatus,
    ModelCall,
    Node,
    Trajectory,
    TrajectoryKind,
    Transition,
)
from common.db.session import make_engine, session_factory, transaction

__all__ = [
    "Base",
    "CallOutcome",
    "CollectionRun",
    "EvalEpisode",
    "EvalRun",
    "EvalRunStatus",
    "EvalStep",
    "Job",
    "JobStatus",
    "ModelCall",
    "Node",
    "Trajectory",
    "TrajectoryKind",
    "Transition",
    "make_engine",
    "session_factory",
    "transaction",
]
