"""Local compression around one element (paper 3.1, element-functionality preprocessing)."""

from __future__ import annotations

import pytest

from common.observation import Observation, ObservationError, compress_around, parse_observation

from .conftest import Page


def _page(whole_pages: list[Page], label: str) -> Observation:
    return parse_observation(next(p for p in whole_pages if p.label == label).text)


def test_window_around_a_submenu_link(whole_pages: list[Page]) -> None:
    obs = _page(whole_pages, "transitions[1].next_state_acctree")
    small = compress_around(obs, "437", 2)
    # two elements either side of 'Shipments', and the chain of containers above them
    assert [e.id for e in small.elements] == ["1", "6", "71", "95", "282", "435", "436", "437", "438", "439"]
    assert small.tabs == obs.tabs and small.separator == "\n\n"
    assert small.get("437").parent.id == "282" and small.get("282").depth == 4
    assert len(obs.elements) == 174


def _check_compressed(obs: Observation, target_id: str, size: int) -> Observation:
    small = compress_around(obs, target_id, size)
    original_lines = obs.render().split("\n")
    kept_lines = small.render().split("\n")
    # a subsequence of the original lines, in order
    it = iter(original_lines)
    assert all(line in it for line in kept_lines)
    # the result is an Observation in its own right
    assert parse_observation(small.render()).render() == small.render()
    order = [e.id for e in obs.elements]
    at = order.index(target_id)
    window = set(order[max(0, at - size) : at + size + 1])
    needed = set(window)
    for el_id in window:
        needed.update(a.id for a in obs.get(el_id).ancestors())
    assert {e.id for e in small.elements} == needed
    for el in small.elements:  # every kept element sits under its real parent at its real depth
        original = obs.get(el.id)
        assert el.line == original.line and el.depth == original.depth
        assert (el.parent.id if el.parent else None) == (original.parent.id if original.parent else None)
    return small


@pytest.mark.parametrize("size", [0, 1, 3, 10])
def test_compression_keeps_target_neighbours_and_ancestors_on_real_pages(
    whole_pages: list[Page], size: int
) -> None:
    for page in whole_pages[::9]:
        obs = parse_observation(page.text)
        for target in obs.interactive_elements()[::7]:
            small = _check_compressed(obs, target.id, size)
            if size == 0:
                assert [e.id for e in small.elements] == [a.id for a in reversed(target.ancestors())] + [
                    target.id
                ]


def test_compression_shrinks_the_page(whole_pages: list[Page]) -> None:
    obs = _page(whole_pages, "initial_states[0]")
    target = obs.interactive_elements()[len(obs.interactive_elements()) // 2]
    sizes = [len(compress_around(obs, target.id, n).elements) for n in (0, 2, 5, 20, 10_000)]
    assert sizes == sorted(sizes) and sizes[0] < sizes[1] < sizes[2] < sizes[3]
    assert compress_around(obs, target.id, 10_000) == obs


def test_compression_on_a_partial_tree(wrapped_pages: dict[str, list[str]]) -> None:
    (text,) = wrapped_pages["webagents-step__find_customer_review__example0.txt"]
    obs = parse_observation(text)
    small = _check_compressed(obs, "2792", 1)
    assert [e.id for e in small.elements] == ["1992", "2759", "2785", "2792", "2760"]
    # the cut-off last line stays with the element before it
    last = compress_around(obs, "2794", 0)
    assert last.lines[-1] == "\t\t\t\t[2795] gridcell " and last.elements[-1].id == "2794"


def test_compression_accepts_page_text() -> None:
    text = "[1] RootWebArea 'x'\n\t[2] link 'a'\n\t[3] link 'b'\n\t[4] link 'c'"
    assert compress_around(text, 3, 0).render() == "[1] RootWebArea 'x'\n\t[3] link 'b'"


def test_compression_refuses_bad_input() -> None:
    obs = parse_observation("[1] RootWebArea 'x'\n\t[2] link 'a'")
    with pytest.raises(ObservationError, match=r"element \[99\] is not on the page"):
        compress_around(obs, "99", 3)
    for bad in (-1, 1.5, True):
        with pytest.raises(ObservationError, match="size must be an integer >= 0"):
            compress_around(obs, "2", bad)  # type: ignore[arg-type]
