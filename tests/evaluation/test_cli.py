"""``websynth eval``: a run with a progress bar, the summary table and a report; one-line errors with
the documented exit codes (2 bad input, 3 unreachable)."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app
from evaluation.store import EvalStore

pytestmark = pytest.mark.browser
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def cli(pg_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.chdir(tmp_path)  # no stray .env
    monkeypatch.setenv("WEBSYNTH_DATABASE_URL", pg_url)
    monkeypatch.setenv("WEBSYNTH_OUTPUT_DIR", str(tmp_path / "out"))
    monkeypatch.setenv("COLUMNS", "200")  # rich sizes its tables to the terminal
    runner = CliRunner()

    def invoke(*args: str):
        return runner.invoke(app, ["eval", *args], catch_exceptions=False)

    return invoke


def test_run_show_list_and_report(cli, store: EvalStore, tmp_path: Path) -> None:
    result = cli("run", "--suite", "example-site", "--agent", "example-site-oracle", "--trials", "2",
                 "--report", str(tmp_path / "report"))  # fmt: skip
    assert result.exit_code == 0, result.output
    run_id = result.stdout.strip().splitlines()[-1]
    run = store.run(run_id)
    assert (run.status, run.episodes_done, run.successes, run.model) == (
        "succeeded",
        2,
        2,
        "scripted:example-site-oracle",
    )
    assert "Overall" in result.stdout and "100.0" in result.stdout

    markdown = (tmp_path / "report" / "report.md").read_text()
    assert "| harbor-lane-0 | 2 | 100.0 | 34.2–100.0 | 100.0 |" in markdown
    assert "Pass@1: 100.0% | Pass@2: 100.0%" in markdown
    for name in ("success_by_task.png", "pass_at_k.png"):
        assert (tmp_path / "report" / name).read_bytes().startswith(PNG)

    shown = cli("show", run_id)
    assert shown.exit_code == 0 and "harbor-lane-0" in shown.stdout and "succeeded: 2/2" in shown.stdout
    listed = cli("list")
    assert listed.exit_code == 0 and run_id[:6] in listed.stdout
    again = cli("report", run_id)
    assert again.exit_code == 0
    written = [Path(line) for line in again.stdout.split()]
    assert written[0].name == "report.md" and all(p.is_file() for p in written)


def test_resume_plays_nothing_when_the_run_is_complete(cli, store: EvalStore) -> None:
    first = cli("run", "--suite", "example-site", "--agent", "example-site-wrong")
    run_id = first.stdout.strip().splitlines()[-1]
    again = cli("run", "--resume", run_id)
    assert again.exit_code == 0 and again.stdout.strip().splitlines()[-1] == run_id
    assert store.run(run_id).episodes_done == 1 and len(store.episodes(run_id)) == 1


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (("run", "--suite", "nope", "--policy", "oracle"), 2, "unknown suite 'nope'"),
        (("run",), 2, "choose a policy"),
        (("run", "--policy", "magic"), 2, "--policy must be one of"),
        (("run", "--model-path", "/no/such/dir"), 2, "--model-path /no/such/dir does not exist"),
        (("run", "--suite", "example-site", "--policy-url", "http://127.0.0.1:9"), 3, "does not answer"),
        (("run", "--resume", "no-such-run"), 2, "no evaluation run 'no-such-run'"),
        (("show", "no-such-run"), 2, "no evaluation run"),
        (("report", "no-such-run"), 2, "no evaluation run"),
    ],
)
def test_bad_input_is_one_line_and_an_exit_code(cli, args: tuple[str, ...], code: int, message: str) -> None:
    result = cli(*args)
    assert result.exit_code == code, result.output
    assert message in " ".join(result.output.split())
    assert "Traceback" not in result.output


def test_workers_with_an_unreachable_broker_exit_3_and_fail_the_run(
    cli, store: EvalStore, monkeypatch
) -> None:
    monkeypatch.setenv("WEBSYNTH_BROKER_URL", "amqp://guest:guest@127.0.0.1:1//")
    result = cli("run", "--suite", "example-site", "--policy", "oracle", "--workers")
    assert result.exit_code == 3, result.output
    assert "did not take the episodes" in " ".join(result.output.split())
    (run,) = store.list_runs()
    assert run.status == "failed" and "broker" in run.error
