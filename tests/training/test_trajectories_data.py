"""Stage-2 data from export files: checked, filtered, de-duplicated across jobs, fitted by page text."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from common.actions import parse_action
from common.prompts import policy_messages, policy_reply
from common.schemas import HistoryStep
from training.records import RecordError
from training.trajectories import build_trajectories


@pytest.fixture(scope="module")
def export_records(fixtures_dir: Path) -> list[dict]:
    """SFT records in the export's shape, one per step of the fixtures' task 1 (policy prompt + reply)."""
    raw = json.loads((fixtures_dir / "webarena" / "transitions_shopping_admin.json").read_text())
    steps = [t for t in raw if t["task_id"] == 1]
    records, history = [], []
    for i, t in enumerate(steps):
        action = str(parse_action(t["current_action"]))
        messages = policy_messages(t["objective"], t["observation"], t["url"], history)
        reply = policy_reply(f"Step {i} moves toward the report.", action)
        kind = "rollback" if i == 2 else "valuable"
        records.append(
            {
                "messages": [*messages, {"role": "assistant", "content": reply}],
                "job_id": "job-a",
                "kind": kind,
                "trajectory_index": 0,
                "step_index": i,
                "action": action,
                "value": 0.5 + i / 10,
            }
        )
        history.append(
            HistoryStep(observation=t["observation"], url=t["url"], reasoning=f"Step {i}", action=action)
        )
    return records


def write(path: Path, records: list[dict]) -> Path:
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    return path


def rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def test_export_records_are_split_by_kind_and_deduplicated_across_files(export_records, tmp_path) -> None:
    a = write(tmp_path / "a.jsonl", export_records)
    b = write(tmp_path / "b.jsonl", [{**r, "job_id": "job-b"} for r in export_records[:2]])
    report = build_trajectories([a, b], tmp_path / "out")
    assert report.counts == {"valuable": 4, "rollback": 1}
    assert report.duplicates == 2 and report.sources == ["job-a"]
    valuable = rows(tmp_path / "out" / "valuable.jsonl")
    assert [r["messages"] for r in valuable] == [
        r["messages"] for r in export_records if r["kind"] == "valuable"
    ]
    assert all(r["job_id"] == "job-a" and len(r["id"]) == 16 for r in valuable)


def test_kinds_and_min_value_filter_and_are_counted(export_records, tmp_path) -> None:
    a = write(tmp_path / "a.jsonl", export_records)
    report = build_trajectories([a], tmp_path / "out", kinds=["valuable"], min_value=0.65)
    assert report.counts == {"valuable": 2}
    assert report.dropped == {"kind rollback not wanted": 1, "value below 0.65": 2}
    assert not (tmp_path / "out" / "rollback.jsonl").exists()


def test_a_token_budget_fits_records_by_page_text_and_drops_what_cannot_fit(
    export_records, tmp_path, tiny_count
) -> None:
    a = write(tmp_path / "a.jsonl", export_records)
    lengths = [tiny_count(r["messages"]) for r in export_records]
    budget = sorted(lengths)[1]
    report = build_trajectories([a], tmp_path / "out", max_tokens=budget, count=tiny_count, tokenizer="tiny")
    kept = rows(tmp_path / "out" / "valuable.jsonl") + rows(tmp_path / "out" / "rollback.jsonl")
    assert kept and report.total == len(kept)
    for row in kept:
        original = next(r for r in export_records if r["step_index"] == row["step_index"])
        assert tiny_count(row["messages"]) <= budget
        assert row["messages"][0] == original["messages"][0] and row["messages"][2] == original["messages"][2]
        assert row["fitted"] == (row["messages"] != original["messages"])
    assert any(r["fitted"] for r in kept)
    assert report.total + report.dropped.get(f"cannot fit in {budget} tokens", 0) == len(export_records)


def test_a_file_that_is_not_an_export_is_refused_naming_the_line(export_records, tmp_path) -> None:
    bad = write(
        tmp_path / "bad.jsonl", [export_records[0], {"messages": [{"role": "user", "content": "hi"}]}]
    )
    with pytest.raises(RecordError, match=r"bad.jsonl:2: messages must be a list of at least two turns"):
        build_trajectories([bad], tmp_path / "out")
    other = write(tmp_path / "other.jsonl", [{**export_records[0], "kind": "world_model"}])
    with pytest.raises(RecordError, match=r"other\.jsonl:1: kind 'world_model'"):
        build_trajectories([other], tmp_path / "out")
    assert not (tmp_path / "out" / "valuable.jsonl").exists()  # nothing half-written
