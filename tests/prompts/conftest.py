"""The paper's appendix boxes as plain text, read from the LaTeX source at test time.

The prompt tests compare the templates with these, so the expected sentences come from the paper
itself, not from the code under test. The conversion is deliberately naive and generic (strip
markup, one line per LaTeX line); it knows nothing about how the templates are laid out.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

# Order of the tcolorbox environments in the appendix.
BOX_NAMES = [
    "dense_caption",
    "element_functionality",
    "state_transition",
    "policy_system",
    "world_model_system",
    "reward_system_1",
    "reward_system_2",
    "policy_instruction",
]


def latex_to_lines(body: str) -> list[str]:
    """Markup removed; one entry per non-empty line, item markers dropped, whitespace collapsed."""
    text = re.sub(r"\\(?:begin|end)\{(?:itemize|enumerate)\}(?:\[[^\]]*\])?", "\n", body)
    text = re.sub(r"\\item(?:\[[^\]]*\])?", "\n", text)
    text = re.sub(
        r"\$\\mathrm\{\\mathbf\{\\\{(.*?)\\\}\}\}\$", lambda m: "{" + m[1].replace("\\ ", " ") + "}", text
    )
    text = text.replace("$\\cdots$", "").replace("$i$", "i")
    for _ in range(2):
        text = re.sub(r"\\(?:textbf|text)\{([^{}]*)\}", r"\1", text)
    text = text.replace("\\\\", "\n").replace("\\#", "#").replace("\\_", "_").replace("\\$", "$")
    lines = [" ".join(line.split()) for line in text.split("\n")]
    return [line for line in lines if line]


@pytest.fixture(scope="session")
def paper_boxes(fixtures_dir: Path) -> dict[str, list[str]]:
    tex = fixtures_dir.parent / "seed" / "websynthesis-paper.tex"
    if not tex.is_file():
        pytest.fail(f"the paper's LaTeX source is missing at {tex}")
    appendix = tex.read_text().split("\\appendix", 1)[1]
    bodies = re.findall(r"\\begin\{tcolorbox\}\[[^\]]*\](.*?)\\end\{tcolorbox\}", appendix, flags=re.DOTALL)
    assert len(bodies) == len(BOX_NAMES), "the appendix layout changed: update BOX_NAMES"
    return {name: latex_to_lines(body) for name, body in zip(BOX_NAMES, bodies, strict=True)}


def flat(text: str) -> str:
    """Whitespace collapsed and list markers dropped, for containment checks across layouts."""
    lines = (re.sub(r"^(?:- |\d+\. )", "", " ".join(line.split())) for line in text.split("\n"))
    return "\n".join(line for line in lines if line)
