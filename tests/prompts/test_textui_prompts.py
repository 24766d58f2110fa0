"""The three UI-understanding prompts on real WebArena pages."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from common.actions import ActionParseError
from common.observation import compress_around
from common.prompts import (
    DENSE_CAPTION,
    ELEMENT_FUNCTIONALITY,
    caption_messages,
    element_functionality_messages,
    state_transition_messages,
)


@pytest.fixture(scope="module")
def transition(fixtures_dir: Path) -> dict:
    """The dashboard's '\\ue60b SALES' link clicked (a real Magento-admin transition)."""
    return json.loads((fixtures_dir / "webarena" / "transitions_shopping_admin.json").read_text())[1]


def test_caption_shows_the_page_and_url(transition) -> None:
    messages = caption_messages(transition["observation"], transition["url"])
    assert messages[0] == {"role": "system", "content": DENSE_CAPTION.system}
    user = messages[1]["content"]
    assert user.startswith(
        f"OBSERVATION: {transition['observation']}\nURL: {transition['url']}\n\nInstruction: "
    )
    assert "URL:" not in caption_messages(transition["observation"])[1]["content"].split("Instruction:")[0]


@pytest.mark.parametrize(
    "element", ["12", "[12]", "[12] link '\\ue60b SALES'", "\t\t[12] link '\\ue60b SALES'"]
)
def test_element_functionality_takes_an_id_or_a_line(element: str, transition) -> None:
    page = compress_around(transition["observation"], "12", 10).render()
    messages = element_functionality_messages(page, element, transition["url"])
    assert messages[0]["content"] == ELEMENT_FUNCTIONALITY.system
    user = messages[1]["content"]
    assert user.startswith(f"OBSERVATION: {page}\nURL: {transition['url']}\n\n")
    assert "Instruction: What job does the element [12] accomplish?" in user.split("\n")


@pytest.mark.parametrize("element", ["", "link 'SALES'", "[abc]"])
def test_element_functionality_needs_an_id(element: str) -> None:
    with pytest.raises(ValueError, match="no element id"):
        element_functionality_messages("[1] RootWebArea 'x'", element)


def test_transition_names_the_element_as_the_page_writes_it(transition) -> None:
    user = state_transition_messages(transition["observation"], "click [12]", None, transition["url"])[1][
        "content"
    ]
    assert (
        "Instruction: Predict how the UI evolves when this user interaction occurs: "
        "click [12], where [12] is 'type:link, text:\\ue60b SALES'"
    ) in user.split("\n")
    assert user.startswith(f"OBSERVATION: {transition['observation']}\nURL: {transition['url']}\n")


def test_training_prompt_hides_the_next_page_and_annotator_prompt_shows_it(transition) -> None:
    after = transition["next_state_acctree"]
    training = state_transition_messages(transition["observation"], "click [12]")[1]["content"]
    annotating = state_transition_messages(
        transition["observation"], "click [12]", after, transition["url"], "http://shop/admin/sales"
    )[1]["content"]
    assert "NEXT OBSERVATION" not in training
    assert after not in training
    section = f"NEXT OBSERVATION (the page after the interaction): {after}\nURL: http://shop/admin/sales"
    assert section in annotating
    # the next page comes after the instruction and before the answer-style line
    assert annotating.index("Instruction:") < annotating.index(section) < annotating.index("\n\nOutput: ")


@pytest.mark.parametrize(
    ("action", "interaction"),
    [
        ("scroll [down]", "scroll [down]"),
        ("goto [http://shop/admin]", "goto [http://shop/admin]"),
        ("click [99999]", "click [99999]"),  # not on the page: the action alone, no description
    ],
)
def test_transitions_without_an_element_on_the_page(action: str, interaction: str, transition) -> None:
    user = state_transition_messages(transition["observation"], action)[1]["content"]
    assert f"Instruction: Predict how the UI evolves when this user interaction occurs: {interaction}" in (
        user.split("\n")
    )
    assert "where [" not in user


def test_an_invalid_action_is_rejected(transition) -> None:
    with pytest.raises(ActionParseError):
        state_transition_messages(transition["observation"], "double_click [12]")
