"""CDP accessibility nodes -> WebArena's observation text, as a pure function of the node list.

This is a line-by-line port of WebArena's ``TextObervationProcessor`` (``browser_env/processors.py``
at commit f62e0b9): ``parse_accessibility_tree`` (the DFS that prints one line per kept node),
``clean_accesibility_tree`` (the StaticText de-duplication) and the tab header of ``process``.
It takes the plain ``nodes`` list that ``Accessibility.getFullAXTree`` returns, so it is tested on
hand-made node lists without a browser, and the live environment only fetches and passes the list.

WebArena pins Chromium 112. Chromium 156 (Debian's) reports two things that 112 did not, and that
never occur in WebArena's saved observations; :func:`adapt_chromium_nodes` removes them before the
port runs, so our pages read like WebArena's:

* ``InlineTextBox`` children under every ``StaticText`` (synthetic negative ids such as
  ``-1000000006`` and no DOM node; their text repeats the parent's);
* a ``url`` property on links and on the root (``url: http://...``);
* the role ``image`` where 112 said ``img`` (renamed with ARIA 1.3; ``img`` is also one of the
  roles dropped when nameless, so the rename would change which lines are printed);
* ``sectionheader`` / ``sectionfooter`` for a ``<header>`` / ``<footer>`` inside an article or a
  section, which 112 printed as ``HeaderAsNonLandmark`` / ``FooterAsNonLandmark``;
* ``group`` for a ``<details>`` element, which 112 printed as ``Details``. Only the internal role
  (``chromeRole``, Chromium's ``ax::mojom::Role::kDetails``) tells it from a ``<fieldset>`` or a
  ``role="group"``, which stay ``group``.

``filter_viewport`` is WebArena's ``current_viewport_only`` (off by default there, as here): nodes
less than 60% inside the viewport, or with no box, are dropped and their children take their place.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

CDPNode = Mapping[str, Any]

# browser_env/constants.py
IGNORED_ACTREE_PROPERTIES = (
    "focusable",
    "editable",
    "readonly",
    "level",
    "settable",
    "multiline",
    "invalid",
)
# parse_accessibility_tree.dfs: roles whose node is not printed when its name is blank and it has no
# (kept) properties; its children are printed one level up, where the node would have been.
DROPPED_WHEN_NAMELESS = (
    "generic",
    "img",
    "list",
    "strong",
    "paragraph",
    "banner",
    "navigation",
    "Section",
    "LabelText",
    "Legend",
    "listitem",
)
# Added by Chromium after WebArena's pinned 112; see the module docstring.
NEWER_CHROMIUM_ROLES = ("InlineTextBox",)
NEWER_CHROMIUM_PROPERTIES = ("url",)
RENAMED_ROLES = {
    "image": "img",
    "sectionheader": "HeaderAsNonLandmark",
    "sectionfooter": "FooterAsNonLandmark",
}
# Chromium 156 says "group" for <details>; its internal role number (ax::mojom::Role::kDetails)
# tells it apart. Internal numbers change between Chromium versions: the browser conformance test
# (tests/browser/test_webarena_conformance.py) fails if this one ever stops meaning <details>.
CHROME_ROLE_DETAILS = 34
DETAILS_ROLE = "Details"
# processors.py: a node less inside the viewport than this is dropped (current_viewport_only)
IN_VIEWPORT_RATIO_THRESHOLD = 0.6

_STATIC_TEXT_RE = re.compile(r"\[\d+\] StaticText (.+)", re.DOTALL)


@dataclass(frozen=True)
class NodeInfo:
    """What an action needs to find a printed node on the page (WebArena's ``obs_nodes_info``)."""

    backend_id: int
    text: str  # the node's line without indentation, e.g. "[12] link 'Home'"


def dedupe_nodes(nodes: Iterable[CDPNode]) -> list[CDPNode]:
    """Keep the first node of each ``nodeId`` (CDP repeats a few; WebArena keeps the first)."""
    seen: set[str] = set()
    kept: list[CDPNode] = []
    for node in nodes:
        if node["nodeId"] not in seen:
            seen.add(node["nodeId"])
            kept.append(node)
    return kept


def _new_role(node: CDPNode, role: str | None) -> str | None:
    """The role Chromium 112 gave this node, when it differs from the one 156 reports."""
    if role in RENAMED_ROLES:
        return RENAMED_ROLES[role]
    if role == "group" and node.get("chromeRole", {}).get("value") == CHROME_ROLE_DETAILS:
        return DETAILS_ROLE
    return None


def adapt_chromium_nodes(nodes: Iterable[CDPNode]) -> list[CDPNode]:
    """Make Chromium 156's nodes read as 112's (see the module docstring for each mapping).

    A dropped ``InlineTextBox`` also leaves its parent's ``childIds``, as if 112 had never
    reported it (WebArena's viewport filter looks every child id up and fails on a missing one).
    """
    nodes = list(nodes)
    dropped = {n["nodeId"] for n in nodes if n.get("role", {}).get("value") in NEWER_CHROMIUM_ROLES}
    adapted: list[CDPNode] = []
    for node in nodes:
        if node["nodeId"] in dropped:
            continue
        role = node.get("role", {}).get("value")
        children = node.get("childIds")
        if children and any(c in dropped for c in children):
            node = {**node, "childIds": [c for c in children if c not in dropped]}
        renamed = _new_role(node, role)
        if renamed is not None:
            node = {**node, "role": {**node["role"], "value": renamed}}
        props = node.get("properties")
        if props and any(p.get("name") in NEWER_CHROMIUM_PROPERTIES for p in props):
            node = {
                **node,
                "properties": [p for p in props if p.get("name") not in NEWER_CHROMIUM_PROPERTIES],
            }
        adapted.append(node)
    return adapted


def viewport_ratio(x: float, y: float, width: float, height: float, win_w: float, win_h: float) -> float:
    """WebArena's ``get_element_in_viewport_ratio``, operator precedence and all.

    The original divides the overlap area by the width and then *multiplies* by the height
    (``overlap_w * overlap_h / width * height``), so the "ratio" of a tall element is far above 1;
    kept as it is, since it decides which nodes WebArena's pages show.
    """
    overlap_w = max(0.0, min(x + width, win_w) - max(x, 0.0))
    overlap_h = max(0.0, min(y + height, win_h) - max(y, 0.0))
    return overlap_w * overlap_h / width * height


def filter_viewport(
    nodes: Sequence[CDPNode],
    bounds: Mapping[str, Sequence[float] | None],
    window: tuple[float, float],
) -> list[CDPNode]:
    """WebArena's ``current_viewport_only``: drop what is not on screen, splice its children up.

    ``bounds`` maps a node id to its ``[x, y, width, height]`` (``getBoundingClientRect``, the
    root ``[0, 0, 10, 10]``) or None (no DOM node, or the call failed); ``window`` is
    ``(screen.width, screen.height)``. A node is dropped when it has no box, an empty one, or a
    ratio under 0.6; its children replace it, in place, in its parent's child list. The input is
    not modified. Unlike the original, a node whose parent is not in the list is dropped without
    raising (the original fails with a KeyError).
    """
    copies = [{**n, "childIds": list(n.get("childIds", []))} for n in nodes]
    by_id = {n["nodeId"]: n for n in copies}
    removed: set[str] = set()

    def remove(node: dict[str, Any]) -> None:
        node_id, parent = node["nodeId"], by_id.get(node.get("parentId", ""))
        if parent is not None and node_id in parent["childIds"]:
            at = parent["childIds"].index(node_id)
            parent["childIds"][at : at + 1] = node["childIds"]
            for child_id in node["childIds"]:
                if child_id in by_id:
                    by_id[child_id]["parentId"] = parent["nodeId"]
        removed.add(node_id)

    for node in copies:
        box = bounds.get(node["nodeId"])
        if not box:
            remove(node)
            continue
        x, y, width, height = (float(v) for v in box)
        if width == 0 or height == 0:
            remove(node)
            continue
        if viewport_ratio(x, y, width, height, *window) < IN_VIEWPORT_RATIO_THRESHOLD:
            remove(node)
    return [n for n in copies if n["nodeId"] not in removed]


def parse_accessibility_tree(nodes: Sequence[CDPNode]) -> tuple[str, dict[str, NodeInfo]]:
    """WebArena's DFS from the first node: the tree text and the printed nodes' info by id.

    Faithful to the original in its quirks too: any exception while reading a node (no ``role``,
    no ``name``, no ``backendDOMNodeId``) marks it invalid, so its children stay at its depth, but a
    line already appended stays printed (a named node without a DOM node is printed, its children
    are not indented under it). Children missing from the list are skipped.
    """
    if not nodes:
        return "", {}
    index = {node["nodeId"]: i for i, node in enumerate(nodes)}
    infos: dict[str, NodeInfo] = {}

    def dfs(idx: int, obs_node_id: str, depth: int) -> str:
        tree_str = ""
        node = nodes[idx]
        indent = "\t" * depth
        valid_node = True
        try:
            role = node["role"]["value"]
            name = node["name"]["value"]
            node_str = f"[{obs_node_id}] {role} {name!r}"
            properties = []
            for prop in node.get("properties", []):
                try:
                    if prop["name"] in IGNORED_ACTREE_PROPERTIES:
                        continue
                    properties.append(f"{prop['name']}: {prop['value']['value']}")
                except KeyError:
                    pass
            if properties:
                node_str += " " + " ".join(properties)
            if not node_str.strip():
                valid_node = False
            if not name.strip():
                if not properties:
                    if role in DROPPED_WHEN_NAMELESS:
                        valid_node = False
                elif role in ["listitem"]:
                    valid_node = False
            if valid_node:
                tree_str += f"{indent}{node_str}"
                infos[obs_node_id] = NodeInfo(backend_id=node["backendDOMNodeId"], text=node_str)
        except Exception:
            valid_node = False

        for child_node_id in node.get("childIds", []):
            if child_node_id not in index:
                continue
            child_depth = depth + 1 if valid_node else depth
            child_str = dfs(index[child_node_id], child_node_id, child_depth)
            if child_str.strip():
                if tree_str.strip():
                    tree_str += "\n"
                tree_str += child_str
        return tree_str

    return dfs(0, nodes[0]["nodeId"], 0), infos


def clean_accessibility_tree(tree_str: str) -> str:
    """Drop a StaticText line whose text occurs in one of the three previously kept lines.

    As in WebArena, any line containing "statictext" (any case) that does not match the
    ``[id] StaticText 'text'`` pattern is dropped too, and so is an empty StaticText.
    """
    clean_lines: list[str] = []
    for line in tree_str.split("\n"):
        if "statictext" in line.lower():
            prev_lines = clean_lines[-3:]
            match = _STATIC_TEXT_RE.search(line)
            if match:
                static_text = match.group(1)[1:-1]  # strip the repr quotes
                if static_text and all(static_text not in prev for prev in prev_lines):
                    clean_lines.append(line)
        else:
            clean_lines.append(line)
    return "\n".join(clean_lines)


def tab_header(titles: Sequence[str] | None, current: int, n_tabs: int | None = None) -> str:
    """``Tab 0 (current): Title | Tab 1: Other``; ``titles=None`` is WebArena's exception path.

    When reading a title fails, WebArena prints the literal text ``Tab {idx}`` once per tab (its
    fallback string is not an f-string); ``n_tabs`` is then the number of open tabs.
    """
    if titles is None:
        return " | ".join(["Tab {idx}" for _ in range(n_tabs or 0)])
    return " | ".join(
        f"Tab {i} (current): {title}" if i == current else f"Tab {i}: {title}"
        for i, title in enumerate(titles)
    )


def render_observation(
    nodes: Iterable[CDPNode],
    titles: Sequence[str] | None,
    current: int,
    n_tabs: int | None = None,
    viewport: Callable[[list[CDPNode]], list[CDPNode]] | None = None,
) -> tuple[str, dict[str, NodeInfo]]:
    """The whole observation text (header, blank line, cleaned tree) and the printed nodes' info.

    ``viewport`` (the environment's ``current_viewport_only`` filter) runs on the adapted,
    de-duplicated nodes: the tree WebArena would have fetched from Chromium 112 and filtered.
    """
    kept = dedupe_nodes(adapt_chromium_nodes(nodes))
    if viewport is not None:
        kept = viewport(kept)
    tree, infos = parse_accessibility_tree(kept)
    return f"{tab_header(titles, current, n_tabs)}\n\n{clean_accessibility_tree(tree)}", infos
