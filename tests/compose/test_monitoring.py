"""The monitoring profile (Flower, Prometheus, Grafana) and the files in deploy/ it mounts.

Nothing here runs Prometheus or Grafana (no Docker engine on these machines): the compose file is
resolved by the real compose parser, the configuration files are parsed, and each name one of
them refers to (a scrape target, a mounted path, a data source) is checked against what exists.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import yaml

from tests.compose.test_compose import ROOT, project, run_config  # noqa: F401 (project: a fixture)

DEPLOY = ROOT / "deploy"
DASHBOARD = DEPLOY / "grafana" / "dashboards" / "websynthesis.json"


@pytest.fixture()
def services(project: Path) -> dict:  # noqa: F811
    done = run_config(project, "--profile", "cpu", "--profile", "gpu", "--profile", "monitoring")
    assert done.returncode == 0, done.stderr
    return yaml.safe_load(done.stdout)["services"]


def listening_port(name: str, spec: dict) -> int:
    """The port a service listens on inside the compose network."""
    env = spec.get("environment") or {}
    if name == "search":
        return int(env["WEBSYNTH_SEARCH__PORT"])
    if "SERVICE_PORT" in env:
        return int(env["SERVICE_PORT"])
    command = spec["command"] if isinstance(spec["command"], str) else " ".join(spec["command"])
    return int(re.search(r"--port[= ](\d+)", command)[1])


def test_prometheus_scrapes_every_service_that_serves_metrics_on_its_port(services: dict) -> None:
    config = yaml.safe_load((DEPLOY / "prometheus" / "prometheus.yml").read_text())
    targets = {
        job["job_name"]: target
        for job in config["scrape_configs"]
        for static in job["static_configs"]
        for target in static["targets"]
    }
    assert set(targets) == {"search", "policy", "world_model", "reward", "local_llm", "vllm", "flower"}
    for job, target in targets.items():
        host, port = target.rsplit(":", 1)
        assert host in services, f"{job} scrapes {host}, which is no compose service"
        assert int(port) == listening_port(host, services[host]), job


def test_prometheus_reads_flowers_password_from_the_file_its_command_writes(
    services: dict,
    project: Path,  # noqa: F811
) -> None:
    config = yaml.safe_load((DEPLOY / "prometheus" / "prometheus.yml").read_text())
    flower_job = next(j for j in config["scrape_configs"] if j["job_name"] == "flower")
    prometheus = services["prometheus"]
    command = " ".join(prometheus["command"])
    assert f'> {flower_job["basic_auth"]["password_file"]} &&' in command
    user, password = services["flower"]["environment"]["FLOWER_BASIC_AUTH"].split(":", 1)
    assert prometheus["environment"]["FLOWER_PASSWORD"] == password
    assert flower_job["basic_auth"]["username"] == user
    assert "--config.file=/etc/prometheus/prometheus.yml" in command
    mounts = {v.split(":")[1]: v.split(":")[0] for v in _volumes(prometheus)}
    source = Path(mounts["/etc/prometheus/prometheus.yml"])
    assert source.relative_to(project) == Path("deploy/prometheus/prometheus.yml")


def _volumes(spec: dict) -> list[str]:
    """Volumes as source:target strings whatever form the parser gives them in."""
    out = []
    for volume in spec.get("volumes", []):
        if isinstance(volume, str):
            out.append(volume)
        else:
            out.append(f"{volume.get('source')}:{volume['target']}")
    return out


def test_grafana_is_provisioned_with_prometheus_and_the_dashboard(services: dict, project: Path) -> None:  # noqa: F811
    grafana = services["grafana"]
    mounts = {target: source for source, target, *_ in (v.split(":") for v in _volumes(grafana))}
    provisioning = Path(mounts["/etc/grafana/provisioning"])
    dashboards = Path(mounts["/var/lib/grafana/dashboards"])
    # the parser resolves ./deploy against the project folder; the files themselves are the repository's
    assert provisioning.relative_to(project) == Path("deploy/grafana/provisioning")
    assert dashboards.relative_to(project) == Path("deploy/grafana/dashboards")
    source = yaml.safe_load((DEPLOY / "grafana/provisioning/datasources/prometheus.yml").read_text())
    (datasource,) = source["datasources"]
    assert datasource["type"] == "prometheus"
    assert datasource["url"] == f"http://prometheus:{9090}" and "prometheus" in services
    provider = yaml.safe_load((DEPLOY / "grafana/provisioning/dashboards/websynthesis.yml").read_text())
    assert provider["providers"][0]["options"]["path"] == "/var/lib/grafana/dashboards"
    assert grafana["depends_on"]["prometheus"]["condition"] == "service_healthy"
    assert grafana["environment"]["GF_USERS_ALLOW_SIGN_UP"] == "false"


def test_flower_watches_the_jobs_broker_behind_a_password(services: dict) -> None:
    flower = services["flower"]
    assert flower["profiles"] == ["monitoring"]
    broker = services["worker"]["environment"]["WEBSYNTH_BROKER_URL"]
    assert flower["environment"]["CELERY_BROKER_URL"] == broker
    user, password = flower["environment"]["FLOWER_BASIC_AUTH"].split(":", 1)
    assert user and re.fullmatch(r"[0-9a-f]{48}", password)
    assert flower["depends_on"]["rabbitmq"]["condition"] == "service_healthy"


def test_the_dashboard_is_a_grafana_dashboard_over_the_datasource_variable() -> None:
    dashboard = json.loads(DASHBOARD.read_text())
    assert dashboard["uid"] == "websynthesis" and dashboard["schemaVersion"] >= 36
    (variable,) = dashboard["templating"]["list"]
    assert (variable["type"], variable["query"]) == ("datasource", "prometheus")
    panels = dashboard["panels"]
    assert len({p["id"] for p in panels}) == len(panels)
    charts = [p for p in panels if p["type"] != "row"]
    assert len(charts) > 15
    for panel in charts:
        assert panel["datasource"]["uid"] == "${datasource}", panel["title"]
        assert panel["targets"] and all(t["expr"].strip() for t in panel["targets"]), panel["title"]
        grid = panel["gridPos"]
        assert grid["x"] + grid["w"] <= 24, panel["title"]
    # no two panels overlap on the 24-column grid
    cells = set()
    for panel in panels:
        g = panel["gridPos"]
        for x in range(g["x"], g["x"] + g["w"]):
            for y in range(g["y"], g["y"] + g["h"]):
                assert (x, y) not in cells, panel["title"]
                cells.add((x, y))
