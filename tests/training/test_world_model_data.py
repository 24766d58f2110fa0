"""World-model SFT data from the fixtures' real transitions: the service's chat and a reply its
parsers read back into exactly the real next page and URL."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from common.prompts import extract_predicted_page, extract_predicted_url, world_model_messages
from training.transitions import Transition, wma_transitions
from training.world_model import build_world_model, world_model_row


@pytest.fixture(scope="module")
def transitions(fixtures_dir: Path) -> list[Transition]:
    return wma_transitions(fixtures_dir / "webarena" / "transitions_shopping_admin.json")


def rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_next_urls_come_from_the_following_step_when_it_starts_on_the_next_page(
    transitions, fixtures_dir
) -> None:
    raw = json.loads((fixtures_dir / "webarena" / "transitions_shopping_admin.json").read_text())
    for t, item in zip(transitions, raw, strict=True):
        following = [
            s for s in raw if s["task_id"] == item["task_id"] and s["step_idx"] == item["step_idx"] + 1
        ]
        if following and following[0]["observation"] == item["next_state_acctree"]:
            assert t.url_after == following[0]["url"]
        else:
            assert t.url_after == ""
    assert sum(bool(t.url_after) for t in transitions) == 6  # task 1 steps 0-3, task 2 and 3 step 0


def test_each_row_is_the_services_chat_and_its_reply_reads_back_as_the_real_next_page(
    transitions, tmp_path
) -> None:
    report = build_world_model(transitions, tmp_path)
    written = rows(tmp_path / "world_model.jsonl")
    origin = {t.source: t for t in transitions}
    assert len(written) == report.counts["world_model"] >= 4
    for row in written:
        t = origin[row["source"]["origin"]]
        assert row["messages"][:2] == world_model_messages(
            t.observation_before, t.url_before, t.action, t.objective
        )
        reply = row["messages"][2]["content"]
        assert extract_predicted_page(reply) == t.observation_after
        assert extract_predicted_url(reply, base_url=t.url_before) == t.url_after
        assert reply.startswith(f"URL: {t.url_after}\nIn summary, the next web page observation is ```\n")
        assert reply.endswith("\n```\n[END]")
    assert report.dropped["the next URL is unknown"] == 4
    assert report.duplicates == 2  # the dashboard's SALES click appears in three tasks
    assert report.total + report.duplicates + sum(report.dropped.values()) == len(transitions)


def test_transitions_the_service_would_refuse_or_could_not_read_back_are_dropped_with_reasons(
    transitions,
) -> None:
    t = next(t for t in transitions if t.url_after)
    cases = {
        "stop actions are not predicted": replace(t, action="stop [done]"),
        "names an element the page does not show": replace(t, action="click [99999999]"),
        "next page has no elements": replace(t, observation_after="Tab 0 (current): blank"),
        "does not read back": replace(t, observation_after=t.observation_after + "\n\t[9] StaticText '```'"),
        "surrounding whitespace": replace(t, observation_after=t.observation_after + "\n"),
        "next URL does not read back": replace(t, url_after="not a url"),
    }
    for reason, case in cases.items():
        row = world_model_row(case)
        assert isinstance(row, str) and reason in row, (reason, row)
    assert isinstance(world_model_row(t), dict)


def test_rows_over_the_token_budget_are_dropped_never_cut(transitions, tmp_path, tiny_count) -> None:
    whole = build_world_model(transitions, tmp_path / "whole", count=tiny_count)
    lengths = sorted(whole.token_lengths["world_model"])
    budget = lengths[len(lengths) // 2]
    report = build_world_model(
        transitions, tmp_path / "fit", max_tokens=budget, count=tiny_count, tokenizer="tiny"
    )
    kept = rows(tmp_path / "fit" / "world_model.jsonl")
    assert len(kept) == sum(n <= budget for n in lengths) == report.total
    assert report.dropped[f"longer than {budget} tokens"] == whole.total - report.total > 0
    for row in kept:
        assert tiny_count(row["messages"]) <= budget
        assert extract_predicted_page(row["messages"][2]["content"]) == next(
            t.observation_after for t in transitions if t.source == row["source"]["origin"]
        )
