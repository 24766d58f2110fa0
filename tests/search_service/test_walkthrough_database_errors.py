"""A database that does not exist or was never migrated is one clear message, never a traceback or a 500.

Found by following the README: ``websynth db upgrade`` against a database not yet created printed
a long SQLAlchemy traceback, and the search API over a missing or un-migrated database answered
500 "internal error (OperationalError)" although its OpenAPI page promises 503.
"""

from __future__ import annotations

import subprocess
import uuid

from fastapi.testclient import TestClient

from common.settings import Settings
from services.search.api import create_app
from tests.search_service.test_cli import CLI, ROOT, env_for

ADMIN = "postgresql+psycopg://postgres@127.0.0.1:5432"
PAGE = "Tab 0 (current): X\n\n[1] RootWebArea 'X' focused: True\n\t[2] link 'Home'"


def _missing_db_url() -> str:
    return f"{ADMIN}/websynth_test_absent_{uuid.uuid4().hex[:10]}"


def test_db_upgrade_of_a_missing_database_names_it_and_what_to_do() -> None:
    url = _missing_db_url()
    done = subprocess.run([*CLI, "db", "upgrade", "--url", url], cwd=ROOT, env=env_for(url),
                          capture_output=True, text=True, timeout=60, check=False)  # fmt: skip
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    name = url.rsplit("/", 1)[1]
    assert f"cannot use the database {url}" in done.stderr
    assert f'database "{name}" does not exist' in done.stderr
    assert "createdb" in done.stderr


def _api(url: str) -> TestClient:
    return TestClient(create_app(Settings(_env_file=None, database_url=url, search={"queue": "unused"})))


def test_the_api_over_a_missing_database_answers_503_with_the_reason() -> None:
    url = _missing_db_url()
    with _api(url) as client:
        listed = client.get("/v1/jobs")
        submitted = client.post(
            "/v1/jobs", json={"objective": "o", "observation": PAGE, "start_url": "http://x/"}
        )
    for answer in (listed, submitted):
        assert answer.status_code == 503, answer.text
        assert answer.json()["kind"] == "unavailable"
        assert f"cannot use the database {url}" in answer.json()["detail"]


def test_the_api_over_an_unmigrated_database_says_to_run_db_upgrade(empty_pg_url: str) -> None:
    with _api(empty_pg_url) as client:
        answer = client.get("/v1/jobs/some-id")
    assert answer.status_code == 503, answer.text
    assert "has no WebSynthesis tables: run `websynth db upgrade`" in answer.json()["detail"]
