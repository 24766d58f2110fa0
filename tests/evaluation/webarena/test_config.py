"""Task files: placeholders filled from settings, selection, and clear refusals; func: parsing."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from common.settings import WebArenaSettings
from evaluation.webarena.config import ConfigError, fill_sites, load_tasks
from evaluation.webarena.helpers import HelperError, parse_call, reddit_get_post_url
from tests.evaluation.webarena.conftest import FIXTURES

ALL = WebArenaSettings(
    shopping="http://shop:7770/",
    shopping_admin="http://shop:7780/admin",
    reddit="http://reddit:9999",
    gitlab="http://gitlab:8023",
    wikipedia="http://wiki:8888",
    map="http://map:3000",
    homepage="http://home:4399",
)


def test_the_webarena_file_loads_with_every_placeholder_filled() -> None:
    tasks = load_tasks(FIXTURES / "test.raw.json", ALL)
    assert len(tasks) == 812 and [t.task_id for t in tasks[:3]] == [0, 1, 2]
    text = json.dumps([t.raw for t in tasks])
    assert "__SHOPPING" not in text and "__GITLAB__" not in text and "__MAP__" not in text
    assert tasks[0].start_urls == ("http://shop:7780/admin",)  # the trailing slash of a base is dropped
    multi = [t for t in tasks if len(t.start_urls) > 1]
    assert len(multi) == 5 and all(u.startswith("http://") for t in multi for u in t.start_urls)


def test_the_lite_file_keeps_the_original_ids() -> None:
    tasks = load_tasks(FIXTURES / "test_webarena_lite.raw.json", ALL)
    assert len(tasks) == 165 and tasks[0].task_id == 0 and tasks[0].old_task_id == 4
    assert tasks[-1].old_task_id == 811


def test_only_the_selected_tasks_need_their_sites() -> None:
    shopping = WebArenaSettings(shopping="http://shop:7770")
    tasks = load_tasks(FIXTURES / "test.raw.json", shopping, sites=["shopping"])
    assert tasks and all(t.sites == ("shopping",) for t in tasks)
    with pytest.raises(ConfigError, match=r"WEBSYNTH_WEBARENA__SHOPPING_ADMIN \(for __SHOPPING_ADMIN__\)"):
        load_tasks(FIXTURES / "test.raw.json", shopping, task_ids=[0])
    with pytest.raises(ConfigError, match="has no task 9999"):
        load_tasks(FIXTURES / "test.raw.json", ALL, task_ids=[9999])


def test_fill_sites_reaches_nested_strings() -> None:
    raw = {"task_id": 1, "eval": {"program_html": [{"url": "__GITLAB__/a/-/members", "x": ["__REDDIT__/f"]}]}}
    filled = fill_sites(raw, ALL)
    assert filled["eval"]["program_html"][0] == {
        "url": "http://gitlab:8023/a/-/members",
        "x": ["http://reddit:9999/f"],
    }
    assert raw["eval"]["program_html"][0]["url"] == "__GITLAB__/a/-/members"  # not modified


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "is not JSON"),
        ('[{"task_id": 1}]', "not a WebArena task config"),
        (
            '{"task_id": 1, "intent": "x", "start_url": "", "eval": {"eval_types": ["page_image_query"]}}',
            "unknown eval_types",
        ),
    ],
)
def test_bad_task_files_are_refused_with_the_reason(tmp_path: Path, content: str, message: str) -> None:
    path = tmp_path / "tasks.json"
    path.write_text(content)
    with pytest.raises(ConfigError, match=message):
        load_tasks(path, ALL)
    with pytest.raises(ConfigError, match="no such task file"):
        load_tasks(tmp_path / "missing.json", ALL)


def test_func_expressions_are_parsed_never_run() -> None:
    assert parse_call("shopping_get_sku_latest_review_rating('B09BCM56J7')") == (
        "shopping_get_sku_latest_review_rating",
        ["B09BCM56J7"],
    )
    name, args = parse_call("gitlab_get_project_memeber_role(page, 'byteblaze')")
    assert name == "gitlab_get_project_memeber_role" and args[1] == "byteblaze"
    for bad in ("__import__('os').system('true')", "open('/etc/passwd')", "reddit_get_post_url(1 + 1)", "x"):
        with pytest.raises(HelperError):
            parse_call(bad)
    assert reddit_get_post_url("http://r/f/news/123/title/comment/9") == "http://r/f/news/123/"
    assert reddit_get_post_url("http://r/forums") == "http://r/forums"
