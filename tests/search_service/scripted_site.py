"""A scripted Magento-admin site over real WebArena pages, and the scripted backends' reply functions.

The pages are real accessibility trees (``transitions_shopping_admin.json``: the dashboard, product
33, its SALES and REPORTS menus, the sales menu, the orders grid; ``initial_states.jsonl``: two
more product pages). The goal, the REPORTS menu of product 33, is three actions from the
dashboard. Two branches reach product 33 (from the dashboard and from the sales menu), so the
URL cache must hit. An opened menu gets its own ``?menu=`` URL, since WebArena keeps the URL when
a menu opens and the cache keys pages by URL (without the fragment, which it drops).

The reply functions read the page and the action out of the prompt that ``common.prompts`` built
and answer in the paper's formats, so the real roles parse them exactly as they parse a model:
they stand in for the GPU models (the scripted backend), nothing else.
"""

from __future__ import annotations

import json
import random
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from common.prompts.templates import POLICY, REFLECTION, REWARD, WORLD_MODEL

ADMIN = "http://ec2-3-14-123-57.us-east-2.compute.amazonaws.com:7780/admin"
OBJECTIVE = "What is the top-5 best-selling brand in Year 2021"
DASHBOARD_URL = f"{ADMIN}/admin/dashboard/"
PRODUCT_URL = f"{ADMIN}/catalog/product/edit/id/33/"
GOAL_URL = f"{PRODUCT_URL}?menu=reports"

Messages = list[dict[str, str]]


@dataclass
class Edge:
    action: str
    target: str  # a URL, "" for stop
    reasoning: str


@dataclass
class Site:
    pages: dict[str, str]  # url -> page text
    edges: dict[str, list[Edge]]
    scores: dict[str, int]  # url -> the score of a step that reaches it
    root_url: str = DASHBOARD_URL

    @property
    def root_page(self) -> str:
        return self.pages[self.root_url]


def load_site(fixtures_dir: Path) -> Site:
    wa = fixtures_dir / "webarena"
    t = json.loads((wa / "transitions_shopping_admin.json").read_text())
    states: dict[str, str] = {}
    for line in (wa / "initial_states.jsonl").read_text().splitlines():
        row = json.loads(line)
        states.setdefault(row["start_url"], row["state"])
    p237, p418 = f"{ADMIN}/catalog/product/edit/id/237/", f"{ADMIN}/catalog/product/edit/id/418/"
    sales_menu, orders = f"{DASHBOARD_URL}?menu=sales", f"{ADMIN}/sales/order/"
    product_sales = f"{PRODUCT_URL}?menu=sales"
    pages = {
        DASHBOARD_URL: t[3]["observation"],
        PRODUCT_URL: t[3]["next_state_acctree"],
        product_sales: t[4]["next_state_acctree"],
        GOAL_URL: t[5]["next_state_acctree"],
        sales_menu: t[9]["observation"],
        orders: t[9]["next_state_acctree"],
        p237: states[p237],
        p418: states[p418],
    }
    stop = Edge("stop [N/A]", "", "Nothing here answers the question.")
    back_home = Edge("click [8]", DASHBOARD_URL, "The dashboard shows the bestsellers.")
    edges = {
        DASHBOARD_URL: [
            Edge("click [1173]", PRODUCT_URL, "The bestseller row leads to the product."),
            Edge("click [12]", sales_menu, "Sales may hold the reports."),
            stop,
        ],
        sales_menu: [
            Edge("click [466]", orders, "Orders list the sales."),
            Edge("click [1173]", PRODUCT_URL, "Open the bestseller."),
            stop,
        ],
        PRODUCT_URL: [
            Edge("click [1310]", product_sales, "The SALES menu may link to reports."),
            Edge("type [2255] [yoga strap] [1]", p418, "Search for the product."),
            stop,
        ],
        product_sales: [
            Edge("click [1330]", GOAL_URL, "REPORTS has the bestsellers report."),
            Edge("click [1314]", p237, "The catalog lists products."),
            stop,
        ],
        orders: [
            Edge("click [1310]", p237, "The catalog lists products."),
            Edge("click [1326]", p418, "Content may list brands."),
            stop,
        ],
        p237: [back_home, stop],
        p418: [back_home, stop],
        GOAL_URL: [Edge("stop [Sprite]", "", "The report names the brands.")],
    }
    scores = {
        DASHBOARD_URL: 2, PRODUCT_URL: 4, product_sales: 4, GOAL_URL: 5,
        sales_menu: 2, orders: 2, p237: 1, p418: 1,
    }  # fmt: skip
    return Site(pages, edges, scores)


# --- reading the prompts ---------------------------------------------------------------------------


def _user(messages: list[dict[str, str]]) -> str:
    return next(m["content"] for m in reversed(messages) if m["role"] == "user")


def _between(text: str, start: str, end: str) -> str:
    at = text.rfind(start)
    if at < 0:
        raise ValueError(f"prompt has no {start.strip()!r} section")
    body = text[at + len(start) :]
    cut = body.find(end)
    return body if cut < 0 else body[:cut]


def _url_of(section: str) -> str:
    _, sep, url = section.rstrip("\n").rpartition("\nURL: ")
    return url.strip() if sep else ""


_LAST_ACTION = re.compile(r"^- ACTION: (.*)$", re.MULTILINE)


# --- the reply functions ----------------------------------------------------------------------------


@dataclass
class Script:
    """Reply functions for the three scripted backends, with optional delay and failure injection.

    ``delay_s`` slows every call of a role; ``hold_policy_call`` (1-based) blocks that policy call
    until ``release`` is set, with ``held`` set while it waits, so a test can act at a known point
    in the middle of an iteration. ``garbage_urls`` makes the world model answer a prose non-page
    for actions that lead to those URLs; ``failing_urls`` makes the reward model's backend fail
    outright for steps that reach them. ``vary_pages`` makes the world model imagine each page a
    little differently at every call (a line naming the call), as a sampling model does: then only
    the URL cache keeps one page per URL.
    """

    site: Site
    delay_s: dict[str, float] = field(default_factory=dict)
    garbage_urls: set[str] = field(default_factory=set)
    failing_urls: set[str] = field(default_factory=set)
    vary_pages: bool = False
    hold_policy_call: int | None = None
    held: threading.Event = field(default_factory=threading.Event)
    release: threading.Event = field(default_factory=threading.Event)
    calls: dict[str, int] = field(default_factory=lambda: {"policy": 0, "world_model": 0, "reward": 0})
    policy_pages: list[str] = field(default_factory=list)  # the URL of each policy call, in order

    def _enter(self, role: str) -> None:
        self.calls[role] += 1
        if self.delay_s.get(role):
            time.sleep(self.delay_s[role])
        if role == "policy" and self.calls[role] == self.hold_policy_call:
            self.held.set()
            self.release.wait(timeout=60)

    def policy(self, messages: Messages, *, n: int, seed: int | None, temperature: float) -> list[str]:
        assert messages[0]["content"] == POLICY.system
        self._enter("policy")
        url = _url_of(_between(_user(messages), "\n\nOBSERVATION:\n", "\n\nWhat's the next action?"))
        self.policy_pages.append(url)
        edges = list(self.site.edges.get(url, []))
        random.Random(f"policy:{seed}").shuffle(edges)
        if not edges:
            edges = [Edge("stop [N/A]", "", "This page is not part of the site.")]
        return [
            f"Let's think step-by-step. {e.reasoning} "
            f"In summary, the next action I will perform is ```{e.action}```"
            for e in (edges[i % len(edges)] for i in range(n))
        ]

    def world_model(self, messages: Messages, *, n: int, seed: int | None, temperature: float) -> list[str]:
        assert messages[0]["content"] == WORLD_MODEL.system
        self._enter("world_model")
        user = _user(messages)
        url = _url_of(_between(user, "Current web page observation:\n", "\n\nExecuted action:\n"))
        action = _between(user, "\n\nExecuted action:\n", "\n\nPredict the next web page").strip()
        edge = next((e for e in self.site.edges.get(url, []) if e.action == action), None)
        target = edge.target if edge and edge.target else url
        if target in self.garbage_urls:
            return ["I am not sure what the page would look like after that."] * n
        page = self.site.pages.get(target, self.site.root_page)
        if self.vary_pages:
            page += f"\n\t[99999] StaticText 'imagined at call {self.calls['world_model']}'"
        return [f"URL: {target}\nIn summary, the next web page observation is ```\n{page}\n```"] * n

    def reward(self, messages: Messages, *, n: int, seed: int | None, temperature: float) -> list[str]:
        user = _user(messages)
        if messages[0]["content"] == REFLECTION.system:
            return [
                "Let's think step-by-step. That action led away from the bestsellers report, so I "
                "should return to the previous page and try another way. "
                "In summary, the next action I will perform is ```go_back```"
            ] * n
        assert messages[0]["content"] == REWARD.system
        self._enter("reward")
        url = _url_of(
            _between(
                user,
                "The current web page's accessibility tree of the last state:\n",
                "\n\n** Your Response **:",
            )
        )
        if url in self.failing_urls:
            raise RuntimeError(f"scripted reward backend is down for {url}")
        actions = _LAST_ACTION.findall(user)
        score = 1 if actions and actions[-1].startswith("stop") else self.site.scores.get(url, 1)
        return [f"Reason: the step reached a page worth {score}.\nScore: {score}"] * n
