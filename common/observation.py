"""WebArena accessibility-tree pages: parse, render byte for byte, look up, compress, diff, truncate.

A page is what WebArena's ``TextObervationProcessor.process`` returns: a tab header line
(``Tab 0 (current): <title>``, several tabs joined by `` | ``), a blank line, then one line per
element, ``"\\t" * depth + f"[{id}] {role} {repr(name)}"`` followed by `` prop: value`` pairs.
Every world-model prediction and every training page passes through here, so parsing is lossless:
each element keeps its exact line, and lines outside the element grammar (a line cut short by a
token budget, wrapped text, a wrapper's stray line) are kept as raw text in place, so
``parse_observation(t).render() == t`` for any string ``t``.
"""

from __future__ import annotations

import ast
import difflib
import math
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

# One element line (reference/webarena-conventions.md 1.9). Names are Python repr() output:
# single quotes, or double quotes when the name holds a single quote; escapes stay as text.
LINE_RE = re.compile(
    r"""^(?P<indent>\t*)\[(?P<id>\d+)\] (?P<role>\S+) """
    r"""(?P<name>'(?:[^'\\]|\\.)*'|"(?:[^"\\]|\\.)*")(?P<props>(?: .*)?)$"""
)
# The first line of a page. "Tab {idx}" is WebArena's literal fallback when a title fails.
HEADER_RE = re.compile(r"^Tab (?:\d+|\{idx\})(?: \(current\))?(?:: |$| \| )")
_TAB_SPLIT_RE = re.compile(r" \| (?=Tab (?:\d+|\{idx\})(?: \(current\))?(?:: |$| \| ))")
_TAB_RE = re.compile(r"^Tab (?P<index>\d+|\{idx\})(?P<current> \(current\))?(?:: (?P<title>.*))?$", re.S)

# CDP AXPropertyName values (Chrome DevTools Protocol, Accessibility domain). Property values may
# hold spaces ("relevant: additions text") or be empty ("valuetext: "), so a value runs up to the
# next known property name.
PROPERTY_NAMES = (
    "busy", "disabled", "editable", "focusable", "focused", "hidden", "hiddenRoot", "invalid",
    "keyshortcuts", "settable", "roledescription", "live", "atomic", "relevant", "root",
    "autocomplete", "hasPopup", "level", "multiselectable", "orientation", "multiline", "readonly",
    "required", "valuemin", "valuemax", "valuetext", "checked", "expanded", "modal", "pressed",
    "selected", "activedescendant", "controls", "describedby", "details", "errormessage", "flowto",
    "labelledby", "owns", "url",
)  # fmt: skip
_PROP_RE = re.compile(r" (" + "|".join(PROPERTY_NAMES) + r"): ")

# Roles an agent acts on: what click/type/hover are meant for. Chromium's AX roles for form
# controls, links and menus, plus its internal names for the same controls (PopUpButton,
# ToggleButton, DisclosureTriangle). Everything else is static or a container: StaticText,
# heading, img, generic, group, list/listitem, table/row/cell/gridcell/columnheader, main,
# navigation, banner, menu/menubar/tablist (the containers; their items are interactive), ...
# Rows and gridcells of Magento's admin grids react to clicks through page script, but nothing in
# the tree says so, so they are not counted as interactive.
INTERACTIVE_ROLES = frozenset(
    {
        "button", "checkbox", "combobox", "link", "listbox", "menuitem", "menuitemcheckbox",
        "menuitemradio", "option", "radio", "scrollbar", "searchbox", "slider", "spinbutton",
        "switch", "tab", "textbox", "treeitem", "DisclosureTriangle", "PopUpButton", "ToggleButton",
    }
)  # fmt: skip


class ObservationError(ValueError):
    """Bad input to an observation operation (unknown element, negative budget, ...)."""


@dataclass(eq=False)
class Element:
    """One element line of the tree. ``name`` is the text between the repr() quotes, as written."""

    id: str
    role: str
    name: str
    properties: list[tuple[str, str]] = field(default_factory=list)
    depth: int = 0
    children: list[Element] = field(default_factory=list, repr=False)
    parent: Element | None = field(default=None, repr=False)
    line: str = ""
    quote: str = "'"

    def __post_init__(self) -> None:
        if not self.line:
            props = "".join(f" {k}: {v}" for k, v in self.properties)
            self.line = f"[{self.id}] {self.role} {self.quote}{self.name}{self.quote}{props}"

    @property
    def interactive(self) -> bool:
        return self.role in INTERACTIVE_ROLES

    @property
    def text(self) -> str:
        """The name as the page shows it: repr() escapes such as ``\\ue611`` and ``\\xa0`` decoded."""
        try:
            return ast.literal_eval(f"{self.quote}{self.name}{self.quote}")
        except (ValueError, SyntaxError):
            return self.name

    @property
    def description(self) -> str:
        """The line without its id, whitespace collapsed: WebArena's ``where [id] is ...`` text."""
        return " ".join(self.line.split()[1:])

    @property
    def key(self) -> tuple[int, str, str, tuple[tuple[str, str], ...]]:
        """Everything that identifies an element across pages except its id."""
        return (self.depth, self.role, self.name, tuple(self.properties))

    def prop(self, name: str) -> str | None:
        return next((v for k, v in self.properties if k == name), None)

    def ancestors(self) -> list[Element]:
        """Parent first, root last."""
        chain, node = [], self.parent
        while node is not None:
            chain.append(node)
            node = node.parent
        return chain

    def __repr__(self) -> str:
        indent = "\t" * self.depth
        return f"Element({indent + self.line!r})"


@dataclass(frozen=True)
class Tab:
    index: int | None  # None for WebArena's literal "Tab {idx}" fallback header
    title: str
    current: bool


def _parse_properties(text: str) -> list[tuple[str, str]] | None:
    """Split `` name: value name: value``; None when the text is not such a list."""
    if not text:
        return []
    marks = list(_PROP_RE.finditer(text))
    if not marks or marks[0].start() != 0:
        return None
    ends = [m.start() for m in marks[1:]] + [len(text)]
    return [(m.group(1), text[m.end() : end]) for m, end in zip(marks, ends, strict=True)]


def parse_line(line: str) -> Element | None:
    """One tree line as an unlinked Element, or None when it is not an element line."""
    m = LINE_RE.match(line)
    if m is None:
        return None
    props = _parse_properties(m["props"])
    if props is None:
        return None
    quoted = m["name"]
    indent = len(m["indent"])
    return Element(
        id=m["id"], role=m["role"], name=quoted[1:-1], properties=props, depth=indent,
        line=line[indent:], quote=quoted[0],
    )  # fmt: skip


class Observation:
    """A parsed page. ``lines`` holds the tree in order: Elements, and raw strings for lines
    outside the element grammar. ``tabs`` is the header text ("" when the page has none) and
    ``separator`` what stood between it and the tree (normally ``"\\n\\n"``). Building one links
    the given Elements' ``parent``/``children`` to this tree, so Elements are not shared."""

    def __init__(self, tabs: str, separator: str, lines: Sequence[Element | str]) -> None:
        self.tabs = tabs
        self.separator = separator
        self.lines: list[Element | str] = list(lines)
        self.elements: list[Element] = [x for x in self.lines if isinstance(x, Element)]
        self.roots: list[Element] = []
        self._by_id: dict[str, Element] = {}
        stack: list[Element] = []
        for el in self.elements:
            el.children = []
            while stack and stack[-1].depth >= el.depth:
                stack.pop()
            el.parent = stack[-1] if stack else None
            (el.parent.children if el.parent else self.roots).append(el)
            stack.append(el)
            self._by_id.setdefault(el.id, el)

    def render(self) -> str:
        tree = "\n".join(x if isinstance(x, str) else "\t" * x.depth + x.line for x in self.lines)
        return f"{self.tabs}{self.separator}{tree}"

    __str__ = render

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Observation) and self.render() == other.render()

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"Observation(tabs={self.tabs!r}, elements={len(self.elements)})"

    def get(self, element_id: str | int) -> Element | None:
        return self._by_id.get(str(element_id))

    def __contains__(self, element_id: object) -> bool:
        return isinstance(element_id, str | int) and str(element_id) in self._by_id

    def interactive_elements(self) -> list[Element]:
        return [el for el in self.elements if el.interactive]

    @property
    def tab_list(self) -> list[Tab]:
        """The header's tabs; a tab title that itself holds `` | Tab 1: `` would split wrongly."""
        if not self.tabs:
            return []
        out = []
        for part in _TAB_SPLIT_RE.split(self.tabs):
            m = _TAB_RE.match(part)
            if m is None:
                continue
            index = None if m["index"] == "{idx}" else int(m["index"])
            out.append(Tab(index=index, title=m["title"] or "", current=bool(m["current"])))
        return out

    @property
    def title(self) -> str | None:
        """The current tab's title, else the root's name."""
        current = next((t for t in self.tab_list if t.current), None)
        if current is not None:
            return current.title
        return self.roots[0].text if self.roots else None


def parse_observation(text: str) -> Observation:
    """Parse page text; never fails, and ``render()`` gives ``text`` back unchanged.

    A first line that looks like a tab header becomes ``tabs``; one blank line after it is the
    separator. Partial pages (no header, a tree starting below the root, a last line cut short)
    parse as partial trees: an element's parent is the nearest earlier element one level up.
    """
    if not isinstance(text, str):
        raise ObservationError(f"an observation must be a string, got {type(text).__name__}")
    tabs, separator, tree = "", "", text
    first, newline, rest = text.partition("\n")
    if HEADER_RE.match(first):
        tabs, separator, tree = first, newline, rest
        if rest.startswith("\n"):
            separator, tree = "\n\n", rest[1:]
    lines: list[Element | str] = []
    if tree or not tabs:
        for line in tree.split("\n"):
            el = parse_line(line)
            lines.append(line if el is None else el)
    if not tabs and lines == [""]:
        lines = []
    return Observation(tabs, separator, lines)


def _as_observation(obs: Observation | str) -> Observation:
    return obs if isinstance(obs, Observation) else parse_observation(obs)


# --- local compression --------------------------------------------------------------------------


def compress_around(obs: Observation | str, element_id: str | int, size: int) -> Observation:
    """Keep the target element, the ``size`` elements before and after it in page order, and the
    ancestors of every kept element; drop the rest (paper 3.1, element-functionality data).

    Page order puts a target's own subtree (a combobox's options, a menu's items) and its
    neighbouring siblings inside the window; the ancestors keep every kept line under its real
    parent at its real depth, so the result is a subset of the original lines that parses as the
    same tree. The tab header is kept; a raw (non-element) line goes with the element before it.
    """
    obs = _as_observation(obs)
    if isinstance(size, bool) or not isinstance(size, int) or size < 0:
        raise ObservationError(f"size must be an integer >= 0, got {size!r}")
    target = obs.get(element_id)
    if target is None:
        raise ObservationError(f"element [{element_id}] is not on the page")
    at = next(i for i, el in enumerate(obs.elements) if el is target)
    keep: set[int] = set()
    for el in obs.elements[max(0, at - size) : at + size + 1]:
        keep.add(id(el))
        keep.update(id(a) for a in el.ancestors())
    kept: list[str] = []
    owner_kept = True  # raw lines before the first element have no owner: keep them
    for x in obs.lines:
        if isinstance(x, Element):
            owner_kept = id(x) in keep
            if owner_kept:
                kept.append("\t" * x.depth + x.line)
        elif owner_kept:
            kept.append(x)
    return parse_observation(f"{obs.tabs}{obs.separator}" + "\n".join(kept))


# --- diff ---------------------------------------------------------------------------------------


@dataclass
class ObservationDiff:
    """``added`` (elements of the later page), ``removed`` (of the earlier page), ``changed``
    ((before, after) pairs: the same element with a new name, new properties or a new depth)
    and ``unchanged`` (matched pairs whose content and depth are identical; ids may differ)."""

    added: list[Element]
    removed: list[Element]
    changed: list[tuple[Element, Element]]
    unchanged: list[tuple[Element, Element]]
    tabs_changed: bool

    def __bool__(self) -> bool:
        return bool(self.added or self.removed or self.changed or self.tabs_changed)

    def to_text(self) -> str:
        """One line per change (``+``, ``-``, ``~ before -> after``), each group in page order."""
        out = [f"+ {e.description}" for e in self.added]
        out += [f"- {e.description}" for e in self.removed]
        for a, b in self.changed:
            moved = f" (depth {a.depth} -> {b.depth})" if a.depth != b.depth else ""
            out.append(f"~ {a.description} -> {b.description}{moved}")
        return "\n".join(out)


# Matching tiers, strictest first. Tier 0 (the whole key) finds unchanged elements; tier 1 an
# element that moved to another depth (a wrapper appeared or went), tier 2 one whose properties
# changed (focused, expanded, selected), tier 3 one whose name changed (a counter, a cell value).
# Role always has to agree and, beyond tier 1, depth too; ids never take part.
_TIERS: tuple[Callable[[Element], tuple], ...] = (
    lambda e: e.key,
    lambda e: e.key[1:],
    lambda e: (e.depth, e.role, e.name),
    lambda e: (e.depth, e.role, tuple(e.properties)),
)


def _align(a: list[Element], b: list[Element], tier: int, diff: ObservationDiff) -> None:
    if tier == len(_TIERS):
        diff.removed.extend(a)
        diff.added.extend(b)
        return
    key = _TIERS[tier]
    matcher = difflib.SequenceMatcher(None, [key(e) for e in a], [key(e) for e in b], autojunk=False)
    for op, i1, i2, j1, j2 in matcher.get_opcodes():
        if op == "equal":
            for x, y in zip(a[i1:i2], b[j1:j2], strict=True):
                (diff.unchanged if x.key == y.key else diff.changed).append((x, y))
        else:
            _align(a[i1:i2], b[j1:j2], tier + 1, diff)


def diff_observations(before: Observation | str, after: Observation | str) -> ObservationDiff:
    """What an action changed on the page, matching elements by content and position, not id.

    Ids are CDP node ids that are reassigned on navigation, so matching on them (as WMA's released
    TaO code does) calls every element of a re-rendered page "updated". Here the two pages are
    aligned as sequences of (depth, role, name, properties) keys with difflib's matcher; the
    unaligned stretches are aligned again on (role, name, properties), then (depth, role, name),
    then (depth, role, properties) to find elements that moved or changed in place; what is left
    is added or removed. An element whose name and properties both changed counts as removed and
    added.
    """
    before, after = _as_observation(before), _as_observation(after)
    diff = ObservationDiff([], [], [], [], tabs_changed=before.tabs != after.tabs)
    _align(before.elements, after.elements, 0, diff)
    order_a = {id(e): i for i, e in enumerate(before.elements)}
    order_b = {id(e): i for i, e in enumerate(after.elements)}
    diff.added.sort(key=lambda e: order_b[id(e)])
    diff.removed.sort(key=lambda e: order_a[id(e)])
    diff.changed.sort(key=lambda p: order_b[id(p[1])])
    diff.unchanged.sort(key=lambda p: order_b[id(p[1])])
    return diff


# --- truncation ---------------------------------------------------------------------------------

# Accessibility trees tokenize far denser than prose (ids, tabs, quotes, \ue6xx escape text):
# SmolLM2's tokenizer gives 2.16 to 2.79 characters per token (median 2.47) on the 94 fixture
# pages. 2 is below all of them, so the default estimate errs towards fewer lines, never past
# the budget, on pages like these.
CHARS_PER_TOKEN = 2


def estimate_tokens(text: str) -> int:
    """Default token count when no tokenizer is given: ceil(characters / CHARS_PER_TOKEN), a
    deliberate overestimate for WebArena pages. Pass a real tokenizer's ``len(encode(text))``
    as ``count_tokens`` when the exact budget matters."""
    return math.ceil(len(text) / CHARS_PER_TOKEN)


def truncate(
    text: str,
    max_chars: int | None = None,
    max_tokens: int | None = None,
    count_tokens: Callable[[str], int] | None = None,
) -> str:
    """The longest prefix of whole lines of ``text`` within both budgets (never half a line).

    Unlike WebArena's ``decode(encode(obs)[:max_obs_length])``, which leaves a cut-off last line
    the world model then learns to imitate, the result always ends at a line boundary; it is
    ``text`` itself when that fits, and "" when not even the first line fits. ``count_tokens``
    must grow with the text (any tokenizer's length does); it defaults to :func:`estimate_tokens`.
    """
    for label, value in (("max_chars", max_chars), ("max_tokens", max_tokens)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
            raise ObservationError(f"{label} must be an integer >= 0, got {value!r}")
    count = count_tokens or estimate_tokens

    def fits(prefix: str) -> bool:
        if max_chars is not None and len(prefix) > max_chars:
            return False
        return max_tokens is None or count(prefix) <= max_tokens

    if fits(text):
        return text
    lines = text.split("\n")
    ends = list(_line_ends(lines))  # ends[k] = length of the first k+1 lines joined
    lo, hi = 0, len(lines) - 1  # the answer keeps lo..hi lines; keeping all lines did not fit
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if fits(text[: ends[mid - 1]]):
            lo = mid
        else:
            hi = mid - 1
    return text[: ends[lo - 1]] if lo else ""


def _line_ends(lines: Iterable[str]) -> Iterable[int]:
    total = -1
    for line in lines:
        total += len(line) + 1
        yield total
