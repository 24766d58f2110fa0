"""Scripted policies for the example-site suite, reading the real browser's pages by name.

``ScriptedExampleSiteOracle`` walks the shortest path of ``site.json`` (search the product, open
it, open its reviews) and answers with the task's answer; ``ScriptedExampleSiteWrongPolicy``
walks the same path but answers with only one of the two reviewers, so the harness must fail it.
Element ids come from the page the browser shows (Chromium numbers them per load), found by role
and name; the page is recognised by its title.
"""

from __future__ import annotations

from common.observation import Observation, parse_observation
from evaluation.agents import AgentInput, Decision
from example_site import load_site

PRODUCT = "Aurora ANC Wireless Over-Ear Headphones"


def _element_id(obs: Observation, role: str, starts_with: str) -> str | None:
    for element in obs.elements:
        if element.role == role and element.text.startswith(starts_with):
            return element.id
    return None


def _walk(obs: Observation, answer: str) -> tuple[str | None, str]:
    """The next action on the shortest path to the reviews, and ``stop [answer]`` there."""
    title = obs.title or ""
    if title.startswith(PRODUCT) and title.endswith(" - Reviews"):
        return f"stop [{answer}]", "the reviews page names the reviewers"
    if title.startswith(PRODUCT):
        found = _element_id(obs, "link", "Reviews")
        return (f"click [{found}]" if found else None), "open the reviews tab"
    if title.startswith("Search results"):
        found = _element_id(obs, "link", PRODUCT)
        return (f"click [{found}]" if found else None), "open the product"
    found = _element_id(obs, "combobox", "Search")
    return (f"type [{found}] [Aurora ANC headphones] [1]" if found else None), "search for the product"


class _Walker:
    answer: str
    name: str

    async def act(self, step: AgentInput) -> Decision:
        action, why = _walk(parse_observation(step.observation), self.answer)
        if action is None:
            return Decision(None, error=f"no valid action: {why}: the element is not on the page")
        return Decision(action, reasoning=why, raw=action)

    async def aclose(self) -> None:
        pass


class ScriptedExampleSiteOracle(_Walker):
    name = "scripted:example-site-oracle"

    def __init__(self) -> None:
        self.answer = load_site().task.answer


class ScriptedExampleSiteWrongPolicy(_Walker):
    """Right path, wrong answer: it names one of the two reviewers."""

    name = "scripted:example-site-wrong"

    def __init__(self) -> None:
        self.answer = load_site().task.must_include[0]
