"""``websynth collect`` into a database that does not exist: one line and exit code 2, no traceback.

Found by following the README: the command printed SQLAlchemy's whole traceback instead.
"""

from __future__ import annotations

import uuid

import pytest
from typer.testing import CliRunner

from cli.main import app

pytestmark = pytest.mark.browser


def test_collect_into_a_missing_database_says_which_and_what_to_do() -> None:
    name = f"websynth_test_absent_{uuid.uuid4().hex[:10]}"
    url = f"postgresql+psycopg://postgres@127.0.0.1:5432/{name}"
    result = CliRunner().invoke(app, ["collect", "--example-site", "--episodes", "1", "--database-url", url])
    text = " ".join(result.output.split())
    assert result.exit_code == 2, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    assert f"cannot use the database {url}" in text and f'database "{name}" does not exist' in text
    assert "Traceback" not in text
