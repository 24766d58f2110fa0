"""The client commands against a real search API, and every mistake a new user makes with them: short
job ids, empty filtered exports, task files without start pages, jobs that never left their start
page.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.client import CliError, _report_finished, choose_best, lost_spend, resolve_job_id, stuck_reason
from cli.main import app
from common.actions import extract_action
from common.db import make_engine, session_factory
from common.db.migrate import upgrade
from common.llm.scripted import ScriptedBackend
from common.settings import Settings
from example_site import load_site, scripted
from services.policy.role import Policy
from services.reward.role import Reward
from services.search.environment import local_environment
from services.search.jobs import JobService
from services.search.runner import run_job
from services.search.schemas import JobCreate
from services.world_model.role import WorldModel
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


def test_show_html_needs_a_file_in_an_existing_folder(tmp_path: Path) -> None:
    api = ["--api", f"http://127.0.0.1:{free_port()}"]  # checked before the API is asked
    code, text = websynth("show", "job", "--html", str(tmp_path), *api)
    assert code == 2 and f"--html {tmp_path} is a directory; name a file" in text
    code, text = websynth("show", "job", "--html", str(tmp_path / "no" / "page.html"), *api)
    assert code == 2 and f"folder {tmp_path / 'no'} does not exist" in text


def test_an_unknown_job_is_named(search_api: Api) -> None:
    code, text = websynth("show", "no-such-job", "--api", search_api.url, "--token", search_api.token)
    assert code == 1
    assert "no-such-job" in text


def test_submit_follow_show_and_export_a_job(search_api: Api, tmp_path: Path) -> None:
    auth = ["--api", search_api.url, "--token", search_api.token]
    # one leaf at a time: twelve expansions go deep enough for the answer (W = 4 goes wider)
    code, text = websynth(
        "submit", "--example", "--iterations", "12", "--parallel", "1", "--follow", "--interval", "0.1", *auth
    )
    assert code == 0, text
    job_id = text.split("submitted job ", 1)[1].split()[0]
    assert f"job {job_id}: succeeded (iterations)" in text
    assert "nodes" in text and "tokens" in text  # the progress line

    code, text = websynth("status", job_id, *auth)
    assert code == 0 and "succeeded iterations 12/12" in text
    # the phase it ended in (issue 12): the trajectories, after the last model call
    assert re.search(r"last phase: extracting valuable and rollback trajectories for \d+ s; last call ", text)

    code, text = websynth("show", job_id, *auth)
    assert code == 0
    assert "cost:" in text and "policy" in text and "world_model" in text
    best = [t.action for t in SITE.shortest_path(SITE.task.start_url, SITE.task.goal_url)]
    expected = " ".join(f"{i}. {a}" for i, a in enumerate([*best, f"stop [{SITE.task.answer}]"], start=1))
    assert "best valuable trajectory (value 1.00):" in text
    assert expected in text

    page = tmp_path / "job.html"
    code, text = websynth("show", job_id[:8], "--html", str(page), *auth)
    assert code == 0 and f"tree inspector page: {page}" in text
    inlined = re.search(
        r'<script type="application/json" id="ws-data">(.*?)</script>', page.read_text(), re.S
    )
    view = json.loads(inlined[1])["view"]
    assert view["job"]["id"] == job_id and len(view["nodes"]) == view["job"]["nodes"] > 12
    assert view["best"]["source"] == "valuable" and not (tmp_path / "job.html.part").exists()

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
    trajectories = [  # as the API lists them: a node path and one step per edge
        {"value": 0.8, "node_path": [0, 1], "steps": [{"action": "a"}]},
        {"value": 1.0, "node_path": [0, 2, 3, 4], "steps": [{"action": x} for x in "bcd"]},
        {"value": 1.0, "node_path": [0, 5, 6], "steps": [{"action": "e"}, {"action": "f"}]},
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
    deadline = time.monotonic() + 30
    while "now:" not in text and time.monotonic() < deadline:  # what the running job is doing
        code, text = websynth("status", job_id, *auth)
        time.sleep(0.1)
    assert re.search(r"running .* now: (waiting|proposing|predicting|scoring|committing) \S", text), text
    code, text = websynth("cancel", job_id, *auth)
    assert code == 0 and "(cancel requested)" in text
    code, text = websynth("submit", "--example", "--iterations", "1", "-f", "--interval", "0.05", *auth)
    assert code == 0  # the worker took the next job: the cancelled one has stopped
    code, text = websynth("status", job_id, *auth)
    assert code == 0 and f"{job_id} cancelled" in text
    code, text = websynth("cancel", job_id, *auth)
    assert code == 1 and "already finished" in text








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
    configs = [1, {"intent": "a", "start_url": "http://x.test/"}, {"intent": "b", "start_url": "http://x.test/"}]
    path.write_text(json.dumps(configs))
    code, text = websynth("submit", str(path), "--api", f"http://127.0.0.1:{free_port()}")
    assert code == 2
    assert "config 0: a task config must be a JSON object, got int" in text
    assert "configs 1, 2: no start page" in text


def _no_action(messages: object, *, n: int, seed: int | None, temperature: float) -> list[str]:
    return ["I am not sure what to do here."] * n


def test_the_reason_the_root_was_not_expanded_is_what_show_prints(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'jobs.db'}"
    upgrade(url)
    sessions = session_factory(make_engine(url))
    settings = Settings(_env_file=None, database_url=url)
    env = local_environment(
        settings,
        sessions,
        policy=Policy(ScriptedBackend(_no_action), settings.policy),
        world_model=WorldModel(ScriptedBackend(scripted.world_model), settings.world_model),
        reward=Reward(ScriptedBackend(scripted.reward), settings.reward),
    )
    service = JobService(sessions, settings, enqueue=lambda *_: None)
    site = load_site()
    config = site.task_config()
    job = service.submit(JobCreate(objective=config["intent"], start_url=config["start_url"],
                                   observation=config["state"], iterations=3))  # fmt: skip
    asyncio.run(run_job(job.id, env))

    tree = service.tree(job.id).model_dump(mode="json")
    assert len(tree["nodes"]) == 1
    why = stuck_reason(tree)
    assert why is not None and why.startswith("no valid candidates")
    assert "malformed" in why, why


def test_a_tree_whose_root_was_expanded_has_no_stuck_reason() -> None:
    nodes = [
        {"id": 0, "parent_id": None, "unexpandable_reason": None},
        {"id": 1, "parent_id": 0, "unexpandable_reason": None},
    ]
    assert stuck_reason({"nodes": nodes}) is None
    assert stuck_reason({"nodes": []}) is None


def test_follow_flags_a_success_that_never_left_the_start_page(capsys: pytest.CaptureFixture[str]) -> None:
    stuck = {"id": "a" * 36, "status": "succeeded", "stop_reason": "exhausted", "error": None, "nodes": 1}
    fine = {"id": "b" * 36, "status": "succeeded", "stop_reason": "iterations", "error": None, "nodes": 40}
    _report_finished([stuck, fine])
    lines = " ".join(capsys.readouterr().out.split())
    assert f"job {'a' * 36}: succeeded (exhausted) but the search did not get past the start page" in lines
    assert "`websynth show JOB` says why" in lines
    assert lines.endswith(f"job {'b' * 36}: succeeded (iterations)")  # nothing added to a real search


def test_the_short_job_id_progress_prints_is_accepted(search_api: Api) -> None:
    auth = ["--api", search_api.url, "--token", search_api.token]
    code, text = websynth("submit", "--example", "--iterations", "2", "--follow", "--interval", "0.1", *auth)
    assert code == 0, text
    job_id = text.split("submitted job ", 1)[1].split()[0]
    assert f"job {job_id[:8]}" in text  # what the progress bar printed
    code, text = websynth("show", job_id[:8], *auth)
    assert code == 0, text
    assert f"job {job_id}" in text and "best" in text
    code, text = websynth("status", job_id[:8], *auth)
    assert code == 0 and text.startswith(job_id)
    code, text = websynth("status", "ffffffff-nope", *auth)
    assert (
        code == 1
        and "no job with id 'ffffffff-nope'" in text
        and "nor does any job's id start with it" in text
    )


class FakeJobList:
    """The list endpoint over a fixed set of ids, two per page, as the API pages them."""

    def __init__(self, ids: list[str]) -> None:
        self.ids, self.pages_read = ids, 0

    def json(self, method: str, path: str, what: str, params: dict) -> dict:
        assert (method, path) == ("GET", "/v1/jobs")
        self.pages_read += 1
        start = params["offset"]
        end = start + 2
        return {
            "items": [{"id": i} for i in self.ids[start:end]],
            "next_offset": end if end < len(self.ids) else None,
        }


def test_a_job_id_prefix_resolves_through_every_page_and_an_ambiguous_one_names_the_matches() -> None:
    ids = ["a1b2c3d4-0000", "a1b2ffff-0000", "b0000000-0000", "c0000000-0000", "a1b2c3d4-1111"]
    jobs = FakeJobList(ids)
    assert resolve_job_id(jobs, "b0000") == "b0000000-0000"
    assert jobs.pages_read == 3
    assert resolve_job_id(FakeJobList(ids), "zz") == "zz"  # no match: the API's 404 says so
    with pytest.raises(CliError, match="a1b2c3d4 is the start of 2 job ids") as ambiguous:
        resolve_job_id(FakeJobList(ids), "a1b2c3d4")
    assert "a1b2c3d4-0000, a1b2c3d4-1111" in str(ambiguous.value) and ambiguous.value.code == 2
    full = "12345678-1234-1234-1234-123456789012"
    assert resolve_job_id(FakeJobList([]), full) == full  # a whole id is not looked up


def test_an_empty_export_names_the_filters_it_applied(search_api: Api, tmp_path: Path) -> None:
    auth = ["--api", search_api.url, "--token", search_api.token]
    out = tmp_path / "sft.jsonl"
    code, text = websynth("export", "-o", str(out), *auth)
    assert code == 0 and "no samples: the jobs have no trajectories (yet)" in text
    code, text = websynth("export", "-o", str(out), "--kind", "valuable", "--min-value", "0.5", *auth)
    assert code == 0 and "no samples: no trajectory passes --kind valuable --min-value 0.5" in text
    assert out.read_text() == ""


def test_a_min_value_outside_0_to_1_is_refused(tmp_path: Path) -> None:
    code, text = websynth("export", "-o", str(tmp_path / "sft.jsonl"), "--min-value", "2")
    assert code == 2 and "--min-value" in text and "less than or equal to 1" in text


def test_show_names_the_spend_outside_committed_batches_only_when_there_is_some() -> None:
    committed = {"total_tokens": 900, "lost_tokens": 0, "lost_calls": 0, "pending_tokens": 0}
    committed["spent_tokens"] = 900
    assert lost_spend(committed) == ""
    killed = {**committed, "lost_tokens": 120, "lost_calls": 3, "spent_tokens": 1020}
    assert lost_spend(killed) == "; spent 1,020 (120 lost in 3 uncommitted calls)"
    running = {**killed, "pending_tokens": 40, "spent_tokens": 1060}
    assert lost_spend(running) == "; spent 1,060 (120 lost in 3 uncommitted calls, 40 in flight)"
