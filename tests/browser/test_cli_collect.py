"""``websynth collect`` end to end: its own Chromium, the example site served, a fresh Postgres.

Kept apart from the modules that hold a browser fixture: Playwright's sync API allows one driver
per thread, and the command starts its own.
"""

from __future__ import annotations

import re
import socket
from pathlib import Path

import pytest
from sqlalchemy import select
from typer.testing import CliRunner

from cli.main import app
from collection import load_jsonl
from common.db import CollectionRun, make_engine, session_factory

pytestmark = pytest.mark.browser


def test_collect_command_runs_on_the_example_site(pg_url: str, tmp_path: Path) -> None:
    out = tmp_path / "run.jsonl"
    args = ["collect", "--example-site", "--episodes", "2", "--steps", "3", "--seed", "5"]
    result = CliRunner().invoke(app, [*args, "--database-url", pg_url, "--export", str(out)])
    assert result.exit_code == 0, result.output
    run_id = result.stdout.strip().splitlines()[-1]
    engine = make_engine(pg_url)
    try:
        with session_factory(engine)() as session:
            run = session.get(CollectionRun, run_id)
            assert run is not None and run.status == "succeeded" and run.stats["steps"] == 6
            stored = run.stats["stored"]
    finally:
        engine.dispose()
    assert len(load_jsonl(out)) == stored > 0


def test_collect_command_records_a_failed_run_when_the_site_is_down(pg_url: str) -> None:
    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        url = f"http://127.0.0.1:{sock.getsockname()[1]}/"
    result = CliRunner().invoke(
        app, ["collect", url, "--episodes", "1", "--steps", "2", "--database-url", pg_url]
    )
    assert result.exit_code == 1
    assert "collection failed: Page.goto: net::ERR_CONNECTION_REFUSED" in result.output
    engine = make_engine(pg_url)
    try:
        with session_factory(engine)() as session:
            (run,) = session.execute(select(CollectionRun)).scalars().all()
            assert run.status == "failed" and "ERR_CONNECTION_REFUSED" in run.stats["error"]
            assert run.stats["steps"] == 0 and run.finished_at is not None
    finally:
        engine.dispose()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["collect", "index.html"], "relative paths need --serve"),
        (["collect", "--example-site", "--words", "/nonexistent/words.txt"], "no such file"),
        (["collect"], "give at least one start URL"),
        (["collect", "--example-site", "--steps", "0"], "Invalid value for '--steps'"),
    ],
)
def test_collect_command_rejects_bad_input(args: list[str], message: str) -> None:
    result = CliRunner().invoke(app, [*args, "--database-url", "sqlite:///:memory:"])
    assert result.exit_code == 2
    assert message in re.sub(r"[\s│╭╮╰╯─]+", " ", result.output)  # rich's error box, unwrapped
