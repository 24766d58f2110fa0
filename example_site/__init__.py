"""The demo's example site: a small web shop, shipped as project data.

The same site exists twice: ``pages/*.txt`` are its pages in WebArena's accessibility-tree text
(what the world model predicts and the policy reads) and ``html/*.html`` are real static pages
(what a browser shows, served by any static file server). ``site.json`` is the graph that ties
them together: each page's URL, the actions that lead from one page to another, and the example
task whose answer sits several steps from the start page. The scripted demo models
(``example_site.scripted``) answer from this graph.
"""

from __future__ import annotations

import json
from collections import deque
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

SITE_DIR = Path(__file__).resolve().parent
HTML_DIR = SITE_DIR / "html"


@dataclass(frozen=True)
class Page:
    name: str
    url: str
    title: str
    text: str  # the page in WebArena's format, byte for byte as shipped
    file: Path
    html: Path


@dataclass(frozen=True)
class Transition:
    url: str
    action: str  # canonical WebArena action string
    next_url: str
    reason: str


@dataclass(frozen=True)
class Task:
    """The example task; ``config`` is its WebArena task config (``intent``, ``start_url``, ``eval``)."""

    intent: str
    start_url: str
    goal_url: str
    answer: str
    answer_reason: str  # the policy's reasoning for ``stop [answer]`` on the goal page
    must_include: tuple[str, ...]
    config: dict[str, Any] = field(compare=False)


@dataclass(frozen=True)
class Site:
    name: str
    base_url: str
    pages: dict[str, Page]  # by URL, in site.json order
    transitions: tuple[Transition, ...]
    task: Task

    def page(self, url: str) -> Page:
        """The page at ``url``; a KeyError names the URL when the site has no such page."""
        try:
            return self.pages[url]
        except KeyError:
            raise KeyError(f"the example site has no page at {url!r}") from None

    def page_by_title(self, title: str) -> Page | None:
        return next((p for p in self.pages.values() if p.title == title), None)

    def transitions_from(self, url: str) -> list[Transition]:
        return [t for t in self.transitions if t.url == url]

    def transition(self, url: str, action: str) -> Transition | None:
        return next((t for t in self.transitions if t.url == url and t.action == action), None)

    def shortest_path(self, from_url: str, to_url: str) -> list[Transition] | None:
        """The fewest transitions from one page to another (breadth first), or None if unreachable."""
        previous: dict[str, Transition | None] = {from_url: None}
        queue = deque([from_url])
        while queue:
            url = queue.popleft()
            if url == to_url:
                path: list[Transition] = []
                while (step := previous[url]) is not None:
                    path.append(step)
                    url = step.url
                return path[::-1]
            for t in self.transitions_from(url):
                if t.next_url not in previous:
                    previous[t.next_url] = t
                    queue.append(t.next_url)
        return None

    def steps_to_answer(self, url: str) -> int | None:
        """Actions still needed from ``url`` to answer the task: the path to the goal page plus ``stop``."""
        path = self.shortest_path(url, self.task.goal_url)
        return None if path is None else len(path) + 1

    def task_config(self) -> dict[str, Any]:
        """The task as a WebArena task config with its start page in ``state``, as the search API takes it."""
        return {**self.task.config, "state": self.page(self.task.start_url).text}


@lru_cache(maxsize=1)
def load_site() -> Site:
    """Read site.json and every page it names (cached: the site is immutable package data)."""
    raw = json.loads((SITE_DIR / "site.json").read_text(encoding="utf-8"))
    pages = {}
    for p in raw["pages"]:
        file = SITE_DIR / p["file"]
        pages[p["url"]] = Page(
            name=p["name"],
            url=p["url"],
            title=p["title"],
            text=file.read_text(encoding="utf-8"),
            file=file,
            html=SITE_DIR / p["html"],
        )
    transitions = tuple(
        Transition(t["url"], t["action"], t["next_url"], t["reason"]) for t in raw["transitions"]
    )
    t = raw["task"]
    config = {k: v for k, v in t.items() if k not in ("goal_url", "answer", "answer_reason")}
    task = Task(
        intent=t["intent"],
        start_url=t["start_url"],
        goal_url=t["goal_url"],
        answer=t["answer"],
        answer_reason=t["answer_reason"],
        must_include=tuple(t["eval"]["reference_answers"]["must_include"]),
        config=config,
    )
    return Site(name=raw["name"], base_url=raw["base_url"], pages=pages, transitions=transitions, task=task)
