"""The three model interfaces WebMCTS searches through, the values that cross them, and how they fail.

The search never knows whether a proposer is an HTTP client, an in-process role or a script: it
only sees these protocols. Each call covers one whole expansion (all candidates, all children), so
an adapter can send a single batch request per role per expansion.

The failure contract has two levels:

- **The service is not there** (``ModelOutage``: a refused connection, a 503; ``ModelTimeout``,
  an outage not worth rerunning: no answer within the call's time limit) or **refuses the
  worker** (``ModelRefused``: a wrong token). Nothing was learned about the node; every method
  raises these, and the search raises them on, leaving the tree as it was before the batch (it
  applies a batch only after all its model calls returned).
- **The model failed on one item** (a page it could not predict, a score it would not give, a
  policy error): a value. ``predict`` and ``score`` return the item's exception in its slot; a
  proposer that raises anything else marks its node "policy failed". The search records these on
  the nodes they concern and goes on.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from common.job_spec import JobSpec
from common.schemas import Candidate, HistoryStep, Usage


class ModelOutage(Exception):
    """A model service was unavailable; the work that needed it must wait and run again."""

    def __init__(self, role: str, detail: str) -> None:
        super().__init__(f"the {role.replace('_', ' ')} service was unavailable: {detail}")
        self.role = role
        self.detail = detail


class ModelTimeout(ModelOutage):
    """A model call got no answer within its time limit (``limit_s`` when the caller's own).

    Like an outage it leaves the batch unapplied; unlike one it is not worth rerunning (the same
    call would take as long again), so the runner fails the job naming the role and the limit.
    """

    def __init__(self, role: str, detail: str, limit_s: float | None = None) -> None:
        super().__init__(role, detail)
        self.args = (f"the {role.replace('_', ' ')} service timed out: {detail}",)
        self.limit_s = limit_s


class ModelRefused(Exception):
    """A model service refused the caller (its token): every further call would be refused too."""

    def __init__(self, role: str, detail: str) -> None:
        super().__init__(f"the {role.replace('_', ' ')} service refused the call: {detail}")
        self.role = role
        self.detail = detail


@dataclass
class NodeState:
    """What a model needs to know about one node: the page it shows and how the agent got there.

    ``history`` holds the steps from the root to this node (each step: the page *before* the
    action, the reasoning and the action). ``url_history`` holds the URLs of the pages before this
    one, oldest first, so a world model can answer ``go_back``. ``k`` is how many distinct
    candidates to propose (the job spec's, passed through: the search does not use it); ``seed``
    comes from the selection's generator so that deterministic backends give the same answers
    when a job is resumed.
    """

    objective: str
    observation: str
    url: str
    history: list[HistoryStep] = field(default_factory=list)
    url_history: list[str] = field(default_factory=list)
    node_id: int = 0
    depth: int = 0
    k: int = field(default=JobSpec().k)
    seed: int | None = None


@dataclass
class Proposal:
    """The policy's answer for one node; ``error`` says why it is empty or short, if known."""

    candidates: list[Candidate]
    usage: Usage = field(default_factory=Usage)
    error: str | None = None


@dataclass
class Prediction:
    """The next page for one action: the world model's, or the cache's (``cached``) for its URL."""

    observation: str
    url: str
    usage: Usage = field(default_factory=Usage)
    cached: bool = False
    note: str = ""  # the predictor had to work around something (a draft it could not continue)
    # set by the search, not the model: "hit" when the page came from the URL cache, "miss" when
    # this prediction became the cached page, None when the cache was not consulted
    page_cache: str | None = None


@dataclass
class UrlGuess:
    """The world model's reply up to the next page's URL: the first of two phases."""

    url: str
    draft: str  # the reply so far; ``finish_pages`` continues it ("" : predict from scratch)
    usage: Usage = field(default_factory=Usage)
    observation: str | None = None  # the reply held the whole page already


@dataclass
class ScoreInput:
    """One child to score: the trajectory up to and including its action, and the page it led to."""

    trajectory: list[HistoryStep]
    observation: str
    url: str = ""
    seed: int | None = None
    parent_id: int | None = None  # the expanded node (the call log names the child by it)


@dataclass
class Score:
    """The reward model's verdict: ``score`` 1-5, ``value`` in [0, 1] is what the search uses."""

    score: int
    reason: str
    value: float
    usage: Usage = field(default_factory=Usage)


@runtime_checkable
class Proposer(Protocol):
    async def propose(self, state: NodeState) -> Proposal: ...


@runtime_checkable
class Predictor(Protocol):
    """The world model. ``predict`` answers in one call per action; with ``Models.url_first`` the
    search asks ``predict_urls`` first and ``finish_pages`` only for the URLs its cache misses."""

    async def predict(self, state: NodeState, actions: list[str]) -> list[Prediction | Exception]:
        """One result per action, in order; a failing action is its exception, not a raise."""
        ...

    async def predict_urls(self, state: NodeState, actions: list[str]) -> list[UrlGuess | Exception]:
        """One guess per action, in order; a failing action is its exception, not a raise."""
        ...

    async def finish_pages(
        self, state: NodeState, actions: list[str], guesses: list[UrlGuess]
    ) -> list[Prediction | Exception]:
        """Each guess continued to its page, in order; a failing action is its exception."""
        ...


@runtime_checkable
class Scorer(Protocol):
    async def score(self, objective: str, items: list[ScoreInput]) -> list[Score | Exception]:
        """One result per item, in order; a failing item is its exception, not a raise."""
        ...


@runtime_checkable
class PageCache(Protocol):
    """The URL cache, used a batch at a time (one round trip to Redis per call)."""

    async def get_many(self, urls: Sequence[str]) -> list[str | None]:
        """The page stored under each URL, or None; a lookup changes nothing."""
        ...

    async def get_or_set_many(self, items: Sequence[tuple[str, str]]) -> list[tuple[str, bool]]:
        """For each ``(url, page)`` in order: store the page unless one is there (an earlier item
        of the same URL counts); ``(page to use, hit)``."""
        ...


@dataclass
class Models:
    """The three roles one search uses. ``url_first``: ask the world model for URLs first (the
    search turns it off when the predictor says it cannot continue a reply)."""

    proposer: Proposer
    predictor: Predictor
    scorer: Scorer
    url_first: bool = False
