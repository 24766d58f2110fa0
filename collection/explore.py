"""Random exploration: which action to try next on a page, as a pure function of page and generator.

The paper's Stage 1 collects transitions "by random exploration in this environment" (section 3.1).
A uniform choice over all candidate actions would spend almost every step on links, since pages
have dozens of them and one search box, so the choice has two levels: first a kind of action by
its weight (among the kinds the page allows), then one element of that kind uniformly. Typed text
comes from a supplied word list, else from the page's own words, so queries look like the site.
"""

from __future__ import annotations

import random
import re
from collections.abc import Sequence
from dataclasses import dataclass

from common.actions import Action, ActionType
from common.observation import Element, Observation

# Roles that take text (type) and roles that are clicked; both are in the domain core's
# interactive set. Anything else interactive (slider, scrollbar) is only hovered.
TEXT_ROLES = frozenset({"textbox", "searchbox", "combobox", "spinbutton"})
CLICK_ROLES = frozenset(
    {
        "link", "button", "checkbox", "radio", "menuitem", "menuitemcheckbox", "menuitemradio",
        "option", "tab", "treeitem", "switch", "DisclosureTriangle", "PopUpButton", "ToggleButton",
    }
)  # fmt: skip
_WORD_RE = re.compile(r"[^\W\d_]{3,}")
MAX_TYPED_WORDS = 3


@dataclass(frozen=True)
class ActionWeights:
    """Relative weights of the kinds of action; a kind the page cannot do is left out."""

    click: float = 6.0
    type: float = 2.0
    hover: float = 0.5
    scroll: float = 1.0
    go_back: float = 1.0

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if value < 0:
                raise ValueError(f"action weight {name} must be >= 0, got {value}")


def page_words(observation: Observation) -> list[str]:
    """The distinct words (3+ letters) of the page's element names, in page order."""
    seen: dict[str, None] = {}
    for element in observation.elements:
        for word in _WORD_RE.findall(element.text):
            seen.setdefault(word.lower(), None)
    return list(seen)


def typed_text(rng: random.Random, words: Sequence[str]) -> str:
    """One to three words drawn from ``words`` (``"test"`` when there are none)."""
    if not words:
        return "test"
    return " ".join(rng.choice(words) for _ in range(rng.randint(1, MAX_TYPED_WORDS)))


def element_candidates(observation: Observation) -> dict[str, list[Element]]:
    """The elements each element action (click, type, hover) could target on this page."""
    interactive = observation.interactive_elements()
    return {
        "click": [e for e in interactive if e.role in CLICK_ROLES],
        "type": [e for e in interactive if e.role in TEXT_ROLES],
        "hover": list(interactive),
    }


def choose_action(
    observation: Observation,
    rng: random.Random,
    weights: ActionWeights | None = None,
    words: Sequence[str] | None = None,
    can_go_back: bool = False,
) -> Action:
    """The next exploration action on ``observation``; the same generator state gives the same one."""
    weights = weights or ActionWeights()
    targets = element_candidates(observation)
    kinds = [k for k, els in targets.items() if els] + ["scroll"] + (["go_back"] if can_go_back else [])
    kinds = [k for k in kinds if getattr(weights, k) > 0]
    if not kinds:
        raise ValueError("every possible kind of action on this page has weight 0")
    kind = rng.choices(kinds, weights=[getattr(weights, k) for k in kinds])[0]
    if kind == "scroll":
        return Action(ActionType.SCROLL, direction=rng.choice(("down", "up")))
    if kind == "go_back":
        return Action(ActionType.GO_BACK)
    target = rng.choice(targets[kind])
    if kind == "type":
        vocabulary = list(words) if words else page_words(observation)
        return Action(
            ActionType.TYPE,
            element_id=target.id,
            text=typed_text(rng, vocabulary),
            press_enter=rng.random() < 0.5,
        )
    return Action(ActionType(kind), element_id=target.id)
