"""A scripted Magento-admin site over real WebArena pages, and scripted models that browse it.

The pages are real accessibility trees from ``transitions_shopping_admin.json`` (task 1 of that
file walks dashboard -> product 33 -> SALES menu -> REPORTS menu, which is our goal path) and
product pages from ``initial_states.jsonl`` as dead ends. WebArena keeps the URL when a menu
opens; the scripted world model gives an opened menu its own ``?menu=`` query so the URL cache,
which keys pages by normalised URL (fragments dropped, queries kept), keeps those states apart.

The three models are deterministic stand-ins for the GPU models (``Scripted*``): the policy
proposes the page's scripted actions, the world model returns the edge's target page, the reward
model scores the page an action led to.
"""

from __future__ import annotations

import json
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from common.cache import MemoryPageCache
from common.job_spec import JobSpec
from common.schemas import Candidate, Usage
from services.search.mcts import MCTSConfig, Models, NodeState, Prediction, Proposal, Score, ScoreInput

ADMIN = "http://ec2-3-14-123-57.us-east-2.compute.amazonaws.com:7780/admin"
OBJECTIVE = "What is the top-5 best-selling brand in Year 2021"
GOAL_PATH = ["click [1173]", "click [1310]", "click [1330]"]  # the real agent's last three steps


@dataclass
class Page:
    key: str
    url: str
    observation: str
    score: int  # what the reward model gives an action that leads here (1..5)


@dataclass
class Edge:
    action: str
    target: str  # page key; "" for stop
    reasoning: str
    generate: str | None = None  # the world model "imagines" this page's text instead of the target's


@dataclass
class Site:
    pages: dict[str, Page]
    edges: dict[str, list[Edge]]
    stop_score: int = 1

    def by_url(self, url: str) -> Page:
        return next(p for p in self.pages.values() if p.url == url)

    @property
    def root(self) -> Page:
        return self.pages["dashboard"]


def load_site(fixtures_dir: Path) -> Site:
    transitions = json.loads((fixtures_dir / "webarena" / "transitions_shopping_admin.json").read_text())
    states = {}
    for line in (fixtures_dir / "webarena" / "initial_states.jsonl").read_text().splitlines():
        row = json.loads(line)
        states.setdefault(row["start_url"], row["state"])
    t = transitions
    pages = [
        Page("dashboard", f"{ADMIN}/admin/dashboard/", t[3]["observation"], 1),
        Page("product", f"{ADMIN}/catalog/product/edit/id/33/", t[3]["next_state_acctree"], 4),
        Page(
            "product_sales", f"{ADMIN}/catalog/product/edit/id/33/?menu=sales", t[4]["next_state_acctree"], 4
        ),
        Page(
            "product_reports",
            f"{ADMIN}/catalog/product/edit/id/33/?menu=reports",
            t[5]["next_state_acctree"],
            5,
        ),
        Page("sales_menu", f"{ADMIN}/admin/dashboard/?menu=sales", t[9]["observation"], 2),
        Page("orders", f"{ADMIN}/sales/order/", t[9]["next_state_acctree"], 2),
        Page(
            "product_237",
            f"{ADMIN}/catalog/product/edit/id/237/",
            states[f"{ADMIN}/catalog/product/edit/id/237/"],
            1,
        ),
        Page(
            "product_418",
            f"{ADMIN}/catalog/product/edit/id/418/",
            states[f"{ADMIN}/catalog/product/edit/id/418/"],
            1,
        ),
    ]
    stop = Edge("stop [N/A]", "", "Nothing here answers the question.")
    edges = {
        "dashboard": [
            Edge("click [1173]", "product", "The bestseller row leads to the product."),
            Edge("click [12]", "sales_menu", "Sales may hold the reports."),
            stop,
        ],
        "sales_menu": [
            Edge("click [466]", "orders", "Orders list sales."),
            # A second branch reaching product 33: the world model imagines a slightly different
            # page for it, and the URL cache must hand back the first page generated for the URL.
            Edge("click [1173]", "product", "Open the bestseller.", generate=t[4]["next_state_acctree"]),
            stop,
        ],
        "product": [
            Edge("click [1310]", "product_sales", "The SALES menu may link to reports."),
            Edge("type [2255] [yoga strap] [1]", "product_418", "Search for the product."),
            stop,
        ],
        "product_sales": [
            Edge("click [1330]", "product_reports", "REPORTS has the bestsellers report."),
            Edge("click [1314]", "product_237", "The catalog lists products."),
            stop,
        ],
        "orders": [
            Edge("click [1310]", "product_237", "The catalog lists products."),
            Edge("click [1326]", "product_418", "Reports."),
            stop,
        ],
    }
    return Site({p.key: p for p in pages}, edges)


def _usage(text: str) -> Usage:
    return Usage(prompt_tokens=len(text) // 4, completion_tokens=20, calls=1)


@dataclass
class ScriptedProposer:
    site: Site
    calls: list[NodeState] = field(default_factory=list)

    async def propose(self, state: NodeState) -> Proposal:
        self.calls.append(state)
        edges = self.site.edges.get(self.site.by_url(state.url).key, [])
        cands = [Candidate(action=e.action, reasoning=e.reasoning) for e in edges]
        return Proposal(candidates=cands, usage=_usage(state.observation))


@dataclass
class ScriptedPredictor:
    site: Site
    calls: list[tuple[NodeState, list[str]]] = field(default_factory=list)

    async def predict(self, state: NodeState, actions: list[str]) -> list[Prediction | Exception]:
        self.calls.append((state, list(actions)))
        edges = {e.action: e for e in self.site.edges.get(self.site.by_url(state.url).key, [])}
        out: list[Prediction | Exception] = []
        for action in actions:
            edge = edges.get(action)
            if edge is None:
                out.append(KeyError(f"no transition for {action}"))
                continue
            target = self.site.pages[edge.target]
            out.append(Prediction(edge.generate or target.observation, target.url, _usage(state.observation)))
        return out


@dataclass
class ScriptedScorer:
    site: Site
    calls: list[list[ScoreInput]] = field(default_factory=list)

    async def score(self, objective: str, items: list[ScoreInput]) -> list[Score | Exception]:
        self.calls.append(list(items))
        out: list[Score | Exception] = []
        for item in items:
            last = item.trajectory[-1].action
            score = self.site.stop_score if last.startswith("stop") else self.site.by_url(item.url).score
            out.append(Score(score, f"scored {score}", (score - 1) / 4, _usage(item.observation)))
        return out


def scripted_models(site: Site) -> Models:
    return Models(ScriptedProposer(site), ScriptedPredictor(site), ScriptedScorer(site))


def page_cache() -> MemoryPageCache:
    """The real in-memory page cache, scoped to one test job."""
    return MemoryPageCache(world_model_id="scripted-site", job_id=uuid.uuid4().hex)


def mcts_config(**knobs: object) -> MCTSConfig:
    """The search's view of a job spec with these knobs, the others at their defaults but W = 1
    (one leaf per batch) unless ``parallel`` is given: most tests pin the one-leaf search."""
    return MCTSConfig.of(JobSpec(**{"parallel": 1, **knobs}))


class ScriptedFlatScorer(ScriptedScorer):
    """Scores every candidate alike, so the seed's tie-breaking decides the tree's shape."""

    async def score(self, objective, items):
        return [s.__class__(3, "meh", 0.5, s.usage) for s in await super().score(objective, items)]
