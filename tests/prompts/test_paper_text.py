"""The templates say what the paper's appendix says, line by line, in the paper's order."""

from __future__ import annotations

import pytest

from common.prompts import (
    POLICY,
    REWARD,
    WORLD_MODEL,
    caption_messages,
    element_functionality_messages,
    policy_messages,
    state_transition_messages,
)
from common.schemas import HistoryStep

from .conftest import flat

# Typesetting slips in the paper's world-model box that the template corrects (see templates.py):
# a fence closed with four backticks, and a Python string delimiter pasted after rule 4.
WORLD_MODEL_SLIPS = {'```Tab 0 (current): Projects ````".': '```Tab 0 (current): Projects```".', '""",': ""}


def paper_lines(lines: list[str], fixes: dict[str, str] | None = None) -> list[str]:
    out = []
    for line in lines:
        for wrong, right in (fixes or {}).items():
            line = line.replace(wrong, right)
        out.append(flat(line.strip()))
    return out


def assert_in_order(expected: list[str], actual: list[str]) -> None:
    """Every expected line is a whole line of ``actual``, in the same order."""
    at = -1
    for line in expected:
        assert line in actual[at + 1 :], f"missing or out of order: {line!r}"
        at = actual.index(line, at + 1)


@pytest.mark.parametrize(
    ("template", "boxes", "fixes", "additions"),
    [
        (POLICY, ["policy_system"], None, 0),
        (REWARD, ["reward_system_1", "reward_system_2"], None, 0),
        (WORLD_MODEL, ["world_model_system"], WORLD_MODEL_SLIPS, 1),
    ],
    ids=["policy", "reward", "world_model"],
)
def test_system_text_is_the_papers(template, boxes, fixes, additions, paper_boxes) -> None:
    expected = paper_lines([line for box in boxes for line in paper_boxes[box]], fixes)
    actual = flat(template.system).split("\n")
    assert_in_order(expected, actual)
    extra = [line for line in actual if line not in expected]
    assert len(extra) == additions, f"undocumented additions: {extra}"


def test_the_world_models_one_addition_asks_for_the_url(paper_boxes) -> None:
    expected = paper_lines(paper_boxes["world_model_system"], WORLD_MODEL_SLIPS)
    (extra,) = [line for line in flat(WORLD_MODEL.system).split("\n") if line not in expected]
    assert '"URL: <next url>"' in extra
    assert "In summary, the next web page observation is" in extra


def test_policy_instruction_has_the_papers_layout(paper_boxes) -> None:
    step = HistoryStep(
        observation="<insert historical observation here>",
        reasoning="<insert historical thought here>",
        action="<insert historical action here>",
    )
    user = policy_messages(
        objective="<insert user objective here>",
        observation="<insert current observation here>",
        url="",
        history=[step],
    )[1]["content"]
    assert flat(user).replace("<step-1>", "<step-i>").replace("</step-1>", "</step-i>").split("\n") == (
        paper_lines(paper_boxes["policy_instruction"])
    )


def _box_line(paper_boxes, box: str, label: str) -> str:
    return next(line for line in paper_boxes[box] if line.startswith(label))


@pytest.mark.parametrize("box", ["dense_caption", "element_functionality", "state_transition"])
def test_textui_tasks_use_the_papers_system_line(box, paper_boxes) -> None:
    page = "[1] RootWebArea 'Projects'\n\t[7716] link 'Submit'\n\t[3230] link 'Topics'"
    messages = {
        "dense_caption": caption_messages(page),
        "element_functionality": element_functionality_messages(page, "3230"),
        "state_transition": state_transition_messages(page, "click [7716]"),
    }[box]
    assert messages[0] == {"role": "system", "content": paper_boxes[box][0]}
    assert messages[1]["content"].startswith(f"OBSERVATION: {page}")


def test_dense_caption_instruction_is_the_papers(paper_boxes) -> None:
    user = caption_messages("[1] RootWebArea 'Pages'")[1]["content"]
    assert _box_line(paper_boxes, "dense_caption", "Instruction:") in user.split("\n")


def test_element_functionality_instruction_is_the_papers(paper_boxes) -> None:
    page = "[1] RootWebArea 'Projects'\n\t[3230] link 'Topics'"
    user = element_functionality_messages(page, "[3230] link 'Topics'")[1]["content"]
    assert _box_line(paper_boxes, "element_functionality", "Instruction:") in user.split("\n")


def test_state_transition_instruction_is_the_papers(paper_boxes) -> None:
    page = "Tab 0 (current): Postmill\n\n[1] RootWebArea 'Postmill'\n\t[7716] link 'Submit'"
    user = state_transition_messages(page, "click [7716]")[1]["content"]
    assert _box_line(paper_boxes, "state_transition", "Instruction:") in user.split("\n")


@pytest.mark.parametrize(
    ("box", "phrase"),
    [
        ("dense_caption", "Let's think step-by-step."),
        ("element_functionality", "The functionality of this element is to"),
        ("state_transition", "In summary, the webpage now displays"),
    ],
)
def test_output_line_asks_for_the_answer_style_the_paper_shows(box, phrase, paper_boxes) -> None:
    # the phrase is in the paper's example answer...
    assert any(phrase in line for line in paper_boxes[box] if not line.startswith("Instruction"))
    page = "[1] RootWebArea 'Projects'\n\t[7716] link 'Submit'\n\t[3230] link 'Topics'"
    messages = {
        "dense_caption": caption_messages(page),
        "element_functionality": element_functionality_messages(page, "3230"),
        "state_transition": state_transition_messages(page, "click [7716]"),
    }[box]
    # ...and the prompt's last line asks for it
    last = messages[1]["content"].split("\n")[-1]
    assert last.startswith("Output: ")
    assert phrase in last
