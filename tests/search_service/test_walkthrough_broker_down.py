"""Submitting while RabbitMQ is down says where the broker was looked for and what to check.

Found by following the README: the 503 said only "could not be queued ...: [Errno 111] Connection
refused", naming neither the broker nor the setting.
"""

from __future__ import annotations

from fastapi.testclient import TestClient

from common.settings import Settings
from services.search.api import create_app
from tests.search_service.scripted_site import Site
from tests.search_service.test_api import job_body


def test_a_down_broker_is_named_without_its_password_with_the_setting(pg_url: str, site: Site) -> None:
    settings = Settings(_env_file=None, database_url=pg_url, broker_url="amqp://guest:s3cret@127.0.0.1:1//")
    with TestClient(create_app(settings)) as client:
        answer = client.post("/v1/jobs", json=job_body(site))
    assert answer.status_code == 503
    detail = answer.json()["detail"]
    assert "the broker at amqp://guest:**@127.0.0.1:1// did not take them" in detail
    assert "s3cret" not in detail
    assert "WEBSYNTH_BROKER_URL" in detail and "submit again" in detail
