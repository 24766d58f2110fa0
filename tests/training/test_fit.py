"""common.prompts.fit on real WebArena pages: what is cut, in which order, and what never is."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from transformers import AutoTokenizer

from common.actions import parse_action
from common.prompts import POLICY, policy_messages, policy_reply, world_model_messages
from common.prompts.fit import (
    FitError,
    chat_token_counter,
    fit_policy_chat,
    fit_policy_record,
    fit_whole,
    parse_policy_chat,
)
from common.prompts.policy import shown_steps
from common.schemas import HistoryStep
from tests.helpers.models import tiny_qwen2_checkpoint


@pytest.fixture(scope="module")
def count():
    return chat_token_counter(AutoTokenizer.from_pretrained(tiny_qwen2_checkpoint()))


@pytest.fixture(scope="module")
def record(fixtures_dir: Path) -> dict:
    """Task 1 of the Magento-admin transitions: four earlier steps, then the REPORTS click."""
    steps = [
        t
        for t in json.loads((fixtures_dir / "webarena" / "transitions_shopping_admin.json").read_text())
        if t["task_id"] == 1
    ]
    history = [
        HistoryStep(
            observation=t["observation"],
            url=t["url"],
            reasoning=f"Step {t['step_idx']}: I follow the menu.",
            action=str(parse_action(t["current_action"])),
        )
        for t in steps[:-1]
    ]
    last = steps[-1]
    return {
        "objective": last["objective"],
        "observation": last["observation"],
        "url": last["url"],
        "history": history,
        "reply": policy_reply(
            "The REPORTS menu lists the bestsellers.", str(parse_action(last["current_action"]))
        ),
    }


def chat(record: dict) -> list[dict]:
    prompt = policy_messages(record["objective"], record["observation"], record["url"], record["history"])
    return [*prompt, {"role": "assistant", "content": record["reply"]}]


def fit(record: dict, max_tokens: int, count):
    return fit_policy_record(
        record["objective"],
        record["observation"],
        record["url"],
        record["history"],
        record["reply"],
        max_tokens=max_tokens,
        count=count,
    )


def shown_pages(messages: list[dict]) -> tuple[list[str], str]:
    _, page, _, steps = parse_policy_chat(messages)
    return [s.observation for s in steps], page


def test_a_record_that_fits_is_the_policy_prompt_unchanged(record, count) -> None:
    whole = chat(record)
    assert fit(record, count(whole), count) == whole
    assert fit_policy_chat(whole, max_tokens=count(whole), count=count) == whole


def test_a_policy_chat_reads_back_into_its_parts(record) -> None:
    objective, page, url, steps = parse_policy_chat(chat(record))
    assert (objective, page, url) == (record["objective"], record["observation"], record["url"])
    assert steps == shown_steps(record["history"])


def test_earlier_pages_are_cut_first_oldest_first_and_the_current_page_stays_whole(record, count) -> None:
    whole = chat(record)
    history_pages, _ = shown_pages(whole)
    budget = count(whole) - 50  # a little less than the whole record: a few lines of step 1 go
    fitted = fit(record, budget, count)
    assert fitted is not None and count(fitted) <= budget
    pages, page = shown_pages(fitted)
    assert page == record["observation"]
    assert pages[1:] == history_pages[1:]
    assert history_pages[0].startswith(pages[0]) and pages[0] != history_pages[0]
    assert pages[0] == "" or history_pages[0].startswith(pages[0] + "\n")  # whole lines only
    assert fitted[0] == whole[0] and fitted[2] == whole[2]  # the action space and the answer: whole


def test_when_earlier_pages_are_gone_the_current_page_loses_its_far_end(record, count) -> None:
    whole = chat(record)
    empty_history = [HistoryStep(**{**h.model_dump(), "observation": ""}) for h in record["history"]]
    no_pages = count(chat({**record, "history": empty_history}))
    budget = no_pages - 200
    fitted = fit(record, budget, count)
    assert fitted is not None and count(fitted) <= budget
    pages, page = shown_pages(fitted)
    assert pages == ["", "", "", ""]
    assert record["observation"].startswith(page + "\n")
    assert page.count("\n") >= 10  # as much of the page as fits is kept, not a token less than needed
    bigger = fit(record, budget + 40, count)
    assert len(shown_pages(bigger)[1]) > len(page)
    assert fitted[0] == whole[0] and fitted[2] == whole[2]


def test_the_acted_on_element_is_never_cut_and_a_record_that_cannot_fit_is_none(record, count) -> None:
    action = parse_action(record["reply"].rsplit("```", 2)[1])
    empty_history = [HistoryStep(**{**h.model_dump(), "observation": ""}) for h in record["history"]]
    lines = record["observation"].split("\n")
    through = next(
        i for i, line in enumerate(lines) if line.lstrip("\t").startswith(f"[{action.element_id}] ")
    )
    needed = count(chat({**record, "history": empty_history, "observation": "\n".join(lines[: through + 1])}))
    fitted = fit(record, needed, count)
    assert fitted is not None and shown_pages(fitted)[1] == "\n".join(lines[: through + 1])
    assert fit(record, count(chat(record)) // 20, count) is None


def test_then_the_lines_above_the_element_go_farthest_first_but_its_ancestors(record, count) -> None:
    """The paper's local compression (3.4): the element, its ancestors and the page's title line stay."""
    action = parse_action(record["reply"].rsplit("```", 2)[1])
    empty_history = [HistoryStep(**{**h.model_dump(), "observation": ""}) for h in record["history"]]
    lines = record["observation"].split("\n")
    through = next(
        i for i, line in enumerate(lines) if line.lstrip("\t").startswith(f"[{action.element_id}] ")
    )
    above = lines[: through + 1]

    def depth(line: str) -> int:
        return len(line) - len(line.lstrip("\t"))

    ancestors, level = [], depth(above[-1])
    for n in range(through - 1, 0, -1):
        if above[n].strip() and depth(above[n]) < level:
            ancestors.append(n)
            level = depth(above[n])
    minimal = [above[0], *(above[n] for n in sorted(ancestors)), above[-1]]
    at_least = count(chat({**record, "history": empty_history, "observation": "\n".join(minimal)}))
    needed = count(chat({**record, "history": empty_history, "observation": "\n".join(above)}))
    assert at_least < needed - 20
    fitted = fit(record, needed - 20, count)
    assert fitted is not None and count(fitted) <= needed - 20
    page = shown_pages(fitted)[1].split("\n")
    assert set(minimal) <= set(page) and page[-1] == above[-1] and len(page) < len(above)
    removable = [n for n in range(1, through) if n not in ancestors]
    dropped = [n for n, line in enumerate(above) if line not in page]
    assert dropped and dropped == removable[: len(dropped)]  # from the top down, never an ancestor
    assert fit(record, at_least, count) is not None
    assert fit(record, at_least - 1, count) is None
    assert fitted[0] == chat(record)[0] and fitted[2] == chat(record)[2]


def test_records_not_built_by_the_policy_builder_are_refused(record) -> None:
    wm = [
        *world_model_messages("[1] RootWebArea 'x'", "http://a/", "click [1]"),
        {"role": "assistant", "content": "x"},
    ]
    with pytest.raises(FitError, match="not a policy record"):
        parse_policy_chat(wm)
    edited = chat(record)
    edited[1] = {"role": "user", "content": edited[1]["content"].replace("TRAJECTORY:", "HISTORY:")}
    with pytest.raises(FitError, match="instruction template"):
        parse_policy_chat(edited)
    assert POLICY.system == edited[0]["content"]


def test_whole_records_fit_as_they_are_or_not_at_all(count) -> None:
    messages = [
        *world_model_messages("[1] RootWebArea 'x'", "http://a/", "click [1]"),
        {"role": "assistant", "content": "In summary ..."},
    ]
    assert fit_whole(messages, max_tokens=count(messages), count=count) == messages
    assert fit_whole(messages, max_tokens=count(messages) - 1, count=count) is None
