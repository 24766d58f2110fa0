"""Persistence: the declarative base, engines and sessions, the Alembic runner, and the tables of
the collector and the evaluation harness.

The search jobs' tables are ``services.search.jobs.tables`` (they live with the job code).
"""

from common.db.base import Base
from common.db.models import CollectionRun, EvalEpisode, EvalRun, EvalRunStatus, EvalStep, Transition
from common.db.session import make_engine, session_factory, transaction

__all__ = [
    "Base",
    "CollectionRun",
    "EvalEpisode",
    "EvalRun",
    "EvalRunStatus",
    "EvalStep",
    "Transition",
    "make_engine",
    "session_factory",
    "transaction",
]
