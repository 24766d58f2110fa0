"""The client commands against a real search API, and every mistake a new user makes with them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.client import choose_best
from cli.main import app
from common.actions import extract_action
from example_site import load_site
from tests.cli.conftest import Api, free_port

SITE = load_site()


def websynth(*args: str, env: dict[str, str] | None = None) -> tuple[int, str]:
    """Run a command in process; the output with its line wrapping undone (rich wraps at 80 columns)."""
    result = CliRunner().invoke(app, list(args), env=env)
    text = result.output
    assert "Traceback" not in text
    return result.exit_code, " ".join(text.split())


def test_an_unreachable_api_says_where_it_looked_and_how_to_start_it() -> None:
    url = f"http://127.0.0.1:{free_port()}"
    code, text = websynth("status", "some-job", "--api", url)
    assert code == 3
    assert f"cannot reach the search API at {url}" in text
    assert "websynth serve search" in text and "docker compose up" in text


def test_the_real_entry_point_prints_the_message_without_a_traceback() -> None:
    url = f"http://127.0.0.1:{free_port()}"
    done = subprocess.run(
        [sys.executable, "-m", "cli.main", "submit", "--example", "--api", url],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "COLUMNS": "200"},
        check=False,
    )
    assert done.returncode == 3
    assert "Traceback" not in done.stderr
    assert f"cannot reach the search API at {url}" in done.stderr


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (None, "does not exist"),
        ("{not json", "not JSON"),
        ("", "empty"),
        ('[{"intent": "find it", "start_url": "http://x.test/"}]', "no start page"),
        (
            '[{"start_url": "http://x.test/", "state": "Tab 0 (current): X\\n\\n[1] RootWebArea \'X\'"}]',
            "no objective",
        ),
        ("42", "expected a list of task configs"),
    ],
)
def test_a_bad_task_file_names_the_file_and_the_problem(
    tmp_path: Path, content: str | None, expected: str
) -> None:
    path = tmp_path / "tasks.json"
    if content is not None:
        path.write_text(content)
    code, text = websynth("submit", str(path), "--api", f"http://127.0.0.1:{free_port()}")
    assert code == 2
    assert str(path) in text
    assert expected in text


def test_submit_needs_exactly_one_source_and_a_start_page_for_an_objective(tmp_path: Path) -> None:
    code, text = websynth("submit")
    assert code == 2 and "exactly one of" in text
    code, text = websynth("submit", "--objective", "find the reviews")
    assert code == 2 and "--start-page" in text
    code, text = websynth("submit", "--objective", "x", "--start-page", str(tmp_path / "none.txt"))
    assert code == 2 and "none.txt does not exist" in text


def test_a_wrong_token_is_refused_with_what_to_do(search_api: Api) -> None:
    code, text = websynth("status", "x", "--api", search_api.url, "--token", "wrong")
    assert code == 1
    assert "refused the token" in text and "WEBSYNTH_SEARCH__AUTH_TOKEN" in text


def test_an_unknown_job_is_named(search_api: Api) -> None:
    code, text = websynth("show", "no-such-job", "--api", search_api.url, "--token", search_api.token)
    assert code == 1
    assert "no-such-job" in text


def test_submit_follow_show_and_export_a_job(search_api: Api, tmp_path: Path) -> None:
    auth = ["--api", search_api.url, "--token", search_api.token]
    code, text = websynth("submit", "--example", "--iterations", "12", "--follow", "--interval", "0.1", *auth)
    assert code == 0, text
    job_id = text.split("submitted job ", 1)[1].split()[0]
    assert f"job {job_id}: succeeded (iterations)" in text
    assert "nodes" in text and "tokens" in text  # the progress line

    code, text = websynth("status", job_id, *auth)
    assert code == 0 and "succeeded iterations 12/12" in text

    code, text = websynth("show", job_id, *auth)
    assert code == 0
    assert "cost:" in text and "policy" in text and "world_model" in text
    best = [t.action for t in SITE.shortest_path(SITE.task.start_url, SITE.task.goal_url)]
    expected = " ".join(f"{i}. {a}" for i, a in enumerate([*best, f"stop [{SITE.task.answer}]"], start=1))
    assert "best valuable trajectory (value 1.00):" in text
    assert expected in text

    target = tmp_path / "sft.jsonl"
    code, text = websynth("export", job_id, "-o", str(target), *auth)
    assert code == 0
    lines = target.read_text().splitlines()
    assert f"wrote {len(lines)} SFT samples to {target}" in text
    assert lines and not (tmp_path / "sft.jsonl.part").exists()
    for line in lines:
        record = json.loads(line)
        assert [m["role"] for m in record["messages"]] == ["system", "user", "assistant"]
        assert str(extract_action(record["messages"][-1]["content"])) == record["action"]

    code, text = websynth("export", "-o", str(tmp_path / "all.jsonl"), "--kind", "valuable", *auth)
    assert code == 0
    valuable = (tmp_path / "all.jsonl").read_text().splitlines()
    assert 0 < len(valuable) < len(lines)
    assert all(json.loads(line)["kind"] == "valuable" for line in valuable)


def test_submit_a_task_file_and_an_objective(search_api: Api, tmp_path: Path) -> None:
    auth = ["--api", search_api.url, "--token", search_api.token]
    config = SITE.task_config()
    bad = {k: v for k, v in config.items() if k != "state"}
    tasks = tmp_path / "tasks.jsonl"
    tasks.write_text("\n".join(json.dumps(c) for c in (config, bad)) + "\n")
    code, text = websynth("submit", str(tasks), "--iterations", "2", "--follow", "--interval", "0.1", *auth)
    assert code == 0, text
    assert "config 1 (task_id harbor-lane-0) is skipped: no start page" in text
    assert text.count("submitted job") == 1

    page = tmp_path / "start.txt"
    page.write_text(SITE.page(SITE.task.start_url).text)
    code, text = websynth(
        "submit",
        "--objective",
        SITE.task.intent,
        "--start-page",
        str(page),
        "--start-url",
        SITE.task.start_url,
        "--iterations",
        "1",
        "-f",
        "--interval",
        "0.1",
        *auth,
    )
    assert code == 0 and "succeeded" in text


def test_export_checks_its_output_path_first(tmp_path: Path) -> None:
    code, text = websynth("export", "-o", str(tmp_path), "--api", f"http://127.0.0.1:{free_port()}")
    assert code == 2 and "is a directory" in text
    code, text = websynth("export", "-o", str(tmp_path / "no" / "x.jsonl"))
    assert code == 2 and "does not exist" in text
    code, text = websynth("export", "-o", str(tmp_path / "x.jsonl"), "--kind", "best")
    assert code == 2 and "valuable or rollback" in text


def node(
    id_: int, parent: int | None, value: float, visits: int = 1, action: str | None = None, **extra
) -> dict:
    return {
        "id": id_,
        "parent_id": parent,
        "value": value,
        "visits": visits,
        "action": action,
        "terminal_reason": extra.get("terminal_reason"),
    }


def test_the_best_line_of_a_tree_skips_failed_children_and_breaks_ties_by_visits() -> None:
    nodes = [
        node(0, None, 0.5),
        node(1, 0, 0.9, action="click [1]", terminal_reason="failed"),  # failed: never chosen
        node(2, 0, 0.6, visits=1, action="click [2]"),
        node(3, 0, 0.6, visits=4, action="click [3]"),
        node(4, 3, 0.2, action="click [4]"),
        node(5, 3, 0.7, action="stop [x]"),
    ]
    fetched = []
    title, actions, value = choose_best([], lambda: fetched.append(1) or nodes)
    assert actions == ["click [3]", "stop [x]"] and value == 0.7
    assert title.startswith("best line of the tree") and fetched == [1]
    trajectories = [
        {"value": 0.8, "steps": [{"action": "a"}]},
        {"value": 1.0, "steps": [{"action": "b"}, {"action": "c"}, {"action": "d"}]},
        {"value": 1.0, "steps": [{"action": "e"}, {"action": "f"}]},
    ]
    title, actions, value = choose_best(trajectories, lambda: pytest.fail("the tree is not needed"))
    assert (title, actions, value) == ("best valuable trajectory", ["e", "f"], 1.0)
    assert choose_best([], lambda: [node(0, None, 0.0)])[1:] == ([], None)


def test_following_many_jobs_shows_one_bar(search_api: Api, tmp_path: Path) -> None:
    configs = [{**SITE.task_config(), "task_id": f"copy-{i}"} for i in range(12)]
    tasks = tmp_path / "many.json"
    tasks.write_text(json.dumps(configs))
    code, text = websynth(
        "submit",
        str(tasks),
        "--iterations",
        "1",
        "-f",
        "--interval",
        "0.05",
        "--api",
        search_api.url,
        "--token",
        search_api.token,
    )
    assert code == 0, text
    assert text.count("submitted job") == 12
    assert "12 jobs" in text and "12/12" in text
    assert text.count(": succeeded (iterations)") == 12


def test_cancel_stops_a_running_job(search_api: Api) -> None:
    auth = ["--api", search_api.url, "--token", search_api.token]
    code, text = websynth("submit", "--example", "--iterations", "5000", *auth)
    assert code == 0
    job_id = text.split("submitted job ", 1)[1].split()[0]
    code, text = websynth("cancel", job_id, *auth)
    assert code == 0 and "(cancel requested)" in text
    code, text = websynth("submit", "--example", "--iterations", "1", "-f", "--interval", "0.05", *auth)
    assert code == 0  # the worker took the next job: the cancelled one has stopped
    code, text = websynth("status", job_id, *auth)
    assert code == 0 and f"{job_id} cancelled" in text
    code, text = websynth("cancel", job_id, *auth)
    assert code == 1 and "already finished" in text
