"""Real WebArena pages for the domain-core tests, loaded once and counted.

Each loader fails (never skips) when a fixture file is missing or holds a different number of
pages than the fixtures README documents, so a test that walks "all pages" cannot pass on none.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

from common.observation import HEADER_RE

INITIAL_STATES = 74
REDDIT_VARIANTS = 5
TRANSITIONS = 10
# observations/*.txt: file -> how many pages its prompt wrapper holds.
WRAPPED_FILES = {
    "agent-eval-refine__reflexion_example0.txt": 1,
    "agent-eval-refine__reflexion_example1.txt": 2,
    "webagents-step__create_project__example0.txt": 1,
    "webagents-step__find_customer_review__example0.txt": 1,
    "webagents-step__search_issues__example0.txt": 1,
    "webagents-step__search_issues__example1.txt": 1,
}
# The wrappers' own lines that end a page (SteP and Agent-Eval-Refine prompt formats).
_WRAPPER_LINE = re.compile(r"^(URL:|ACTION \d+:|PREVIOUS ACTIONS:|OBSERVATION \d+:|STATUS:)")


@dataclass(frozen=True)
class Page:
    label: str
    text: str


def _read_jsonl(path: Path, expected: int) -> list[dict]:
    if not path.is_file():
        pytest.fail(f"fixture file missing: {path}")
    rows = [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
    if len(rows) != expected:
        pytest.fail(f"{path.name}: expected {expected} records, found {len(rows)}")
    return rows


@pytest.fixture(scope="session")
def webarena_dir(fixtures_dir: Path) -> Path:
    return fixtures_dir / "webarena"


@pytest.fixture(scope="session")
def transitions(webarena_dir: Path) -> list[dict]:
    path = webarena_dir / "transitions_shopping_admin.json"
    if not path.is_file():
        pytest.fail(f"fixture file missing: {path}")
    rows = json.loads(path.read_text(encoding="utf-8"))
    if len(rows) != TRANSITIONS:
        pytest.fail(f"{path.name}: expected {TRANSITIONS} transitions, found {len(rows)}")
    return rows


@pytest.fixture(scope="session")
def whole_pages(webarena_dir: Path, transitions: list[dict]) -> list[Page]:
    """All 99 whole pages: 74 initial states, 5 Reddit variants, 2 x 10 transition pages."""
    pages = [
        Page(f"initial_states[{i}]", row["state"])
        for i, row in enumerate(_read_jsonl(webarena_dir / "initial_states.jsonl", INITIAL_STATES))
    ]
    pages += [
        Page(f"reddit_variants[{i}]", row["state"])
        for i, row in enumerate(_read_jsonl(webarena_dir / "reddit_homepage_variants.jsonl", REDDIT_VARIANTS))
    ]
    for i, row in enumerate(transitions):
        pages.append(Page(f"transitions[{i}].observation", row["observation"]))
        pages.append(Page(f"transitions[{i}].next_state_acctree", row["next_state_acctree"]))
    assert len(pages) == INITIAL_STATES + REDDIT_VARIANTS + 2 * TRANSITIONS
    return pages


def extract_wrapped_pages(wrapper: str) -> list[str]:
    """The page texts inside a prompt wrapper: from each tab header line up to the wrapper's next
    own line, without the blank lines the wrapper put after the tree."""
    lines = wrapper.split("\n")
    pages, i = [], 0
    while i < len(lines):
        if not HEADER_RE.match(lines[i]):
            i += 1
            continue
        j = i + 1
        while j < len(lines) and not _WRAPPER_LINE.match(lines[j]):
            j += 1
        page = lines[i:j]
        while page and not page[-1].strip():
            page.pop()
        pages.append("\n".join(page))
        i = j
    return pages


@pytest.fixture(scope="session")
def wrapped_pages(webarena_dir: Path) -> dict[str, list[str]]:
    out = {}
    for name, expected in WRAPPED_FILES.items():
        path = webarena_dir / "observations" / name
        if not path.is_file():
            pytest.fail(f"fixture file missing: {path}")
        pages = extract_wrapped_pages(path.read_text(encoding="utf-8"))
        if len(pages) != expected:
            pytest.fail(f"{name}: expected {expected} pages in the wrapper, found {len(pages)}")
        out[name] = pages
    return out
