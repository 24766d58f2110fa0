"""An export that the database cuts short says so, on the test's own PostgreSQL.

The export streams (its 200 is sent before the rows are read), so a database that dies midway
cannot turn into an error status any more: the stream ends with one ``export_cut`` line naming
the failure, which ``websynth export`` turns into a failed export (no file) instead of a short
file or "API unreachable".
"""

from __future__ import annotations

import json

from sqlalchemy import insert

from cli.client import export_cut
from common.db import make_engine, session_factory, transaction
from services.search.jobs import Job, JobQueries, Trajectory
from tests.faults.infra import OwnPostgres


def test_an_export_cut_by_a_database_failure_ends_with_a_line_that_says_so(own_postgres: OwnPostgres) -> None:
    engine = make_engine(own_postgres.url)
    sessions = session_factory(engine)
    with transaction(sessions) as s:
        job = Job(objective="o", start_observation="[1] RootWebArea 'x'", status="succeeded")
        s.add(job)

    def steps(i: int) -> list[dict]:
        chat = [{"role": "user", "content": f"page {i} " * 50}, {"role": "assistant", "content": "click [1]"}]
        return [{"messages": chat, "node_id": 1, "action": "click [1]"}]

    rows = [
        {"job_id": job.id, "ordinal": i, "kind": "valuable", "node_path": [0, 1], "messages": steps(i)}
        for i in range(3000)
    ]
    with transaction(sessions) as s:
        s.execute(insert(Trajectory), rows)

    lines = JobQueries(sessions).export_lines(job_id=job.id)
    first = next(lines)
    assert "messages" in json.loads(first)
    own_postgres.stop()  # mid-stream: the rest is not read yet
    rest = list(lines)
    own_postgres.start()
    engine.dispose()

    *records, last = rest
    assert len(records) + 1 < 3000  # cut short, and not silently
    marker = json.loads(last)
    assert marker["kind"] == "export_cut" and "the database failed" in marker["error"]
    assert f"after {len(records) + 1} records" in marker["error"]
    assert export_cut(last) == marker["error"]
    assert export_cut(first) is None
