"""``websynth collect`` on a site whose link redirects off the allowlist: nothing from the refused
port is stored, and the refusals are counted, saved on the run and reported.

The audit's case: the command stored 2 transitions from such a page and reported 0 refused requests.
Kept apart from the modules that hold a browser fixture (the command starts its own Playwright).
"""

from __future__ import annotations

import re
from collections.abc import Iterator

import pytest
from sqlalchemy import select
from typer.testing import CliRunner

from cli.main import app
from common.db import CollectionRun, Transition, make_engine, session_factory
from tests.browser.hosts import Site, page, redirect

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def private() -> Iterator[Site]:
    with Site({"/secret": page("Secret", "<p>the private page</p>")}) as site:
        yield site


@pytest.fixture(scope="module")
def shop(private: Site) -> Iterator[Site]:
    with Site(
        {"/": page("Shop", '<a href="/away">Away</a>'), "/away": redirect(private.url("/secret"))}
    ) as site:
        yield site


def run_and_transitions(pg_url: str, run_id: str | None = None) -> tuple[CollectionRun, list[Transition]]:
    engine = make_engine(pg_url)
    try:
        with session_factory(engine)() as session:
            (run,) = session.execute(select(CollectionRun)).scalars().all()
            assert run_id is None or run.id == run_id
            return run, list(session.execute(select(Transition)).scalars().all())
    finally:
        engine.dispose()


def test_collect_stores_nothing_from_a_refused_redirect_and_reports_the_refusals(
    pg_url: str, shop: Site, private: Site
) -> None:
    args = ["collect", shop.url("/"), "--episodes", "2", "--steps", "3", "--seed", "1"]
    result = CliRunner().invoke(app, [*args, "--database-url", pg_url])
    assert result.exit_code == 0, result.output
    run, transitions = run_and_transitions(pg_url, result.stdout.strip().splitlines()[-1])
    assert private.requests == []
    assert all(
        f":{private.port}" not in t.url_after and "Secret" not in t.observation_after for t in transitions
    )
    refused = run.stats["refused"]
    # The page offers one link; each click on it is refused once and fails its step.
    assert refused == run.stats["failed"] >= 1
    assert run.stats["refused_hosts"] == {f"127.0.0.1:{private.port}": refused}
    output = " ".join(result.output.split())
    assert f"{run.stats['failed']} failed actions, {refused} refused requests" in output
    assert f"127.0.0.1:{private.port} ({refused})" in output


def test_collect_from_a_start_url_that_redirects_off_the_allowlist_fails_and_says_why(
    pg_url: str, shop: Site, private: Site
) -> None:
    args = ["collect", shop.url("/away"), "--episodes", "1", "--steps", "2", "--database-url", pg_url]
    result = CliRunner().invoke(app, args)
    output = " ".join(result.output.split())
    assert result.exit_code == 1, result.output
    assert re.search(
        rf"collection failed: start url {re.escape(shop.url('/away'))}: navigation to "
        rf"{re.escape(private.url('/secret'))} .*refused: host 127.0.0.1:{private.port} is not in the "
        r"allowlist \(allow the host with --allow-host\)",
        output,
    ), output
    run, transitions = run_and_transitions(pg_url)
    assert run.status == "failed" and run.stats["refused"] == 1 and transitions == []
    assert private.requests == []
