"""Scripted model replies for the demo: the example site's graph stands in for three real models.

Each function has the scripted backend's signature ``fn(messages, *, n, seed, temperature)`` and
reads the page and the action out of the prompt that ``common.prompts`` built, then answers in
the paper's reply format, so the services parse these replies exactly as they parse a model's:

- ``policy``: "Let's think step-by-step. ... In summary, the next action I will perform is
  ```click [id]```", choosing among the page's actions in ``site.json`` (and ``stop [answer]`` on
  the goal page) in an order fixed by the seed. Temperature is ignored: the order already varies
  with the seed, and a demo must repeat exactly.
- ``world_model``: the next page of the graph with its ``URL:`` line. Typing other words into a
  search field still runs the site's one search; any other action the graph does not know
  leaves the page as it was (a click on something that does not navigate).
- ``reward``: "Reason: ...\\nScore: N" graded by progress toward the answer. The reward service
  also asks the same model for rollback reflections; those get a reflection ending in
  ``go_back``; and for pruning's redundancy judgements (``compare``): two actions are redundant
  when they are of one kind and led to the same page of the site.

A page the site does not have (a real model upstream invented it) still gets an answer: the
policy clicks links the page shows, the world model keeps the page, the reward gives 1. A task
that is not the example site's (another objective, or a start page on another site) is refused
with an ``LLMRequestError`` that says so and how to serve a real model: the scripts know one
task, and their answers to any other would be nonsense that looks like a search result.
"""

from __future__ import annotations

import random
import re

from common.actions import ActionParseError, ActionType, parse_action
from common.llm.base import LLMRequestError
from common.observation import parse_observation
from common.prompts.template import Message
from common.prompts.templates import COMPARE, POLICY, REFLECTION, REWARD, WORLD_MODEL
from example_site import Page, Site, Transition, load_site

_LAST_STATE = "\nThe current web page's accessibility tree of the last state:\n"
_TITLE = re.compile(r"^Tab \d+ \(current\): (.*)$", re.MULTILINE)
_LAST_ACTION = re.compile(r"^- ACTION: (.*)$", re.MULTILINE)


def _user(messages: list[Message], template_system: str, role: str) -> str:
    """The user turn of a prompt built from the template whose system text is ``template_system``."""
    if not messages or messages[0].get("content") != template_system:
        raise ValueError(f"the {role} script was sent a prompt that is not the {role} prompt")
    return next(m["content"] for m in reversed(messages) if m["role"] == "user")


_SECTIONS = {
    "policy": "POLICY",
    "world model": "WORLD_MODEL",
    "reward": "REWARD",
    "reflection": "REWARD",
    "compare": "REWARD",
}


def _check_task(site: Site, objective: str | None, role: str) -> None:
    """Refuse a prompt whose objective is not the example task's (``None``: the prompt has none)."""
    if objective is None or objective.strip() == site.task.intent.strip():
        return
    section = _SECTIONS[role]
    raise LLMRequestError(
        f"the example site's scripted {role} answers only the example task ({site.task.intent!r}), "
        f"not {objective[:120]!r}: serve a real model for this role "
        f"(WEBSYNTH_{section}__LLM__BACKEND=openai and its MODEL, e.g. behind `websynth serve openai`)"
    )


def _check_site(site: Site, page: Page | None, url: str, role: str) -> None:
    """Refuse a page that is neither one of the site's nor at its address (another site's task)."""
    if page is None and url and not url.startswith(site.base_url):
        raise LLMRequestError(
            f"the example site's scripted {role} knows only {site.base_url}, not {url[:120]!r}: "
            "serve a real model for this role (WEBSYNTH_WORLD_MODEL__LLM__BACKEND=openai and its MODEL)"
        )


def _objective(text: str, start: str, end: str) -> str | None:
    """The objective between ``start`` (at the very beginning of ``text``) and ``end``, if given."""
    if not text.startswith(start):
        return None
    cut = text.find(end, len(start))
    return text[len(start) : cut] if cut >= 0 else None


def _between(text: str, start: str, end: str) -> str:
    """The text after the last ``start`` up to the next ``end``."""
    at = text.rfind(start)
    if at < 0:
        raise ValueError(f"the prompt has no {start.strip()!r} section")
    body = text[at + len(start) :]
    cut = body.find(end)
    return body if cut < 0 else body[:cut]


def _split_url(section: str) -> tuple[str, str]:
    """``(page, url)`` of an observation section that may end in a ``URL: ...`` line."""
    page, sep, url = section.rstrip("\n").rpartition("\nURL: ")
    if not sep or "\n" in url:
        return section.strip("\n"), ""
    return page, url.strip()


def _identify(site: Site, observation: str, url: str) -> Page | None:
    """The site's page shown in a prompt: by its URL, else by its tab title."""
    if url in site.pages:
        return site.pages[url]
    title = _TITLE.search(observation)
    return site.page_by_title(title.group(1)) if title else None


def _short(title: str) -> str:
    return title if len(title) <= 60 else title[:57] + "..."


# --- policy ----------------------------------------------------------------------------------------


def _policy_choices(site: Site, page: Page | None, observation: str) -> list[tuple[str, str]]:
    """``(action, reason)`` pairs that make sense on this page."""
    if page is None:
        links = [e for e in parse_observation(observation).interactive_elements() if e.role == "link"]
        return [(f"click [{e.id}]", f"The link '{e.name}' may lead towards the objective.") for e in links]
    choices = [(t.action, t.reason) for t in site.transitions_from(page.url)]
    if page.url == site.task.goal_url:
        choices.append((f"stop [{site.task.answer}]", site.task.answer_reason))
    return choices


def policy(messages: list[Message], *, n: int, seed: int | None, temperature: float) -> list[str]:
    """``n`` policy replies: the page's sensible actions in a seeded order, repeated when n is larger."""
    del temperature
    site = load_site()
    user = _user(messages, POLICY.system, "policy")
    _check_task(site, _objective(user, "OBJECTIVE:\n", "\n\nTRAJECTORY:\n"), "policy")
    observation, url = _split_url(_between(user, "\n\nOBSERVATION:\n", "\n\nWhat's the next action?"))
    page = _identify(site, observation, url)
    choices = _policy_choices(site, page, observation)
    where = f"the page '{_short(page.title)}'" if page else "a page that is not part of the site"
    if not choices:
        return [
            f"Let's think step-by-step. This is {where} and nothing on it helps. "
            "In summary, the next action I will perform is ```stop [N/A]```"
        ] * n
    order = list(choices)
    random.Random(f"policy:{seed}").shuffle(order)
    return [
        f"Let's think step-by-step. This is {where}. {reason} "
        f"In summary, the next action I will perform is ```{action}```"
        for action, reason in (order[i % len(order)] for i in range(n))
    ]


# --- world model -----------------------------------------------------------------------------------


def _next_page(site: Site, page: Page | None, action_text: str) -> tuple[Transition | None, Page | None]:
    """The transition this action takes on this page, and the page it leads to."""
    if page is None:
        return None, None
    transition = site.transition(page.url, action_text)
    if transition is None:
        # typing other words into the search field still runs a search
        try:
            action = parse_action(action_text)
        except ActionParseError:
            return None, page
        if action.type is ActionType.TYPE and action.press_enter:
            transition = next(
                (
                    t
                    for t in site.transitions_from(page.url)
                    if t.action.startswith(f"type [{action.element_id}] ")
                ),
                None,
            )
    if transition is None:
        return None, page
    return transition, site.page(transition.next_url)


def world_model(messages: list[Message], *, n: int, seed: int | None, temperature: float) -> list[str]:
    """The next page of the graph in the paper's format, with the ``URL:`` line our template asks for."""
    del seed, temperature
    site = load_site()
    user = _user(messages, WORLD_MODEL.system, "world model")
    _check_task(site, _objective(user, "OBJECTIVE:\n", "\n\nCurrent web page observation:\n"), "world model")
    observation, url = _split_url(_between(user, "Current web page observation:\n", "\n\nExecuted action:\n"))
    action = _between(user, "\n\nExecuted action:\n", "\n\nPredict the next web page observation:").strip()
    page = _identify(site, observation, url)
    _check_site(site, page, url, "world model")
    transition, target = _next_page(site, page, action)
    if transition is not None and target is not None:
        thought = f"The action {action} opens '{_short(target.title)}'."
        next_page, next_url = target.text, target.url
    else:
        thought = f"The action {action} does not navigate anywhere, so the page stays as it is."
        next_page, next_url = observation, url or (page.url if page else "")
    url_line = f"URL: {next_url}\n" if next_url else ""
    reply = (
        f"Let's think step-by-step. {thought}\n{url_line}"
        f"In summary, the next web page observation is ```\n{next_page}\n``` [END]"
    )
    return [reply] * n


# --- reward and reflection -------------------------------------------------------------------------


def _grade(site: Site, action_text: str, page: Page | None) -> tuple[int, str]:
    """The score of the step ``action_text`` that showed ``page``, with its reason."""
    task = site.task
    if action_text.startswith("stop"):
        try:
            answer = parse_action(action_text).text or ""
        except ActionParseError:
            answer = ""
        found = [name for name in task.must_include if name.lower() in answer.lower()]
        if len(found) == len(task.must_include):
            return 5, f"The agent found the reviews and answered {answer!r}, naming every reviewer asked for."
        if found:
            return 3, f"The answer {answer!r} names only some of the reviewers asked for."
        return 1, f"The agent stopped with {answer!r}, which does not answer the objective."
    if page is None:
        return 1, "The page is not part of the site, so the step cannot lead to the answer."
    step = next((t for t in site.transitions if t.action == action_text and t.next_url == page.url), None)
    if step is None:
        return 1, f"The action {action_text} left the agent where it was, on '{_short(page.title)}'."
    before, after = site.steps_to_answer(step.url), site.steps_to_answer(page.url)
    where = f"'{_short(page.title)}'"
    if before is None or after is None or after > before:
        return 1, f"The action {action_text} moved away from the answer, to {where}."
    if after == before:
        return 2, f"The action {action_text} reached {where}, which is no closer to the answer."
    left = after - 1
    score = 4 if after <= 2 else 3
    return score, (
        f"The action {action_text} made progress: {where} is {left} step{'s' if left != 1 else ''} "
        "from the page that answers the objective."
    )


def _reward_reply(user: str, site: Site) -> str:
    actions = _LAST_ACTION.findall(user.split(_LAST_STATE)[0])
    observation, url = _split_url(_between(user, _LAST_STATE, "\n\n** Your Response **:"))
    if not actions:
        return "Reason: No action has been taken yet, so nothing toward the objective is done.\nScore: 1"
    score, reason = _grade(site, actions[-1].strip(), _identify(site, observation, url))
    return f"Reason: {reason}\nScore: {score}"


def _reflection_reply(user: str, site: Site) -> str:
    failed = _between(user, "Previously, the action:\n```\n", "\n```").strip()
    parent, parent_url = _split_url(_between(user, "\n\nLast Observation:\n", "\n\nCurrent Observation:\n"))
    current, current_url = _split_url(
        _between(user, "\n\nCurrent Observation:\n", "\n\nWhat's the next action?")
    )
    parent_page, failed_page = _identify(site, parent, parent_url), _identify(site, current, current_url)
    there = f"'{_short(failed_page.title)}'" if failed_page else "a page outside the site"
    back = f"'{_short(parent_page.title)}'" if parent_page else "the previous page"
    return (
        f"Let's think step-by-step. The action {failed} took me to {there}, which brings me no closer "
        f"to the objective: {site.task.intent}. Going back to {back} lets me take a step that leads "
        "to the answer instead. "
        "In summary, the next action I will perform is ```go_back```"
    )


def _compare_reply(user: str, site: Site) -> str:
    def side(name: str, end: str) -> tuple[str, Page | None]:
        action = _between(user, f"\n\nACTION {name}:\n", f"\nNEXT WEB PAGE AFTER ACTION {name}:\n").strip()
        page, url = _split_url(_between(user, f"\nNEXT WEB PAGE AFTER ACTION {name}:\n", end))
        return action, _identify(site, page, url)

    (action_a, page_a), (action_b, page_b) = side("A", "\n\nACTION B:\n"), side("B", "\n\nAre action A")
    kind_a, kind_b = action_a.split(" ", 1)[0], action_b.split(" ", 1)[0]
    if page_a is not None and page_b is not None and page_a.url == page_b.url and kind_a == kind_b:
        return f"Reason: Both {kind_a} actions lead to '{_short(page_a.title)}'.\nRedundant: yes"
    return "Reason: The two actions do different things or lead to different pages.\nRedundant: no"


def reward(messages: list[Message], *, n: int, seed: int | None, temperature: float) -> list[str]:
    """A "Reason: ... / Score: N" grade, a rollback reflection or a redundancy judgement."""
    del seed, temperature
    site = load_site()
    system = messages[0].get("content") if messages else None
    if system == COMPARE.system:
        user = _user(messages, COMPARE.system, "compare")
        _check_task(site, _objective(user, "OBJECTIVE:\n", "\n\nWEB PAGE:\n"), "compare")
        return [_compare_reply(user, site)] * n
    if system == REFLECTION.system:
        user = _user(messages, REFLECTION.system, "reflection")
        _check_task(site, _objective(user, "OBJECTIVE:\n", "\n\nTRAJECTORY:\n"), "reflection")
        return [_reflection_reply(user, site)] * n
    user = _user(messages, REWARD.system, "reward")
    _check_task(site, _objective(user, "** High-level Instruction **:", "\n** Action History **"), "reward")
    return [_reward_reply(user, site)] * n
