"""WebMCTS: a pure search over a tree and three model interfaces (no HTTP, no SQL)."""

from services.search.mcts.budget import SearchProgress, StopReason, check_budget
from services.search.mcts.config import MCTSConfig
from services.search.mcts.interfaces import (
    Models,
    NodeState,
    PageCache,
    Prediction,
    Predictor,
    Proposal,
    Proposer,
    Score,
    ScoreInput,
    Scorer,
)
from services.search.mcts.search import (
    IterationReport,
    SearchResult,
    backpropagate,
    expand,
    record,
    run_iteration,
    search,
    select,
)
from services.search.mcts.tree import Node, TerminalReason, Tree, TreeError

__all__ = [
    "IterationReport",
    "MCTSConfig",
    "Models",
    "Node",
    "NodeState",
    "PageCache",
    "Prediction",
    "Predictor",
    "Proposal",
    "Proposer",
    "Score",
    "ScoreInput",
    "Scorer",
    "SearchProgress",
    "SearchResult",
    "StopReason",
    "TerminalReason",
    "Tree",
    "TreeError",
    "backpropagate",
    "check_budget",
    "expand",
    "record",
    "run_iteration",
    "search",
    "select",
]
