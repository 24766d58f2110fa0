"""TextUI datasets from the fixtures' real Magento-admin transitions, with a scripted teacher."""

from __future__ import annotations

import asyncio
import json
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from common.llm import BackendSettings, LLMError, ScriptedBackend, build_backend
from common.observation import compress_around
from common.prompts import (
    DENSE_CAPTION,
    caption_messages,
    element_functionality_messages,
    state_transition_messages,
)
from tests.training import scripted_teacher
from training.teacher import Teacher, TeacherConfigError
from training.textui import KINDS, build_textui, textui_items
from training.transitions import Transition, canonical_key, wma_transitions

PNG = b"\x89PNG\r\n\x1a\n-screenshot-"


@pytest.fixture(scope="module")
def transitions(fixtures_dir: Path) -> list[Transition]:
    return wma_transitions(fixtures_dir / "webarena" / "transitions_shopping_admin.json")


def scripted_teacher_backend():
    return build_backend(
        BackendSettings(
            backend="scripted", model="textui", script="tests.training.scripted_teacher:textui_teacher"
        )
    )


def build(transitions, out: Path, teacher: Teacher | None = None, **kwargs):
    teacher = teacher or Teacher(scripted_teacher_backend())
    return asyncio.run(build_textui(transitions, teacher, out, **kwargs))


def rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def by_origin(transitions: list[Transition]) -> dict[str, Transition]:
    return {t.source: t for t in transitions}


def test_every_row_is_the_serving_builders_chat_plus_a_checked_answer(transitions, tmp_path) -> None:
    report = build(transitions, tmp_path)
    source = by_origin(transitions)
    seen_pages = {canonical_key(p) for t in transitions for p in (t.observation_before, t.observation_after)}
    captions = rows(tmp_path / "dense_caption.jsonl")
    assert len(captions) == len(seen_pages) == report.counts["dense_caption"]  # one per distinct page
    for row in captions:
        t = source[row["source"]["origin"]]
        page, url = (
            (t.observation_before, t.url_before)
            if row["source"]["page"] == "before"
            else (t.observation_after, t.url_after)
        )
        assert row["messages"][:2] == caption_messages(page, url, row["phrasing"])
        assert row["messages"][2]["content"].startswith("Let's think step-by-step.")
        assert row["prompt_version"] == DENSE_CAPTION.version and row["teacher"] == "scripted/textui"
        assert row["image"] is False
    for row in rows(tmp_path / "element_functionality.jsonl"):
        t = source[row["source"]["origin"]]
        page = compress_around(t.observation_before, row["source"]["element"], 10).render()
        assert row["messages"][:2] == element_functionality_messages(
            page, row["source"]["element"], t.url_before, row["phrasing"]
        )
    transitions_rows = rows(tmp_path / "state_transition.jsonl")
    assert len(transitions_rows) == len({t.key for t in transitions}) == report.counts["state_transition"]
    for row in transitions_rows:
        t = source[row["source"]["origin"]]
        prompt = state_transition_messages(
            t.observation_before, t.action, url_before=t.url_before, phrasing=row["phrasing"]
        )
        assert row["messages"][:2] == prompt  # the training prompt: no next page in it
        assert "NEXT OBSERVATION" not in row["messages"][1]["content"]
        assert "In summary, the webpage now displays" in row["messages"][2]["content"]


def test_the_teacher_is_asked_the_annotator_form_with_the_next_page_and_its_diff(
    transitions, tmp_path
) -> None:
    scripted_teacher.calls.clear()
    build(transitions[:2], tmp_path, kinds=["state_transition"])
    asked = [c["user"] for c in scripted_teacher.calls]
    assert len(asked) == 2
    for user, t in zip(asked, transitions[:2], strict=True):
        assert f"NEXT OBSERVATION (the page after the interaction): {t.observation_after}" in user
        assert "CHANGES (elements added +, removed -, changed ~):\n" in user


def test_bad_answers_are_counted_by_reason_and_never_written(transitions, tmp_path) -> None:
    report = build(transitions, tmp_path)
    reason = 'it does not say "The functionality of this element is ..."'
    dropped = rows(tmp_path / "dropped.jsonl")
    assert report.dropped[reason] == len([d for d in dropped if d["reason"] == reason]) >= 1
    assert all(d["kind"] == "element_functionality" and d["detail"] for d in dropped)
    written = rows(tmp_path / "element_functionality.jsonl")
    assert all("functionality of this element is" in r["messages"][2]["content"] for r in written)
    items = [i for i in textui_items(transitions) if i.kind == "element_functionality"]
    assert len(written) + report.dropped[reason] == len(items)


def test_the_card_counts_equal_the_files(transitions, tmp_path) -> None:
    report = build(transitions, tmp_path)
    front = yaml.safe_load((tmp_path / "README.md").read_text().split("---\n")[1])
    counts = {c["config_name"]: c["splits"][0]["num_examples"] for c in front["dataset_info"]}
    assert counts == {k: len(rows(tmp_path / f"{k}.jsonl")) for k in KINDS} == report.counts
    info = json.loads((tmp_path / "dataset_info.json").read_text())
    assert {v["file_name"] for v in info.values()} == {f"{k}.jsonl" for k in KINDS}
    body = (tmp_path / "README.md").read_text()
    assert "Teacher: `scripted/textui`" in body and DENSE_CAPTION.version in body


def test_instructions_come_in_several_phrasings(transitions, tmp_path) -> None:
    build(transitions, tmp_path)
    used = {r["phrasing"] for k in KINDS for r in rows(tmp_path / f"{k}.jsonl")}
    assert len(used) > 1
    build(transitions, tmp_path / "plain", enhance=False)
    assert {r["phrasing"] for k in KINDS for r in rows(tmp_path / "plain" / f"{k}.jsonl")} == {0}


def test_a_teacher_that_takes_images_sees_the_screenshots_and_the_row_says_so(transitions, tmp_path) -> None:
    shot = [replace(t, screenshot_before=PNG, screenshot_after=PNG) for t in transitions[:3]]
    scripted_teacher.calls.clear()
    build(
        shot + transitions[3:4],
        tmp_path,
        Teacher(scripted_teacher_backend(), images=True),
        kinds=["state_transition"],
    )
    assert [c["images"] for c in scripted_teacher.calls] == [2, 2, 2, 0]
    assert [r["image"] for r in rows(tmp_path / "state_transition.jsonl")] == [True, True, True, False]
    scripted_teacher.calls.clear()
    build(shot, tmp_path / "text", kinds=["state_transition"])  # a text-only teacher: no images sent
    assert {c["images"] for c in scripted_teacher.calls} == {0}


def test_images_from_a_text_only_backend_are_refused_up_front(tiny_backend) -> None:
    with pytest.raises(TeacherConfigError, match="transformers backend reads text only"):
        Teacher(tiny_backend, images=True)


def test_a_failing_teacher_and_cut_off_answers_are_dropped_with_their_reason(transitions, tmp_path) -> None:
    def failing(messages, *, n, seed, temperature):
        if "NEXT OBSERVATION" in messages[-1]["content"]:
            raise LLMError("server down")
        return ["Let's think step-by-step. " + "word " * 50] * n

    report = build(transitions, tmp_path, Teacher(ScriptedBackend(failing), max_tokens=20))
    assert report.total == 0
    assert report.dropped["the teacher failed"] == len({t.key for t in transitions})
    assert report.dropped["cut off at the teacher's max_tokens"] > 0
    assert not any((tmp_path / f"{k}.jsonl").exists() for k in KINDS)


def test_rows_longer_than_the_budget_are_dropped(transitions, tmp_path, tiny_count) -> None:
    report = build(
        transitions,
        tmp_path,
        kinds=["element_functionality"],
        max_tokens=1500,
        count=tiny_count,
        tokenizer="tiny",
    )
    lengths = report.token_lengths["element_functionality"]
    assert lengths and max(lengths) <= 1500
    assert report.dropped["longer than 1500 tokens"] > 0
