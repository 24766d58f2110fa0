"""world_model_messages and the reading of a predicted page and URL from real-looking replies."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from common.observation import parse_observation
from common.prompts import (
    WORLD_MODEL,
    PageParseError,
    ReplyParseError,
    extract_predicted_page,
    extract_predicted_url,
    world_model_messages,
)

NEXT_URL = "http://ec2-3-23-128-184.us-east-2.compute.amazonaws.com:7780/admin/sales/order/"


@pytest.fixture(scope="module")
def transition(fixtures_dir: Path) -> dict:
    """A real Magento-admin transition: the Orders link clicked on the dashboard."""
    return json.loads((fixtures_dir / "webarena" / "transitions_shopping_admin.json").read_text())[9]


@pytest.fixture(scope="module")
def next_page(transition: dict) -> str:
    return transition["next_state_acctree"].rstrip()


def test_messages_carry_page_url_and_action(transition) -> None:
    messages = world_model_messages(transition["observation"], transition["url"], "click [466]")
    assert messages[0] == {"role": "system", "content": WORLD_MODEL.system}
    user = messages[1]["content"]
    assert user.startswith(
        f"Current web page observation:\n{transition['observation']}\nURL: {transition['url']}\n"
    )
    assert user.endswith("Executed action:\nclick [466]\n\nPredict the next web page observation:")
    assert "OBJECTIVE" not in user


def test_objective_comes_first_when_given(transition) -> None:
    user = world_model_messages(
        "[1] RootWebArea 'x'", "", "scroll [down]", objective=transition["objective"]
    )[1]["content"]
    assert user.startswith(f"OBJECTIVE:\n{transition['objective']}\n\nCurrent web page observation:\n")
    assert "URL:" not in user


def paper_reply(page: str, url_line: str = f"URL: {NEXT_URL}\n") -> str:
    return (
        "Let's think step-by-step. The action clicks the 'Orders' link under SALES, so the browser opens "
        "the order grid. The menu stays; the dashboard widgets are replaced by the grid.\n"
        f"{url_line}"
        f"In summary, the next web page observation is ```\n{page}\n``` [END]"
    )


def test_page_comes_back_byte_for_byte(next_page) -> None:
    page = extract_predicted_page(paper_reply(next_page))
    assert page == next_page
    assert parse_observation(page).render() == next_page


def test_url_line_before_the_phrase(next_page) -> None:
    assert extract_predicted_url(paper_reply(next_page)) == NEXT_URL


@pytest.mark.parametrize(
    "wrapped",
    [
        "In summary, the next web page observation is ```text\n{page}\n```",  # language tag
        "In summary, the next web page observation is:\n\n```\n{page}\n```\n\nI hope this helps.",
        "in summary the next webpage observation is ``` {page}```",  # one-line, loose phrase
        "In summary, the next web page observation is ```\n{page}\n[END]```",  # [END] inside the fence
        "In summary, the next web page observation is ```\n{page}\n[END]",  # stopped at [END], no fence
    ],
)
def test_tolerated_layouts(wrapped: str, next_page: str) -> None:
    assert extract_predicted_page(wrapped.format(page=next_page)) == next_page


def test_the_block_after_the_last_phrase_wins_over_earlier_code_spans(next_page) -> None:
    reply = (
        "Let's think step-by-step. The action ```click [466]``` opens the orders. I must start with "
        '"In summary, the next web page observation is" as required.\n'
        f"In summary, the next web page observation is ```\n{next_page}\n```"
    )
    assert extract_predicted_page(reply) == next_page


def test_without_the_phrase_the_last_page_like_block_is_taken(next_page) -> None:
    reply = f"The click ```click [466]``` leads to the grid:\n```\n{next_page}\n```"
    assert extract_predicted_page(reply) == next_page


def test_without_the_phrase_a_one_line_page_block_is_taken() -> None:
    reply = "The next page is the project list: ```Tab 0 (current): Projects```"
    assert extract_predicted_page(reply) == "Tab 0 (current): Projects"


def test_the_released_codes_a11y_wrapper_is_read(next_page) -> None:
    assert extract_predicted_page(f"<a11y>{next_page}</a11y>") == next_page


def test_a_url_line_copied_into_the_fence_is_moved_out_of_the_page(next_page) -> None:
    reply = f"In summary, the next web page observation is ```\n{next_page}\nURL: {NEXT_URL}\n```"
    assert extract_predicted_page(reply) == next_page
    assert extract_predicted_url(reply) == NEXT_URL


@pytest.mark.parametrize(
    ("reply", "reason"),
    [
        ("Let's think step-by-step. The orders grid opens.", "no page"),
        (
            "In summary, the next web page observation is ```\nTab 0 (current): Orders\n\n[1] RootWeb",
            "cut off",
        ),
        ("In summary, the next web page observation is ```\n\n``` [END]", "empty"),
        ("Here is some code: ```print(1)```", "no page"),
        ("", "no page"),
    ],
)
def test_replies_without_a_page_raise_with_the_reason(reply: str, reason: str) -> None:
    with pytest.raises(PageParseError, match=reason) as caught:
        extract_predicted_page(reply)
    assert isinstance(caught.value, ReplyParseError)
    assert isinstance(caught.value, ValueError)


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        (f"URL: {NEXT_URL}", NEXT_URL),
        (f"**URL:** `{NEXT_URL}`", NEXT_URL),
        (f"Next URL: <{NEXT_URL}>.", NEXT_URL),
        (f"- url: [{NEXT_URL}]", NEXT_URL),
        ("URL: <next url>", None),
        ("URL: unknown", None),
        ("URL: N/A", None),
        ("", None),
    ],
)
def test_url_variants(line: str, expected: str | None, next_page: str) -> None:
    reply = paper_reply(next_page, url_line=f"{line}\n" if line else "")
    assert extract_predicted_url(reply) == expected


def test_the_last_url_before_the_page_wins(transition, next_page) -> None:
    reply = paper_reply(
        next_page, url_line=f"The current URL: {transition['url']} changes.\nURL: {NEXT_URL}\n"
    )
    assert extract_predicted_url(reply) == NEXT_URL


def test_a_quoted_current_url_in_prose_is_not_taken_for_the_next(transition, next_page) -> None:
    reply = paper_reply(next_page, url_line=f"We are on {transition['url']} now.\n")
    assert extract_predicted_url(reply) is None


def test_a_url_inside_the_page_is_not_the_pages_url(next_page) -> None:
    # admin grid rows carry URLs as their names; they are page content
    page = next_page + "\n\t\t[9001] row 'http://ec2-3-23-128-184.us-east-2.compute.amazonaws.com:7780/x/'"
    reply = f"In summary, the next web page observation is ```\n{page}\n```"
    assert extract_predicted_url(reply) is None
    assert extract_predicted_page(reply) == page


def test_a_path_is_resolved_against_the_current_url(transition, next_page) -> None:
    reply = paper_reply(next_page, url_line="URL: /admin/sales/order/\n")
    assert extract_predicted_url(reply) is None
    assert extract_predicted_url(reply, base_url=transition["url"]) == NEXT_URL


def test_an_unclosed_fence_is_complete_when_the_backend_says_the_reply_finished(next_page) -> None:
    # e.g. generated with stop=["[END]"]: the reply ends where the model wrote [END]
    reply = f"URL: {NEXT_URL}\nIn summary, the next web page observation is ```\n{next_page}\n"
    assert extract_predicted_page(reply, finished=True) == next_page
    with pytest.raises(PageParseError, match="cut off"):
        extract_predicted_page(reply)
