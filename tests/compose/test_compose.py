"""docker-compose.yml, read by a real compose parser (Debian's docker-compose ``config``).

``config`` validates the file against the compose schema, interpolates ``.env`` and resolves
profiles and anchors; the assertions then check what a stack that runs for days needs:
healthchecks on everything the search waits for, a scalable worker, the GPU reservation; and what
it must not do: start with an empty password, hand a secret to a container that does not use it,
or publish the API beyond the host's loopback unless told to.
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest
import typer.main
import yaml
from fastapi.testclient import TestClient

from cli.main import app
from common.settings import Settings
from services.search.api import create_app

ROOT = Path(__file__).resolve().parents[2]
APP_SERVICES = ("migrate", "search", "worker", "eval-worker", "policy", "world-model", "reward", "local-llm")
MODEL_SERVICES = ("policy", "world-model", "reward")
# the secrets the documented set-up command generates, and who may hold each
GENERATED = {
    "POSTGRES_PASSWORD": {"postgres", "migrate", "search", "worker", "eval-worker"},
    "RABBITMQ_DEFAULT_PASS": {"rabbitmq", "search", "worker", "eval-worker", "flower"},
    "REDIS_PASSWORD": {"redis", "search", "worker"},
    "WEBSYNTH_SEARCH__AUTH_TOKEN": {"search"},
    "FLOWER_PASSWORD": {"flower", "prometheus"},  # prometheus scrapes Flower's /metrics with it
    "GRAFANA_ADMIN_PASSWORD": {"grafana"},
}
PROFILES = ("--profile", "gpu", "--profile", "cpu", "--profile", "monitoring")
MONITORING = ("flower", "prometheus", "grafana")
# optional secrets (commented out in .env.example): a model service's token and API key; the
# evaluation worker may ask the policy service
OPTIONAL = {
    f"WEBSYNTH_{section}__{name}": {role, "worker"} if name == "AUTH_TOKEN" else {role}
    for role, section in zip(MODEL_SERVICES, ("POLICY", "WORLD_MODEL", "REWARD"), strict=True)
    for name in ("AUTH_TOKEN", "LLM__API_KEY")
}
OPTIONAL["WEBSYNTH_POLICY__AUTH_TOKEN"] |= {"eval-worker"}
SECRET_NAME = re.compile(r"PASSWORD|_PASS$|TOKEN$|API_KEY$|SECRET")


def compose_binary() -> str:
    found = shutil.which("docker-compose")
    if found is None:
        pytest.fail(
            "docker-compose not found: install Debian's package (apt-get install -y docker-compose); "
            "`./websynth test` does this on a fresh machine"
        )
    return found


def run_config(project: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [
            compose_binary(),
            "--project-directory",
            str(project),
            "-f",
            str(project / "docker-compose.yml"),
            *args,
            "config",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def setup_command() -> str:
    """The set-up command at the top of .env.example, as a user would paste it."""
    lines = (ROOT / ".env.example").read_text().splitlines()
    start = lines.index("#   cp .env.example .env")
    block = []
    for line in lines[start:]:
        if not line.startswith("#  "):
            break
        block.append(line[4:])
    return "\n".join(block)


def read_env(path: Path) -> dict[str, str]:
    return dict(re.findall(r"^([A-Z][A-Z0-9_]*)=(.*)$", path.read_text(), re.MULTILINE))


@pytest.fixture()
def project(tmp_path: Path) -> Path:
    """The compose file and .env set up as .env.example tells a user to (secrets generated)."""
    shutil.copy(ROOT / "docker-compose.yml", tmp_path / "docker-compose.yml")
    shutil.copy(ROOT / ".env.example", tmp_path / ".env.example")
    done = subprocess.run(
        ["bash", "-c", setup_command()], cwd=tmp_path, capture_output=True, text=True, timeout=60, check=False
    )
    assert done.returncode == 0, done.stderr
    return tmp_path


@pytest.fixture()
def resolved(project: Path) -> dict:
    done = run_config(project, *PROFILES)
    assert done.returncode == 0, done.stderr
    return yaml.safe_load(done.stdout)


@pytest.fixture(scope="module")
def raw() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_the_parser_rejects_a_broken_file(project: Path) -> None:
    """The parser is a real validator: the same file with one misspelt key fails."""
    text = (project / "docker-compose.yml").read_text()
    (project / "docker-compose.yml").write_text(text.replace("healthcheck:", "healthchek:", 1))
    done = run_config(project)
    assert done.returncode != 0
    assert "healthchek" in done.stderr


def test_every_service_the_search_needs_is_there_with_a_healthcheck(resolved: dict) -> None:
    services = resolved["services"]
    needed = ("postgres", "redis", "rabbitmq", "search", *MODEL_SERVICES, "vllm", "local-llm", *MONITORING)
    for name in needed:
        assert name in services, name
        assert services[name].get("healthcheck", {}).get("test"), f"{name} has no healthcheck"
    assert "worker" in services and "migrate" in services


def test_depends_on_waits_for_health_and_for_the_migration(resolved: dict) -> None:
    services = resolved["services"]
    for name, service in services.items():
        for target, spec in service.get("depends_on", {}).items():
            assert target in services, f"{name} depends on unknown {target}"
            if spec["condition"] == "service_healthy":
                assert services[target].get("healthcheck"), (
                    f"{name} waits for {target}, which has no healthcheck"
                )
    for name in ("search", "worker"):
        deps = services[name]["depends_on"]
        assert deps["migrate"]["condition"] == "service_completed_successfully"
        assert deps["postgres"]["condition"] == deps["rabbitmq"]["condition"] == "service_healthy"
    assert services["migrate"]["depends_on"]["postgres"]["condition"] == "service_healthy"
    assert services["migrate"]["restart"] == "no"
    assert services["migrate"]["command"] == ["websynth", "db", "upgrade"]
    for role in MODEL_SERVICES:
        assert services["worker"]["depends_on"][role]["condition"] == "service_healthy"


def test_the_worker_can_scale(resolved: dict) -> None:
    worker = resolved["services"]["worker"]
    assert "container_name" not in worker
    assert "ports" not in worker
    assert worker["command"][:2] == ["websynth", "worker"]


def test_evaluation_workers_scale_apart_from_the_search_workers(resolved: dict, project: Path) -> None:
    """Their own service, image (Chromium inside) and queue, so `--scale eval-worker=N` is independent."""
    evaluator, worker = resolved["services"]["eval-worker"], resolved["services"]["worker"]
    assert "container_name" not in evaluator and "ports" not in evaluator
    assert evaluator["command"][:3] == ["websynth", "eval", "worker"]
    assert evaluator["build"]["target"] == "eval"
    assert evaluator["depends_on"]["migrate"]["condition"] == "service_completed_successfully"
    settings = Settings(_env_file=project / ".env")
    assert settings.eval.queue != settings.search.queue
    assert "FROM local AS eval" in (ROOT / "Dockerfile").read_text()
    assert worker["command"][:2] == ["websynth", "worker"]


def test_the_gpu_profile_reserves_a_gpu_for_vllm_with_the_adapters(resolved: dict, raw: dict) -> None:
    vllm = resolved["services"]["vllm"]
    assert vllm["profiles"] == ["gpu"]
    devices = vllm["deploy"]["resources"]["reservations"]["devices"]
    assert any(d["driver"] == "nvidia" and "gpu" in d["capabilities"] for d in devices)
    command = vllm["command"]
    assert "--enable-lora" in command
    modules = command.split("--lora-modules", 1)[1].split("--", 1)[0].split()
    assert {m.split("=", 1)[0] for m in modules} == {"policy", "world_model", "reward"}
    assert vllm.get("ipc") == "host"
    # the profile-less stack runs no model server; the cpu profile swaps in the local one
    assert "profiles" not in raw["services"]["policy"]
    assert resolved["services"]["local-llm"]["profiles"] == ["cpu"]


def test_both_model_servers_answer_as_llm_which_the_roles_call(resolved: dict) -> None:
    services = resolved["services"]
    for server in ("vllm", "local-llm"):
        assert "llm" in services[server]["networks"]["default"]["aliases"]
    for role, section in zip(MODEL_SERVICES, ("POLICY", "WORLD_MODEL", "REWARD"), strict=True):
        env = services[role]["environment"]
        assert env[f"WEBSYNTH_{section}__LLM__BASE_URL"] == "http://llm:8000/v1"
        assert env[f"WEBSYNTH_{section}__URL"] == f"http://{role}:{env['SERVICE_PORT']}"
        assert env[f"WEBSYNTH_{section}__PORT"] == env["SERVICE_PORT"]


def test_the_setup_command_generates_every_secret_once(project: Path) -> None:
    env = read_env(project / ".env")
    values = [env[name] for name in GENERATED]
    assert all(re.fullmatch(r"[0-9a-f]{48}", v) for v in values), values
    assert len(set(values)) == len(values)
    assert not (project / ".env.bak").exists()
    readme = (ROOT / "README.md").read_text()
    assert all(line.strip() in readme for line in setup_command().splitlines()), "README's set-up differs"


@pytest.mark.parametrize("name", sorted(GENERATED))
def test_compose_refuses_to_start_without_each_secret(project: Path, name: str) -> None:
    """No default passwords: an empty one (as in .env.example) stops compose, naming it."""
    env = (project / ".env").read_text()
    (project / ".env").write_text(re.sub(rf"^{name}=.*$", f"{name}=", env, flags=re.MULTILINE))
    done = run_config(project)
    assert done.returncode != 0
    assert f"set {name} in .env" in done.stderr


def test_env_example_itself_holds_no_password_or_token() -> None:
    env = read_env(ROOT / ".env.example")
    assert {name: env[name] for name in env if SECRET_NAME.search(name) and env[name]} == {}
    assert "change-me" not in (ROOT / ".env.example").read_text()


def test_every_secret_in_env_example_has_its_containers_named_here() -> None:
    """A secret added to .env.example needs a line in GENERATED or OPTIONAL (and in the compose
    file, for the containers that use it): it must not ride along with the shared settings."""
    text = (ROOT / ".env.example").read_text()
    named = set(re.findall(r"^(?:# )?([A-Z][A-Z0-9_]*)=", text, re.MULTILINE))
    assert {name for name in named if SECRET_NAME.search(name)} == set(GENERATED) | set(OPTIONAL)


def test_no_container_reads_the_env_file_whole(raw: dict) -> None:
    for name, service in {**raw["services"], "x-app": raw["x-app"]}.items():
        assert "env_file" not in service, f"{name} reads an env_file: every variable in it reaches it"


def test_each_secret_reaches_only_the_containers_that_use_it(project: Path) -> None:
    """Every secret, set to a value of its own, is searched for in each resolved service."""
    with (project / ".env").open("a") as env:
        for name in OPTIONAL:
            env.write(f"{name}=secret-{name.lower().replace('_', '-')}\n")
    done = run_config(project, *PROFILES)
    assert done.returncode == 0, done.stderr
    services = yaml.safe_load(done.stdout)["services"]
    values = read_env(project / ".env")
    for name, allowed in {**GENERATED, **OPTIONAL}.items():
        holders = {svc for svc, spec in services.items() if values[name] in yaml.safe_dump(spec)}
        assert holders == allowed, f"{name} reaches {sorted(holders)}, not {sorted(allowed)}"


def test_the_urls_with_passwords_are_built_for_the_containers_that_connect(
    project: Path, resolved: dict
) -> None:
    env = read_env(project / ".env")
    user, db = env["POSTGRES_USER"], env["POSTGRES_DB"]
    for name in ("migrate", "search", "worker"):
        environment = resolved["services"][name]["environment"]
        assert environment["WEBSYNTH_DATABASE_URL"] == (
            f"postgresql+psycopg://{user}:{env['POSTGRES_PASSWORD']}@postgres:5432/{db}"
        )
    for name in ("search", "worker"):
        environment = resolved["services"][name]["environment"]
        assert environment["WEBSYNTH_BROKER_URL"] == (
            f"amqp://{env['RABBITMQ_DEFAULT_USER']}:{env['RABBITMQ_DEFAULT_PASS']}@rabbitmq:5672//"
        )
        assert environment["WEBSYNTH_REDIS_URL"] == f"redis://:{env['REDIS_PASSWORD']}@redis:6379/0"
    redis = resolved["services"]["redis"]
    assert redis["command"][:3] == ["redis-server", "--requirepass", env["REDIS_PASSWORD"]]
    assert redis["environment"]["REDISCLI_AUTH"] == env["REDIS_PASSWORD"]  # its healthcheck's redis-cli


def test_only_the_search_api_is_published_and_on_loopback_unless_told(project: Path, resolved: dict) -> None:
    published = {name: spec["ports"] for name, spec in resolved["services"].items() if spec.get("ports")}
    assert sorted(published) == ["flower", "grafana", "search"]  # the last two: monitoring profile
    assert [str(p) for p in published["search"]] == ["127.0.0.1:8100:8100/tcp"]
    assert [str(p) for p in published["flower"]] == ["127.0.0.1:5555:5555/tcp"]
    assert [str(p) for p in published["grafana"]] == ["127.0.0.1:3000:3000/tcp"]
    with (project / ".env").open("a") as env:
        env.write("SEARCH_BIND=0.0.0.0\n")
    done = run_config(project)
    assert done.returncode == 0, done.stderr
    assert [str(p) for p in yaml.safe_load(done.stdout)["services"]["search"]["ports"]] == [
        "0.0.0.0:8100:8100/tcp"
    ]


def test_what_env_example_says_an_empty_token_does_is_what_the_api_does(tmp_path: Path) -> None:
    """.env.example: an empty token locks every /v1 route; a token left out means no auth."""
    text = " ".join(line.lstrip("# ") for line in (ROOT / ".env.example").read_text().splitlines())
    assert (
        'an empty value is not "no auth", it is a token no request can match, so every /v1 route answers 401'
        in text
    )
    (tmp_path / ".env").write_text("WEBSYNTH_SEARCH__AUTH_TOKEN=\n")
    empty = Settings(_env_file=tmp_path / ".env", database_url="sqlite://")
    assert empty.search.auth_token == ""
    unset = Settings(_env_file=None, database_url="sqlite://")
    assert unset.search.auth_token is None
    for settings, locked in ((empty, True), (unset, False)):
        with TestClient(create_app(settings)) as client:
            for headers in ({}, {"Authorization": "Bearer "}, {"Authorization": "Bearer anything"}):
                status = client.get("/v1/jobs", headers=headers).status_code
                assert (status == 401) is locked, (settings.search.auth_token, headers, status)
            assert client.get("/openapi.json").status_code == 200


def test_every_setting_in_env_example_reaches_the_containers(raw: dict) -> None:
    """A WEBSYNTH_* setting reaches a container only through x-settings (or as a named secret)."""
    example = (ROOT / ".env.example").read_text()
    named = set(re.findall(r"^(?:# )?(WEBSYNTH_[A-Z0-9_]+)=", example, re.MULTILINE))  # commented ones too
    assert set(raw["x-settings"]) == {name for name in named if not SECRET_NAME.search(name)}
    assert all(value is None for value in raw["x-settings"].values())  # taken from .env, never fixed here
    assert not any(SECRET_NAME.search(name) for name in raw["x-settings"])
    for name in APP_SERVICES:
        assert raw["services"][name]["environment"] is raw["x-settings"] or all(
            key in raw["services"][name]["environment"] for key in raw["x-settings"]
        ), f"{name} lacks the shared settings"
    compose_text = (ROOT / "docker-compose.yml").read_text()
    example = (ROOT / ".env.example").read_text()
    documented = set(re.findall(r"^([A-Z][A-Z0-9_]*)=", example, re.MULTILINE))
    used = set(re.findall(r"\$\{([A-Z][A-Z0-9_]*)", compose_text))
    assert used - documented == set(), "compose variables missing from .env.example"


def _field_exists(model: type, path: list[str]) -> bool:
    field = model.model_fields.get(path[0])
    if field is None:
        return False
    if len(path) == 1:
        return True
    return hasattr(field.annotation, "model_fields") and _field_exists(field.annotation, path[1:])


def test_every_websynth_variable_names_a_real_setting(project: Path) -> None:
    """Settings ignore unknown variables, so a misspelt one would silently do nothing."""
    text = (project / ".env").read_text()
    names = re.findall(r"^(?:# )?WEBSYNTH_([A-Z0-9_]+)=", text, re.MULTILINE)  # the commented secrets too
    assert len(names) > 40
    unknown = [n for n in names if not _field_exists(Settings, n.lower().split("__"))]
    assert unknown == []
    settings = Settings(_env_file=project / ".env")
    assert settings.policy.llm.backend == "openai"
    assert settings.world_model.client_url() == "http://world-model:8102"


def test_every_command_the_stack_runs_is_a_websynth_command(resolved: dict) -> None:
    """Each service's command resolves to a registered CLI command, and every option it passes exists."""
    cli = typer.main.get_command(app)
    for name in APP_SERVICES:
        command = resolved["services"][name]["command"]
        words = shlex.split(command) if isinstance(command, str) else command
        assert words[0] == "websynth", name
        group = cli
        rest = words[1:]
        while rest and not rest[0].startswith("-"):
            assert hasattr(group, "commands") and rest[0] in group.commands, (
                f"{name}: no `websynth {' '.join(words[1:])}`"
            )
            group = group.commands[rest.pop(0)]
        assert not hasattr(group, "commands"), f"{name}: `{' '.join(words)}` names a group, not a command"
        known = {opt for param in group.params for opt in param.opts}
        passed = {w.split("=", 1)[0] for w in rest if w.startswith("--")}
        assert passed <= known, f"{name}: unknown options {passed - known}"


def test_the_dockerfile_builds_the_project_as_a_non_root_user() -> None:
    text = (ROOT / "Dockerfile").read_text()
    instructions = [
        line.split(None, 1) for line in text.splitlines() if line and not line.startswith(("#", " "))
    ]
    froms = [rest for word, rest in instructions if word == "FROM"]
    assert froms[0].startswith("python:3.11-slim")
    for word, rest in instructions:
        if word == "COPY":
            for source in rest.split()[:-1]:
                assert (ROOT / source).exists(), f"Dockerfile copies {source}, which is not in the repository"
    users = [rest.strip() for word, rest in instructions if word == "USER"]
    assert users and users[-1] not in ("root", "0")
    assert re.search(r"pip install (-e )?\.", text)


def test_rabbitmq_lets_a_job_hold_its_message_longer_than_a_job_may_run(resolved: dict) -> None:
    """With acks_late a job's message stays unacknowledged for the whole run; RabbitMQ's default
    consumer_timeout (30 min) would close the channel and hand a long job to a second worker."""
    env = resolved["services"]["rabbitmq"]["environment"]
    args = env["RABBITMQ_SERVER_ADDITIONAL_ERL_ARGS"].split()
    timeout_ms = int(args[args.index("consumer_timeout") + 1])
    worker_env = resolved["services"]["worker"]["environment"]
    wall_time_s = float(worker_env.get("WEBSYNTH_SEARCH__WALL_TIME_S", Settings().search.wall_time_s))
    assert timeout_ms > wall_time_s * 1000


def test_the_cpu_server_answers_to_each_roles_model_name_from_the_env_file(project: Path) -> None:
    """No hand edits between profiles: the roles ask for their .env model names, the CPU server has them."""
    env_file = project / ".env"
    env_file.write_text(
        env_file.read_text().replace(
            "WEBSYNTH_POLICY__LLM__MODEL=policy", "WEBSYNTH_POLICY__LLM__MODEL=my-policy"
        )
    )
    done = run_config(project, "--profile", "cpu")
    assert done.returncode == 0, done.stderr
    services = yaml.safe_load(done.stdout)["services"]
    command = services["local-llm"]["command"]
    words = shlex.split(command) if isinstance(command, str) else command
    served = {words[words.index("--model") + 1]} | {
        words[i + 1] for i, w in enumerate(words) if w == "--alias"
    }
    asked = {
        services[role]["environment"][f"WEBSYNTH_{section}__LLM__MODEL"]
        for role, section in zip(MODEL_SERVICES, ("POLICY", "WORLD_MODEL", "REWARD"), strict=True)
    }
    assert "my-policy" in asked and asked <= served
    assert "localhost:8000/health'" in " ".join(
        services["local-llm"]["healthcheck"]["test"]
    )  # ready, not live


def test_the_search_api_binds_every_interface_so_the_env_file_gives_it_a_token(resolved: dict) -> None:
    """`websynth serve search` refuses a non-loopback address without a token (unless --insecure)."""
    search = resolved["services"]["search"]
    assert search["environment"]["WEBSYNTH_SEARCH__HOST"] == "0.0.0.0"
    assert search["environment"]["WEBSYNTH_SEARCH__AUTH_TOKEN"]
    assert "--insecure" not in search["command"]
