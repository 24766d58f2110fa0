"""``websynth capture`` and ``websynth save-login`` end to end: their own Chromium, loopback sites.

Kept apart from the modules that hold a browser fixture: Playwright's sync API allows one driver
per thread, and each command starts its own.
"""

from __future__ import annotations

import json
import re
import socket
from pathlib import Path

import pytest
from typer.testing import CliRunner

from browser_env import BrowserEnv, EnvConfig, launch_chromium
from cli.client import read_page
from cli.main import app
from services.search.schemas import SearchOptions
from services.search.tasks_io import config_jobs, parse_task_file

pytestmark = pytest.mark.browser


def run(*args: str):
    return CliRunner().invoke(app, list(args))


def one_line(text: str) -> str:
    return " ".join(text.split())


def without_ids(text: str) -> str:
    return re.sub(r"^(\t*)\[\d+\]", r"\1[]", text, flags=re.MULTILINE)


def closed_port_url() -> str:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"http://127.0.0.1:{sock.getsockname()[1]}"


def test_capture_writes_the_page_observe_gives_for_submit_start_page(site_server, tmp_path: Path) -> None:
    url = site_server.url("index.html")
    page_file = tmp_path / "start.txt"
    result = run("capture", url, "--out", str(page_file))
    assert result.exit_code == 0, result.output
    assert f"websynth submit --objective '...' --start-page {page_file} --start-url {url}" in one_line(
        result.stderr
    )
    with launch_chromium() as running:
        env = BrowserEnv(running.browser, EnvConfig(allowed_hosts=("127.0.0.1",)))
        observed = env.reset(url).text
        env.close()
    captured = read_page(page_file)  # what `websynth submit --start-page` reads
    assert without_ids(captured) == without_ids(observed)

    printed = run("capture", url)  # no --out: the page on stdout, its URL on stderr
    assert printed.exit_code == 0
    assert without_ids(printed.stdout.rstrip("\n")) == without_ids(observed)
    assert f"URL: {url}" in printed.stderr


def test_capture_with_an_objective_writes_a_task_config_submit_takes(site_server, tmp_path: Path) -> None:
    out = tmp_path / "task.json"
    result = run("capture", site_server.url("index.html"), "--objective", "Find the Aurora", "-o", str(out))
    assert result.exit_code == 0, result.output
    jobs, rejected = config_jobs(parse_task_file(out.read_bytes()), SearchOptions())
    assert rejected == [] and len(jobs) == 1
    assert jobs[0].request.objective == "Find the Aurora"
    assert jobs[0].request.start_url == site_server.url("index.html")
    assert jobs[0].request.observation.startswith("Tab 0 (current): Harbor Lane Market")


def test_capture_of_a_site_that_is_down_says_so_and_exits_3() -> None:
    result = run("capture", closed_port_url() + "/")
    assert result.exit_code == 3
    text = one_line(result.stderr)
    assert "ERR_CONNECTION_REFUSED" in text and "The site does not answer: start it" in text
    assert "Traceback" not in result.output


def test_capture_of_a_task_file_fills_what_it_can_and_says_what_to_do(site_server, tmp_path: Path) -> None:
    down = closed_port_url()
    task_file = tmp_path / "test.raw.json"
    configs = [
        {"task_id": 7, "intent": "find it", "start_url": "__SHOPPING__/index.html", "storage_state": None},
        {"task_id": 8, "intent": "post it", "start_url": "__REDDIT__/forums", "storage_state": None},
    ]
    task_file.write_text(json.dumps(configs))
    out = tmp_path / "tasks_with_pages.json"
    shop, reddit = f"shopping={site_server.base_url}", f"reddit={down}"
    result = run(
        "capture", "--task-file", str(task_file), "--out", str(out), "--site", shop, "--site", reddit
    )
    assert result.exit_code == 1, result.output
    text = one_line(result.stderr)
    assert "1 of 2 configs captured" in text
    assert f"no start page for 1 config(s) (8): the site {down} is unreachable" in text
    assert f"{down} did not answer. To capture their start pages: start the sites" in text
    assert f"Then rerun `websynth capture --task-file {out} --out {out}`" in text
    written = json.loads(out.read_text())
    assert written[0]["state"].startswith("Tab 0 (current): Harbor Lane Market")
    assert written[1] == configs[1]

    only_down = tmp_path / "down.json"
    only_down.write_text(json.dumps(configs[1:]))
    nothing = run(
        "capture", "--task-file", str(only_down), "--out", str(tmp_path / "x.json"), "--site", reddit
    )
    assert nothing.exit_code == 3  # nothing captured, and only because the site is unreachable
    unset = run("capture", "--task-file", str(task_file), "--out", str(tmp_path / "y.json"), "--site", reddit)
    assert unset.exit_code == 1 and "set SHOPPING=http://HOST:PORT" in one_line(unset.stderr)


def test_task_file_mistakes_are_one_line(tmp_path: Path) -> None:
    missing = run("capture", "--task-file", str(tmp_path / "nope.json"), "--out", str(tmp_path / "o.json"))
    assert missing.exit_code == 2 and "does not exist" in missing.stderr
    no_out = run("capture", "--task-file", str(tmp_path / "nope.json"))
    assert no_out.exit_code == 2 and "--task-file needs --out FILE" in one_line(no_out.stderr)
    both = run("capture")
    assert both.exit_code == 2 and "give a start URL or --task-file FILE" in one_line(both.stderr)
    bad_site = run("capture", "--task-file", "x", "--out", "y", "--site", "shop=http://h")
    assert bad_site.exit_code == 2 and "write NAME=URL with NAME one of shopping_admin" in one_line(
        bad_site.stderr
    )


def test_save_login_from_a_script_and_from_cookies_then_checks_it(pages_server, tmp_path: Path) -> None:
    script = tmp_path / "shop_login.py"
    script.write_text(
        "def login(page):\n"
        "    page.get_by_label('Email').fill('kim@example.com')\n"
        "    page.get_by_label('Password').fill('secret')\n"
        "    page.get_by_role('button', name='Sign In').click()\n"
        "    page.wait_for_url('**/account.html')\n"
    )
    state = tmp_path / ".auth" / "shopping_state.json"
    account = pages_server.url("login/account.html")
    login = pages_server.url("login/login.html")
    result = run(
        "save-login", str(state), "--script", f"{script}:login", "--url", login,
        "--check-url", account, "--expect", "Signed in as kim@example.com",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert f"checked: {account} is logged in with it" in one_line(result.stderr)
    captured = run("capture", account, "--storage-state", str(state))
    assert "Signed in as kim@example.com" in captured.stdout

    cookies = tmp_path / "cookies.txt"
    cookies.write_text("127.0.0.1\tFALSE\t/\tFALSE\t0\tsession\tlee\n")
    stale = run(
        "save-login", str(tmp_path / "lee.json"), "--cookies", str(cookies),
        "--check-url", account, "--expect", "Signed in as kim",
    )  # fmt: skip
    assert stale.exit_code == 1
    assert (
        "the login does not hold" in one_line(stale.stderr)
        and "does not show 'Signed in as kim'" in stale.stderr
    )
    assert "Signed in as lee" in run("capture", account, "--storage-state", str(tmp_path / "lee.json")).stdout


def test_submit_of_a_task_file_captures_the_missing_start_pages_where_the_site_answers(
    site_server, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Issue 12: the bulk WebArena submit takes the start pages itself when the sites are reachable;
    a config whose site is down goes without one (the API skips it with the reason), in its place."""
    from cli.capture import fill_start_pages

    monkeypatch.setenv("SHOPPING", site_server.base_url)
    monkeypatch.setenv("REDDIT", closed_port_url())
    configs = [
        {"task_id": 7, "intent": "find it", "start_url": "__SHOPPING__/index.html", "storage_state": None},
        {"task_id": 8, "intent": "post it", "start_url": "__REDDIT__/forums", "storage_state": None},
        {"task_id": 9, "intent": "keep it", "start_url": "http://x.test/", "state": "Tab 0 (current): X"},
    ]
    sent = json.loads(fill_start_pages(json.dumps(configs).encode(), tmp_path / ".auth", None))
    jobs, rejected = config_jobs(sent, SearchOptions())
    assert [j.request.task_id for j in jobs] == ["7", "9"]
    assert jobs[0].request.start_url == site_server.url("index.html")
    with launch_chromium() as running:  # the page observe() gives there
        env = BrowserEnv(running.browser, EnvConfig(allowed_hosts=("127.0.0.1",)))
        observed = env.reset(site_server.url("index.html")).text
        env.close()
    assert without_ids(jobs[0].request.observation) == without_ids(observed)
    assert [(r.index, r.task_id) for r in rejected] == [(1, "8")] and "no start page" in rejected[0].reason
    assert sent[2] == configs[2]  # a config with its page is sent as it came
    everything_there = json.dumps(configs[2:]).encode()
    assert fill_start_pages(everything_there, tmp_path, None) == everything_there  # nothing launched
