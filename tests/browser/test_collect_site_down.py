"""``websynth collect`` of a site that is not up adds what to check to Chromium's net:: error.

Found by following the README: the message was Chromium's bare "net::ERR_CONNECTION_REFUSED".
"""

from __future__ import annotations

import socket

import pytest
from typer.testing import CliRunner

from cli.main import app

pytestmark = pytest.mark.browser


def test_a_site_that_is_down_gets_a_hint_to_check_it(pg_url: str) -> None:
    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        url = f"http://127.0.0.1:{sock.getsockname()[1]}/"
    args = ["collect", url, "--episodes", "1", "--steps", "1", "--database-url", pg_url]
    result = CliRunner().invoke(app, args)
    text = " ".join(result.output.split())
    assert result.exit_code == 1
    assert "net::ERR_CONNECTION_REFUSED" in text
    assert "is the site up, and reachable from this machine?" in text
