"""Truncation to a character or token budget that never cuts a line in half."""

from __future__ import annotations

import re

import pytest

from common.observation import (
    CHARS_PER_TOKEN,
    ObservationError,
    estimate_tokens,
    parse_observation,
    truncate,
)

from .conftest import Page


def _words(text: str) -> int:
    """A stand-in tokenizer: one token per word or punctuation mark (grows with the text)."""
    return len(re.findall(r"\w+|[^\w\s]", text))


def _assert_whole_line_prefix(text: str, cut: str) -> None:
    assert text.startswith(cut)
    assert cut == text or cut == "" or text[len(cut)] == "\n"


def test_character_budget_keeps_the_most_whole_lines(whole_pages: list[Page]) -> None:
    for page in whole_pages[::5]:
        for budget in (0, 40, 500, 1920, 4000):
            cut = truncate(page.text, max_chars=budget)
            _assert_whole_line_prefix(page.text, cut)
            assert len(cut) <= budget
            if cut != page.text:  # one more line would not have fitted
                next_end = page.text.find("\n", len(cut) + 1)
                assert len(page.text[: next_end if next_end >= 0 else None]) > budget


def test_token_budget_with_a_tokenizer(whole_pages: list[Page]) -> None:
    for page in whole_pages[::5]:
        for budget in (1, 100, 1920):
            cut = truncate(page.text, max_tokens=budget, count_tokens=_words)
            _assert_whole_line_prefix(page.text, cut)
            assert _words(cut) <= budget
            if cut != page.text:
                lines = page.text.split("\n")
                kept = 0 if cut == "" else cut.count("\n") + 1
                assert _words("\n".join(lines[: kept + 1])) > budget


def test_truncated_page_is_whole_elements_only(whole_pages: list[Page]) -> None:
    """Unlike WebArena's decode(encode(obs)[:n]), the cut page has no broken last line."""
    page = next(p for p in whole_pages if p.label == "transitions[0].observation")
    cut = parse_observation(truncate(page.text, max_chars=3000))
    assert len(cut.elements) > 10 and all(not isinstance(x, str) for x in cut.lines)
    assert cut.tabs == parse_observation(page.text).tabs
    naive_last_line = page.text[:3000].split("\n")[-1]
    assert naive_last_line not in page.text.split("\n")  # a plain character cut breaks a line


def test_default_token_estimate() -> None:
    assert CHARS_PER_TOKEN == 2
    assert [estimate_tokens(s) for s in ("", "a", "ab", "abc")] == [0, 1, 1, 2]
    text = "\n".join(f"\t[{i}] link 'item number {i}'" for i in range(200))
    for budget in (3, 50, 333, 10_000):
        assert truncate(text, max_tokens=budget) == truncate(text, max_chars=budget * CHARS_PER_TOKEN)


def test_both_budgets_apply() -> None:
    text = "\n".join(["aaaa bbbb cccc"] * 50)  # 14 chars and 3 words a line
    assert truncate(text, max_chars=100, max_tokens=9, count_tokens=_words) == "\n".join(
        ["aaaa bbbb cccc"] * 3
    )
    assert truncate(text, max_chars=43, max_tokens=900, count_tokens=_words) == "\n".join(
        ["aaaa bbbb cccc"] * 2
    )


def test_fitting_text_is_returned_unchanged() -> None:
    text = "Tab 0 (current): x\n\n[1] RootWebArea 'x'\n"
    assert truncate(text) == text
    assert truncate(text, max_chars=len(text)) == text
    assert truncate(text, max_chars=len(text) - 1) == "Tab 0 (current): x\n\n[1] RootWebArea 'x'"
    assert truncate("one very long first line", max_chars=5) == ""


def test_tokenizer_is_called_a_logarithmic_number_of_times() -> None:
    calls = []
    text = "\n".join(f"line {i}" for i in range(4096))

    def counting(s: str) -> int:
        calls.append(len(s))
        return _words(s)

    cut = truncate(text, max_tokens=1000, count_tokens=counting)
    assert _words(cut) <= 1000 < _words(cut + "\nline x")
    assert len(calls) <= 14  # one full check plus a binary search over 4096 lines


@pytest.mark.parametrize(
    ("kwargs", "problem"),
    [
        ({"max_chars": -1}, "max_chars must be an integer >= 0"),
        ({"max_tokens": -5}, "max_tokens must be an integer >= 0"),
        ({"max_chars": 2.5}, "max_chars must be an integer >= 0"),
        ({"max_tokens": True}, "max_tokens must be an integer >= 0"),
    ],
)
def test_bad_budgets_are_refused(kwargs: dict, problem: str) -> None:
    with pytest.raises(ObservationError, match=problem):
        truncate("a\nb", **kwargs)
