"""WebArena's id-based action grammar: parse, render, extract from a model reply, validate.

The parser follows ``browser_env/actions.py:create_id_based_action`` of WebArena (commit f62e0b9)
rule for rule, so an action string we accept is one WebArena executes the same way, and one it
rejects we reject too, with an :class:`ActionParseError` that names the problem. Where WebArena
is lenient (trailing text after ``click [12]``, ``scroll down`` without brackets, ``stop`` with no
answer) we are lenient in the same way; :func:`str` of an :class:`Action` is always the canonical
spelling (``type [12] [text] [1]``, ``scroll [down]``, ``stop [answer]``).

Reply extraction (:func:`extract_action`) deliberately differs from WebArena's "first ``` span
anywhere", which picks an inline ```` ```stop``` ```` from the reasoning over the final action and
fails on a language-tagged fence: we take the fenced block after the paper's phrase.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from common.observation import Observation


class ActionParseError(ValueError):
    """A string that is not a WebArena action; the message says what is wrong with it."""


class NoActionFoundError(ActionParseError):
    """A model reply that contains no action at all (no fenced block, no summary phrase)."""


class ActionType(StrEnum):
    CLICK = "click"
    TYPE = "type"
    HOVER = "hover"
    PRESS = "press"
    SCROLL = "scroll"
    NEW_TAB = "new_tab"
    TAB_FOCUS = "tab_focus"
    CLOSE_TAB = "close_tab"
    GOTO = "goto"
    GO_BACK = "go_back"
    GO_FORWARD = "go_forward"
    STOP = "stop"


ELEMENT_ACTIONS = frozenset({ActionType.CLICK, ActionType.TYPE, ActionType.HOVER})
NO_ARGUMENT_ACTIONS = frozenset(
    {ActionType.NEW_TAB, ActionType.CLOSE_TAB, ActionType.GO_BACK, ActionType.GO_FORWARD}
)
SCROLL_DIRECTIONS = ("up", "down")

# browser_env/constants.py: each "+"-separated key is lowercased and looked up here; others pass.
SPECIAL_KEY_MAPPINGS = {
    "backquote": "Backquote",
    "minus": "Minus",
    "equal": "Equal",
    "backslash": "Backslash",
    "backspace": "Backspace",
    "meta": "Meta",
    "tab": "Tab",
    "delete": "Delete",
    "escape": "Escape",
    "arrowdown": "ArrowDown",
    "end": "End",
    "enter": "Enter",
    "home": "Home",
    "insert": "Insert",
    "pagedown": "PageDown",
    "pageup": "PageUp",
    "arrowright": "ArrowRight",
    "arrowup": "ArrowUp",
    **{f"f{i}": f"F{i}" for i in range(1, 13)},
}

# The fields each kind uses; any other field set on an Action would be lost by str(), so the
# constructor rejects it instead of breaking parse_action(str(a)) == a.
_FIELDS = {
    ActionType.CLICK: {"element_id"},
    ActionType.HOVER: {"element_id"},
    ActionType.TYPE: {"element_id", "text", "press_enter"},
    ActionType.PRESS: {"text"},
    ActionType.SCROLL: {"direction"},
    ActionType.TAB_FOCUS: {"tab_index"},
    ActionType.GOTO: {"text"},
    ActionType.STOP: {"text"},
    ActionType.NEW_TAB: set(),
    ActionType.CLOSE_TAB: set(),
    ActionType.GO_BACK: set(),
    ActionType.GO_FORWARD: set(),
}
_OPTIONAL = ("element_id", "text", "press_enter", "direction", "tab_index")


@dataclass(frozen=True)
class Action:
    """One WebArena action. Build it directly or with :func:`parse_action`; both check it."""

    type: ActionType
    element_id: str | None = None
    text: str | None = None
    press_enter: bool | None = None
    direction: str | None = None
    tab_index: int | None = None

    def __post_init__(self) -> None:
        try:
            kind = ActionType(self.type)
        except ValueError:
            raise ActionParseError(f"unknown action type {self.type!r}") from None
        object.__setattr__(self, "type", kind)
        if kind is ActionType.TYPE and self.press_enter is None:
            object.__setattr__(self, "press_enter", True)  # WebArena appends [1] when it is missing
        if kind is ActionType.STOP and self.text is None:
            object.__setattr__(self, "text", "")
        if kind is ActionType.PRESS and self.text:
            object.__setattr__(self, "text", _map_keys(self.text))
        extra = [f for f in _OPTIONAL if getattr(self, f) is not None and f not in _FIELDS[kind]]
        if extra:
            raise ActionParseError(f"{kind.value} takes no {', '.join(extra)}")
        if kind in ELEMENT_ACTIONS and not (self.element_id and self.element_id.isdigit()):
            raise ActionParseError(f"{kind.value} needs a numeric element id, got {self.element_id!r}")
        if kind in (ActionType.TYPE, ActionType.PRESS, ActionType.GOTO) and not self.text:
            what = {ActionType.TYPE: "text to type", ActionType.PRESS: "key combination"}
            raise ActionParseError(f"{kind.value} needs {what.get(kind, 'a url')}")
        if self.text is not None and "\n" in self.text:
            raise ActionParseError(f"{kind.value}: a newline cannot be written in a one-line action")
        if kind is ActionType.SCROLL and self.direction not in SCROLL_DIRECTIONS:
            raise ActionParseError(f"scroll direction must be 'up' or 'down', got {self.direction!r}")
        if kind is ActionType.TAB_FOCUS and (
            isinstance(self.tab_index, bool) or not isinstance(self.tab_index, int) or self.tab_index < 0
        ):
            raise ActionParseError(f"tab_focus needs a tab index >= 0, got {self.tab_index!r}")

    @property
    def needs_element(self) -> bool:
        """Whether the action targets a page element (and so can only run if its id exists)."""
        return self.type in ELEMENT_ACTIONS

    @property
    def is_stop(self) -> bool:
        return self.type is ActionType.STOP

    def __str__(self) -> str:
        kind = self.type
        if kind in (ActionType.CLICK, ActionType.HOVER):
            return f"{kind.value} [{self.element_id}]"
        if kind is ActionType.TYPE:
            return f"type [{self.element_id}] [{self.text}] [{1 if self.press_enter else 0}]"
        if kind is ActionType.SCROLL:
            return f"scroll [{self.direction}]"
        if kind is ActionType.TAB_FOCUS:
            return f"tab_focus [{self.tab_index}]"
        if kind in (ActionType.PRESS, ActionType.GOTO, ActionType.STOP):
            return f"{kind.value} [{self.text}]"
        return kind.value


_CLICK_RE = re.compile(r"click ?\[(\d+)\]")
_HOVER_RE = re.compile(r"hover ?\[(\d+)\]")
_TYPE_RE = re.compile(r"type ?\[(\d+)\] ?\[(.+)\] ?\[(\d+)\]")
_PRESS_RE = re.compile(r"press ?\[(.+)\]")
_SCROLL_RE = re.compile(r"scroll ?\[?(up|down)\]?")
_GOTO_RE = re.compile(r"goto ?\[(.+)\]")
_TAB_FOCUS_RE = re.compile(r"tab_focus ?\[(\d+)\]")
_STOP_RE = re.compile(r"stop ?\[(.+)\]")

_USAGE = {
    "click": "click [id]",
    "hover": "hover [id]",
    "type": "type [id] [text] [0|1]",
    "press": "press [key_comb]",
    "scroll": "scroll [up] or scroll [down]",
    "goto": "goto [url]",
    "tab_focus": "tab_focus [index]",
}
_BRACKETS_RE = re.compile(r"\[([^\]]*)\]")


def _problem(name: str, text: str) -> str:
    """Say what is wrong with an action string WebArena's regex for ``name`` did not match."""
    groups = _BRACKETS_RE.findall(text)
    if name in ("click", "hover", "type"):
        if not groups:
            return "missing element id"
        if not groups[0].isdigit():
            return f"element id must be digits, got {groups[0]!r}"
        if name == "type":
            flagged = text.endswith(("[0]", "[1]"))
            if len(groups) < (3 if flagged else 2):
                return "missing the text to type"
            if groups[1] == "":
                return "the text to type is empty"
            return "bracket groups must be separated by at most one space"
        return f"{name} must be followed by '[' and the id (at most one space between)"
    if name == "tab_focus":
        if not groups:
            return "missing tab index"
        return f"tab index must be a non-negative integer, got {groups[0]!r}"
    if name == "scroll":
        got = groups[0] if groups else text[len(name) :].strip()
        return f"scroll direction must be 'up' or 'down', got {got!r}"
    if not groups or groups[0] == "":
        return f"missing the {'key combination' if name == 'press' else 'url'}"
    return f"{name} must be followed by '[' (at most one space between)"


def _map_keys(key_comb: str) -> str:
    return "+".join(SPECIAL_KEY_MAPPINGS.get(key.lower(), key) for key in key_comb.split("+"))


def _match(pattern: re.Pattern[str], name: str, text: str, original: str | None = None) -> re.Match[str]:
    found = pattern.search(text)
    if found is None:
        shown = text if original is None else original
        raise ActionParseError(
            f"invalid {name} action {shown!r}: {_problem(name, shown)} (expected {_USAGE[name]})"
        )
    return found


def parse_action(text: str) -> Action:
    """Parse one action string exactly as WebArena's ``create_id_based_action`` does."""
    if not isinstance(text, str):
        raise ActionParseError(f"an action must be a string, got {type(text).__name__}")
    s = text.strip()
    if not s:
        raise ActionParseError("empty action string")
    name = s.split("[")[0].strip() if "[" in s else s.split()[0].strip()
    if name == "click":
        return Action(ActionType.CLICK, element_id=_match(_CLICK_RE, name, s).group(1))
    if name == "hover":
        return Action(ActionType.HOVER, element_id=_match(_HOVER_RE, name, s).group(1))
    if name == "type":
        flagged = s if s.endswith(("[0]", "[1]")) else s + " [1]"
        m = _match(_TYPE_RE, name, flagged, original=s)
        return Action(ActionType.TYPE, element_id=m.group(1), text=m.group(2), press_enter=m.group(3) == "1")
    if name == "press":
        return Action(ActionType.PRESS, text=_match(_PRESS_RE, name, s).group(1))
    if name == "scroll":
        return Action(ActionType.SCROLL, direction=_match(_SCROLL_RE, name, s).group(1))
    if name == "goto":
        return Action(ActionType.GOTO, text=_match(_GOTO_RE, name, s).group(1))
    if name == "tab_focus":
        return Action(ActionType.TAB_FOCUS, tab_index=int(_match(_TAB_FOCUS_RE, name, s).group(1)))
    if name in {t.value for t in NO_ARGUMENT_ACTIONS}:
        return Action(ActionType(name))
    if name == "stop":
        m = _STOP_RE.search(s)
        return Action(ActionType.STOP, text=m.group(1) if m else "")
    known = ", ".join(t.value for t in ActionType)
    raise ActionParseError(f"unknown action {name!r} in {s!r}; known actions: {known}")


SUMMARY_PHRASE = "In summary, the next action I will perform is"

_FENCE_RE = re.compile(r"```(.*?)```", re.DOTALL)
_INLINE_RE = re.compile(r"`([^`\n]+)`")
_LANG_TAG_RE = re.compile(r"[A-Za-z][\w+-]*")


def _strip_language_tag(block: str) -> str:
    """Drop a fence's language tag (```text, ```python): a lone word line that is no action."""
    first, newline, rest = block.partition("\n")
    tag = first.strip()
    if newline and rest.strip() and _LANG_TAG_RE.fullmatch(tag) and tag not in ActionType._value2member_map_:
        return rest
    return block


def _after_phrase(tail: str) -> str | None:
    """The action text in what follows the summary phrase: a fence, an inline span, or the line."""
    stripped = tail.lstrip(" \t:")
    if stripped.startswith("```"):
        m = _FENCE_RE.match(stripped)
        # An unterminated fence is a reply cut at its closing ``` (a common stop sequence).
        return _strip_language_tag(m.group(1) if m else stripped[3:])
    m = _FENCE_RE.search(tail)
    if m:
        return _strip_language_tag(m.group(1))
    if stripped.startswith("`"):
        m = _INLINE_RE.match(stripped)
        if m:
            return m.group(1)
    line = stripped.split("\n", 1)[0].strip().rstrip(".")
    return line or None


def extract_action(reply: str) -> Action:
    """Pull the action out of a reply in the paper's format (``... is ```click [12]```"``).

    Order: the fenced block after the last "In summary, the next action I will perform is"
    (language tag and trailing text tolerated, an earlier inline code span ignored); without the
    phrase, the last fenced block of the reply. A found but malformed action raises
    :class:`ActionParseError` naming the problem; a reply with no action raises
    :class:`NoActionFoundError`.
    """
    if not isinstance(reply, str):
        raise ActionParseError(f"a reply must be a string, got {type(reply).__name__}")
    candidate: str | None = None
    at = reply.lower().rfind(SUMMARY_PHRASE.lower())
    if at >= 0:
        candidate = _after_phrase(reply[at + len(SUMMARY_PHRASE) :])
    if candidate is None:
        blocks = _FENCE_RE.findall(reply)
        if blocks:
            candidate = _strip_language_tag(blocks[-1])
    if candidate is None or not candidate.strip():
        raise NoActionFoundError(f"no action in the reply: expected '{SUMMARY_PHRASE} ```action [arg]```'")
    return parse_action(candidate)


def validate(action: Action, observation: Observation | str) -> bool:
    """Whether the action can run on this page: an element action needs its id on the page."""
    if not action.needs_element:
        return True
    if isinstance(observation, str):
        from common.observation import parse_observation

        observation = parse_observation(observation)
    return action.element_id in observation
