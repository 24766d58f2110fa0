"""Every service's /metrics in the names people already query, and the Grafana dashboard against them.

The apps are the real ones (the three model services over the example site's scripted backends,
the search API over a migrated SQLite database, the local OpenAI-compatible server over a scripted
backend), each asked a few real requests and then scraped; the dashboard's PromQL may use only
series one of them exports or Flower exports (Flower is not installed here: its names are pinned
from its source, ``flower/events.py`` of Flower 2.0).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families

from common.db.migrate import upgrade
from common.llm.scripted import ScriptedBackend
from common.llm.transformers_backend import DecodeStats
from common.settings import PolicySettings, RewardSettings, Settings, WorldModelSettings
from example_site import load_site, scripted
from services.app import create_app as service_app
from services.openai_compat.admission import Admission
from services.openai_compat.app import create_app as openai_app
from services.openai_compat.metrics import ServerMetrics
from services.policy.role import Policy
from services.reward.role import Reward
from services.search.api import create_app as search_app
from services.world_model.role import WorldModel

ROOT = Path(__file__).resolve().parents[2]
DASHBOARD = ROOT / "deploy" / "grafana" / "dashboards" / "websynthesis.json"
# Flower 2.0's series (flower/events.py: PrometheusMetrics) and their labels
FLOWER = {
    "flower_events": {"worker", "type", "task"},
    "flower_task_runtime_seconds": {"worker", "task"},
    "flower_task_prefetch_time_seconds": {"worker", "task"},
    "flower_worker_prefetched_tasks": {"worker", "task"},
    "flower_worker_online": {"worker"},
    "flower_worker_number_of_currently_executing_tasks": {"worker"},
}
TARGET_LABELS = {"job", "instance"}  # Prometheus adds them to every scraped series
PREFIXES = ("websynth_", "http_", "process_", "python_", "flower_")
SUFFIXES = ("_total", "_bucket", "_count", "_sum", "_created")
PROMQL = {"sum", "rate", "increase", "by", "without", "histogram_quantile", "on", "ignoring", "le"}


def families(text: str) -> dict[str, set[str]]:
    """Metric family name -> the label names its samples carry."""
    out: dict[str, set[str]] = {}
    for family in text_string_to_metric_families(text):
        labels = out.setdefault(family.name, set())
        for sample in family.samples:
            labels.update(k for k in sample.labels if k != "le")
    return out


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, set[str]]]:
    """Each service's families after a few requests, good and bad."""
    site = load_site()
    page = site.page(site.task.start_url)
    settings = {"policy": PolicySettings(), "world_model": WorldModelSettings(), "reward": RewardSettings()}
    objects = {
        "policy": Policy(ScriptedBackend(scripted.policy), settings["policy"]),
        "world_model": WorldModel(ScriptedBackend(scripted.world_model), settings["world_model"]),
        "reward": Reward(ScriptedBackend(scripted.reward), settings["reward"]),
    }
    verbs = {"policy": "propose", "world_model": "predict", "reward": "score"}
    out: dict[str, dict[str, set[str]]] = {}
    request = {"objective": site.task.intent, "observation": page.text, "url": page.url, "k": 3}
    for role, obj in objects.items():
        with TestClient(service_app(role, obj, settings[role])) as client:
            if role == "policy":
                assert client.post("/v1/propose", json=request).status_code == 200
            assert client.post(f"/v1/{verbs[role]}", json={}).status_code == 422  # an error by kind
            out[role] = families(client.get("/metrics").text)
    # a policy whose model never writes an action: its unusable replies are counted by kind
    babbling = Policy(ScriptedBackend(["I am not sure what to do."]), settings["policy"])
    with TestClient(service_app("policy", babbling, settings["policy"])) as client:
        assert client.post("/v1/propose", json=request).json()["shortfall"]["malformed"] > 0
        for name, labels in families(client.get("/metrics").text).items():
            out["policy"].setdefault(name, set()).update(labels)
    url = f"sqlite:///{tmp_path_factory.mktemp('metrics') / 'jobs.db'}"
    upgrade(url)
    with TestClient(search_app(Settings(_env_file=None, database_url=url))) as client:
        assert client.get("/v1/jobs").status_code == 200
        out["search"] = families(client.get("/metrics").text)
    backend = ScriptedBackend(["Hello there."], model="tiny")
    with TestClient(openai_app(backend, "tiny")) as client:
        chat = {"model": "tiny", "messages": [{"role": "user", "content": "hi"}], "max_tokens": 4}
        assert client.post("/v1/chat/completions", json=chat).status_code == 200
        out["local_llm"] = families(client.get("/metrics").text)
    # the decode counters come from a backend that keeps DecodeStats (the transformers backend)
    with_stats = ServerMetrics(Admission(1, 1), lambda: type("Loaded", (), {"stats": DecodeStats()})())
    for name, labels in families(with_stats.render().decode()).items():
        out["local_llm"].setdefault(name, set()).update(labels)
    return out


def test_every_service_answers_the_usual_http_series_and_its_process(exported) -> None:
    for service, found in exported.items():
        assert found["http_requests"] == {"method", "handler", "status"}, service
        assert found["http_request_duration_seconds"] == {"method", "handler"}, service
        for name in ("process_resident_memory_bytes", "process_cpu_seconds", "python_info"):
            assert name in found, (service, name)
    handlers = exported["policy"]["http_requests"]
    assert handlers  # labelled by the route template, e.g. /v1/propose (checked in test_app)


def test_what_the_issue_asks_for_is_exported(exported) -> None:
    merged: dict[str, set[str]] = {}
    for found in exported.values():
        for name, labels in found.items():
            merged.setdefault(name, set()).update(labels)
    assert merged["websynth_errors"] >= {"role", "kind"}  # errors by kind
    assert merged["websynth_prompt_tokens"] >= {"role"} and merged["websynth_completion_tokens"] >= {"role"}
    assert merged["websynth_page_cache_lookups"] == {"result"}  # cache hits
    assert merged["websynth_jobs"] == {"status"}  # jobs by status
    assert "websynth_search_iterations" in merged  # rate() of it: iterations per second
    assert "websynth_database_up" in merged


def _series(expr: str) -> list[str]:
    names = re.findall(r"[a-zA-Z_:][a-zA-Z0-9_:]*", re.sub(r'"[^"]*"', "", expr))
    return [n for n in names if n.startswith(PREFIXES)]


def _family(name: str, known: dict[str, set[str]]) -> str:
    if name in known:
        return name
    for suffix in SUFFIXES:
        if name.endswith(suffix) and name[: -len(suffix)] in known:
            return name[: -len(suffix)]
    raise AssertionError(f"the dashboard queries {name}, which no service exports")


def test_the_dashboard_queries_only_series_and_labels_that_exist(exported) -> None:
    known: dict[str, set[str]] = dict(FLOWER)
    for found in exported.values():
        for name, labels in found.items():
            known.setdefault(name, set()).update(labels)
    dashboard = json.loads(DASHBOARD.read_text())
    exprs = [t["expr"] for p in dashboard["panels"] for t in p.get("targets", [])]
    used = set()
    for expr in exprs:
        series = [_family(name, known) for name in _series(expr)]
        assert series, expr
        used.update(series)
        labels = set().union(*(known[s] for s in series)) | TARGET_LABELS
        selected = re.findall(r"([a-z_]+)\s*=~?\s*\"", expr)
        grouped = [x.strip() for group in re.findall(r"by \(([^)]*)\)", expr) for x in group.split(",")]
        for label in [*selected, *grouped]:
            assert label in labels or label == "le", f"{expr}: no series has the label {label}"
    # the panels cover every service's series the issue names
    assert {
        "http_requests", "http_request_duration_seconds", "websynth_errors", "websynth_prompt_tokens",
        "websynth_page_cache_lookups", "websynth_jobs", "websynth_search_iterations", "flower_events",
    } <= used  # fmt: skip
