"""Hypothesis strategies that push schema-generated bodies past the services' first semantic check.

A body generated from the OpenAPI schema alone has random text where a page is expected, so every
request stops at "observation is not an accessibility tree" (422) and the code behind it (prompt
building, history compression, reply parsing, URL handling) is never reached. ``realistic`` keeps
the schema's body and, for some of its page and action fields, swaps in a real accessibility tree
and an action naming one of its elements, so the fuzzer reaches that code too.
"""

from __future__ import annotations

from typing import Any

from hypothesis import strategies as st

PAGE_KEYS = frozenset({"observation", "parent_observation", "failed_observation"})
ACTION_KEYS = frozenset({"action", "failed_action"})
ROLES = ("link", "button", "textbox", "combobox", "StaticText", "heading", "RootWebArea", "checkbox")

# Text that has tripped parsers elsewhere: quotes, escapes, brackets, fences, tabs, NULs, astral chars.
_PIECES = [*"ab '\"\\[]`\t\n:/#?=&.", "\x00", "é", "\U0001f600", "[END]", "```", "Tab 0", "[12] link 'x'"]
awkward_text = st.lists(st.sampled_from(_PIECES), max_size=12).map("".join)


# Integers at the edges of the 32- and 64-bit ranges databases and backends store seeds and offsets in.
BOUNDARY_INTS = (2**31 - 1, 2**31, 2**63 - 1, 2**63, 2**64, -(2**63) - 1, -1, 0)


def edgy(value: Any) -> st.SearchStrategy[Any]:
    """``value``, or a value of its type at an edge: awkward text, an integer past 64 bits."""
    if isinstance(value, str):
        return st.just(value) | awkward_text
    if isinstance(value, int) and not isinstance(value, bool):
        return st.just(value) | st.sampled_from(BOUNDARY_INTS)
    return st.just(value)


def edgy_params(params: dict[str, Any] | None) -> st.SearchStrategy[Any]:
    """Query or path parameters with some values swapped for ``edgy`` ones."""
    if not params:
        return st.just(params)
    return st.fixed_dictionaries({key: edgy(value) for key, value in params.items()})


@st.composite
def pages(draw: st.DrawFn) -> tuple[str, list[int]]:
    """A WebArena page (optional tab header, indented element lines, stray lines) and its ids."""
    ids = draw(st.lists(st.integers(0, 10**12), min_size=1, max_size=6, unique=True))
    lines = []
    if draw(st.booleans()):
        lines += [f"Tab 0 (current): {draw(awkward_text)}", ""]
    depth = 0
    for element_id in ids:
        depth = draw(st.integers(0, depth + 1))
        role = draw(st.sampled_from(ROLES))
        props = draw(st.sampled_from(["", " focused: True", " url: http://x/a b", " required: "]))
        lines.append("\t" * depth + f"[{element_id}] {role} {draw(awkward_text)!r}{props}")
        if draw(st.integers(0, 4)) == 0:
            lines.append(draw(awkward_text))
    return "\n".join(lines), ids


def actions(ids: list[int]) -> st.SearchStrategy[str]:
    """Action strings over the page's ids: well-formed ones of every kind, and near misses."""
    element = st.sampled_from(ids) | st.integers(0, 10**13)
    return st.one_of(
        st.builds("click [{}]".format, element),
        st.builds("hover [{}]".format, element),
        st.builds("type [{}] [{}] [{}]".format, element, awkward_text, st.sampled_from(["0", "1", "x"])),
        st.builds("press [{}]".format, awkward_text),
        st.builds("scroll [{}]".format, st.sampled_from(["up", "down", "left", ""])),
        st.builds("goto [{}]".format, awkward_text),
        st.sampled_from(
            ["go_back", "go_forward", "new_tab", "close_tab", "stop [done]", "stop", "tab_focus [x]"]
        ),
        st.builds("{}{}".format, st.sampled_from(["click [", "type [", "stop ["]), awkward_text),
    )


@st.composite
def _step(draw: st.DrawFn, step: Any) -> Any:
    if not isinstance(step, dict):
        return step
    page, ids = draw(pages())
    return {**step, "observation": page, "action": draw(actions(ids))}


@st.composite
def _realistic(draw: st.DrawFn, body: dict[str, Any]) -> dict[str, Any]:
    out = {key: draw(edgy(value)) for key, value in body.items()}
    page, ids = draw(pages())
    for key in PAGE_KEYS & out.keys():
        if isinstance(out[key], str):
            out[key] = page
    for key in ACTION_KEYS & out.keys():
        if isinstance(out[key], str):
            out[key] = draw(actions(ids))
    if "objective" in out and "observation" in out:  # a search job: it needs its start URL too
        out["start_url"] = draw(st.sampled_from(["http://shop.test/", "http://127.0.0.1:7770/admin"]))
    for key in ("history", "trajectory"):
        if isinstance(out.get(key), list):
            out[key] = [draw(_step(s)) for s in out[key]]
    if isinstance(out.get("items"), list):  # a batch: each item made realistic on its own
        out["items"] = [draw(_realistic(i)) if isinstance(i, dict) else i for i in out["items"]]
    return out


def realistic(body: Any, model: str | None = None) -> st.SearchStrategy[Any]:
    """``body`` as generated, or with real pages and actions in its page and action fields.

    ``model``: the served model name, put into a chat-completions body so it gets past the 404.
    """
    if not isinstance(body, dict):
        return st.just(body)
    if model is not None and "model" in body:
        body = {**body, "model": model}
    return st.just(body) | _realistic(body)
