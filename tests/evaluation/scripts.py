"""Scripted policy replies for the evaluation tests (the scripted backend's reply functions).

Each has the signature ``fn(messages, *, n, seed, temperature) -> list[str]`` and goes through the
real policy role, so the prompt, the parsing and the action validation are the production ones.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from common.prompts.template import Message

SCROLL = (
    "Let's think step-by-step. The page is long. "
    "In summary, the next action I will perform is ```scroll [down]```"
)
MARKER_DIR = "WEBSYNTH_TEST_EVAL_MARKERS"


def babble(messages: list[Message], *, n: int, seed: int | None, temperature: float) -> list[str]:
    """Never an action: every step is a parse failure."""
    return ["I am not sure what this page is about."] * n


def scroll_forever(messages: list[Message], *, n: int, seed: int | None, temperature: float) -> list[str]:
    """The same valid action every step: WebArena's repeated-action rule must stop it."""
    return [SCROLL] * n


def go_back(messages: list[Message], *, n: int, seed: int | None, temperature: float) -> list[str]:
    """Leave the page the episode started on."""
    return ["Let's think step-by-step. In summary, the next action I will perform is ```go_back```"] * n


def slow_scroll(messages: list[Message], *, n: int, seed: int | None, temperature: float) -> list[str]:
    """``scroll_forever``, announcing each call in a marker file and taking a second over it, so a
    test can kill the worker while an episode is being played."""
    folder = os.environ.get(MARKER_DIR)
    if folder:
        Path(folder, f"{os.getpid()}-{time.monotonic_ns()}").write_text("called")
    time.sleep(1.0)
    return [SCROLL] * n


def example_site_walker(
    messages: list[Message], *, n: int, seed: int | None, temperature: float
) -> list[str]:
    """The example-site oracle's walk, read off the prompt's current page, in the paper's reply form."""
    from common.observation import parse_observation
    from evaluation.oracles.example_site import _walk
    from example_site import load_site

    prompt = messages[-1]["content"]
    page = prompt[prompt.rindex("\nOBSERVATION:\n") + len("\nOBSERVATION:\n") : prompt.rindex("\nURL: ")]
    action, why = _walk(parse_observation(page), load_site().task.answer)
    return [
        f"Let's think step-by-step. To {why}. In summary, the next action I will perform is ```{action}```"
    ] * n
