"""A task file without start pages (WebArena's own configs) is refused in one readable line.

Found by following the README with ``test_webarena_lite.raw.json``: the message repeated the same
reason for the first five configs, added "(and 160 more)", and did not say how to get a page.
"""

from __future__ import annotations

import json
from pathlib import Path

from tests.cli.conftest import free_port
from tests.cli.test_client import websynth


def test_webarena_configs_without_pages_get_one_grouped_reason_and_what_to_do(fixtures_dir: Path) -> None:
    lite = fixtures_dir / "webarena/test_webarena_lite.raw.json"
    count = len(json.loads(lite.read_text()))
    code, text = websynth("submit", str(lite), "--api", f"http://127.0.0.1:{free_port()}")
    assert code == 2
    assert f"task file {lite} has no usable task config: all {count} configs: no start page" in text
    assert text.count("no start page") == 1
    assert "'state'" in text and "initial_states.jsonl" in text and "--start-page FILE" in text


def test_different_reasons_are_listed_each_with_its_configs(tmp_path: Path) -> None:
    path = tmp_path / "tasks.json"
    configs = [
        1,
        {"intent": "a", "start_url": "http://x.test/"},
        {"intent": "b", "start_url": "http://x.test/"},
    ]
    path.write_text(json.dumps(configs))
    code, text = websynth("submit", str(path), "--api", f"http://127.0.0.1:{free_port()}")
    assert code == 2
    assert "config 0: a task config must be a JSON object, got int" in text
    assert "configs 1, 2: no start page" in text
