"""WebMCTS: a pure search over a tree and three model interfaces (no HTTP, no SQL)."""

from services.search.mcts.budget import SearchProgress, StopReason, check_budget
from services.search.mcts.config import MCTSConfig
from services.search.mcts.expand import Expansion, apply, expand
from services.search.mcts.interfaces import (
    ModelOutage,
    ModelRefused,
    Models,
    ModelTimeout,
    NodeState,
    PageCache,
    Prediction,
    Predictor,
    Proposal,
    Proposer,
    Score,
    ScoreInput,
    Scorer,
    UrlGuess,
)
from services.search.mcts.search import BatchReport, SearchResult, backpropagate, record, run_batch, search
from services.search.mcts.select import InFlight, Pick, select, select_batch
from services.search.mcts.tree import Node, TerminalReason, Tree, TreeError

__all__ = [
    "BatchReport",
    "Expansion",
    "InFlight",
    "MCTSConfig",
    "ModelOutage",
    "ModelRefused",
    "ModelTimeout",
    "Models",
    "Node",
    "NodeState",
    "PageCache",
    "Pick",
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
    "UrlGuess",
    "apply",
    "backpropagate",
    "check_budget",
    "expand",
    "record",
    "run_batch",
    "search",
    "select",
    "select_batch",
]
