"""The transition record, its content hash and the JSONL format (no browser, no database)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from collection.records import (
    SCHEMA,
    TransitionFileError,
    TransitionRecord,
    content_hash,
    load_jsonl,
    write_jsonl,
)

BEFORE = (
    "Tab 0 (current): Home\n\n[4] RootWebArea 'Home' focused: True\n\t[12] link 'Shop'\n\t[13] link 'Help'"
)
AFTER = "Tab 0 (current): Shop\n\n[40] RootWebArea 'Shop' focused: True\n\t[41] heading 'Shop'"
# The same two pages as Chromium numbers them on another load.
BEFORE_2 = (
    "Tab 0 (current): Home\n\n[2] RootWebArea 'Home' focused: True\n\t[7] link 'Shop'\n\t[9] link 'Help'"
)
AFTER_2 = "Tab 0 (current): Shop\n\n[30] RootWebArea 'Shop' focused: True\n\t[33] heading 'Shop'"


def record(**overrides: object) -> TransitionRecord:
    fields: dict[str, object] = {
        "run_id": "run-1",
        "episode_index": 0,
        "step_index": 2,
        "start_url": "http://127.0.0.1:8000/",
        "url_before": "http://127.0.0.1:8000/",
        "observation_before": BEFORE,
        "action": "click [12]",
        "url_after": "http://127.0.0.1:8000/shop",
        "observation_after": AFTER,
        "duration_s": 0.25,
    }
    fields.update(overrides)
    fields.setdefault(
        "content_hash",
        content_hash(
            str(fields["url_before"]),
            str(fields["observation_before"]),
            str(fields["action"]),
            str(fields["url_after"]),
            str(fields["observation_after"]),
        ),
    )
    return TransitionRecord(**fields)  # type: ignore[arg-type]


def test_hash_ignores_how_chromium_numbered_the_nodes() -> None:
    url, url_after = "http://h/", "http://h/shop"
    same = content_hash(url, BEFORE, "click [12]", url_after, AFTER)
    assert content_hash(url, BEFORE_2, "click [7]", url_after, AFTER_2) == same
    assert content_hash(url, BEFORE_2, "click [9]", url_after, AFTER_2) != same  # the other link
    assert content_hash(url, BEFORE, "click [12]", url_after, BEFORE) != same  # another next page
    assert content_hash(url, BEFORE, "click [12]", url_after + "?x", AFTER) != same
    assert content_hash(url, BEFORE, "click [99]", url_after, AFTER) != same  # an id not on the page


def test_jsonl_round_trip_keeps_every_field_and_screenshots(tmp_path: Path) -> None:
    records = [record(), record(step_index=3, screenshot_before=b"\x89PNG\r\n\x1a\nxyz", seen_count=4)]
    path = tmp_path / "t.jsonl"
    assert write_jsonl(records, path) == 2
    assert load_jsonl(path) == records
    first = json.loads(path.read_text(encoding="utf-8").splitlines()[1])
    assert first["schema"] == SCHEMA and first["screenshot_before"] == "iVBORw0KGgp4eXo="
    assert first["screenshot_after"] is None and first["seen_count"] == 4


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.update(observation_after="changed"), "content_hash does not match"),
        (lambda d: d.pop("action"), "action"),
        (lambda d: d.update(schema="websynth.transition.v0"), "schema"),
        (lambda d: d.update(extra_field=1), "extra_field"),
        (lambda d: d.update(step_index=-1), "step_index"),
        (lambda d: d.update(screenshot_before="not base64!"), "screenshot_before"),
    ],
)
def test_a_bad_line_is_rejected_with_its_number(tmp_path: Path, mutate, message: str) -> None:  # type: ignore[no-untyped-def]
    good = record().to_json()
    bad = json.loads(good)
    mutate(bad)
    path = tmp_path / "bad.jsonl"
    path.write_text(good + "\n\n" + json.dumps(bad) + "\n", encoding="utf-8")
    with pytest.raises(TransitionFileError, match=rf"bad.jsonl:3: .*{message}"):
        load_jsonl(path)
