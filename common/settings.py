"""One settings object for every process, read from ``WEBSYNTH_*`` environment variables.

Nested sections use ``__``: ``WEBSYNTH_POLICY__BACKEND=openai``,
``WEBSYNTH_POLICY__BASE_URL=http://vllm:8000/v1``, ``WEBSYNTH_DATABASE_URL=postgresql+psycopg://...``.
A ``.env`` file in the working directory is read too. Defaults run everything on one machine.
"""

from __future__ import annotations

import os
from functools import lru_cache
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from common.job_spec import JobSpec

BackendName = Literal["openai", "vllm", "transformers", "scripted"]


class BackendSettings(BaseModel):
    """Which LLM backend a role uses and how to reach its model."""

    backend: BackendName = "scripted"
    model: str = "scripted"
    # openai: the server's base URL (ending in /v1) and key.
    base_url: str = "http://127.0.0.1:8000/v1"
    api_key: str = "EMPTY"
    # seconds one model call may take: the service's wait on its model server, and the worker's
    # default wait on the service (a job may set its own: JobSpec.policy_timeout_s, ...). A timeout
    # is not retried (the connection is closed, which cancels the request on a serving engine);
    # max_retries covers refused connections, 429 and 5xx.
    timeout_s: float = 300.0
    max_retries: int = 3
    # transformers / vllm: a local checkpoint directory, optional GGUF file name and LoRA adapter path.
    model_path: str | None = None
    gguf_file: str | None = None
    adapter_path: str | None = None
    device: str = "auto"
    # scripted: dotted path of a reply function or a JSON file of replies (see common.llm.scripted).
    script: str | None = None
    # sampling defaults for this role
    temperature: float = 1.0
    max_tokens: int = 1024
    max_model_len: int | None = None


class ServiceSettings(BaseModel):
    """One HTTP model service (policy, world_model or reward)."""

    host: str = "127.0.0.1"
    port: int
    url: str | None = None  # how clients reach it; defaults to http://host:port
    llm: BackendSettings = Field(default_factory=BackendSettings)
    auth_token: str | None = None  # bearer token required by the service when set
    max_request_bytes: int = 4_000_000
    max_batch: int = 64
    retries: int = 2  # extra attempts on malformed model output

    def client_url(self) -> str:
        return self.url or f"http://{self.host}:{self.port}"


class PolicySettings(ServiceSettings):
    port: int = 8101
    k: int = 3  # distinct candidate actions per expansion (paper: at least 3)
    samples_per_round: int = 5
    max_rounds: int = 3
    # constrain replies to valid actions on the page (see services/policy/constraint.py)
    constrain_actions: bool = False


class WorldModelSettings(ServiceSettings):
    port: int = 8102


class RewardSettings(ServiceSettings):
    port: int = 8103


class SearchSettings(JobSpec):
    """The search API and the worker; the job spec's knobs are every job's defaults (a job may
    override any of them), so ``WEBSYNTH_SEARCH__ITERATIONS`` and so on set them."""

    model_config = ConfigDict(frozen=False, extra="ignore")

    host: str = "127.0.0.1"
    port: int = 8100
    auth_token: str | None = None
    max_request_bytes: int = 64 * 1024 * 1024  # a whole WebArena config file with its start pages
    # one start page (a WebArena accessibility tree is tens to hundreds of KiB; 4 MB+ pages used to
    # be accepted and then "succeed" with one node) and the jobs one bulk submit may create
    max_start_page_bytes: int = 2 * 1024 * 1024
    max_bulk_jobs: int = 1000
    cache_scope: Literal["job", "shared"] = "job"
    cache_ttl_s: int = 7 * 24 * 3600
    cache_namespace: str = "websynth"  # prefix of the page cache's Redis keys
    # longer than the longest job: a message whose worker died is redelivered after this
    visibility_timeout_s: int = 12 * 3600
    queue: str = "websynth.search"  # the Celery queue jobs are sent to and workers consume
    # deliveries in a row that died at the same iteration before the job is failed as poison (a
    # delivery that got further, or a requeue after an outage, starts the count again)
    max_attempts: int = 5
    # the reconciler (services.search.jobs.reconciler), a loop in the API process: every
    # reconcile_interval_s (0: off) it re-queues a queued job whose message the broker no longer
    # holds (queued longer than queued_grace_s with an empty queue) and a running job whose worker
    # sent no heartbeat for lease_timeout_s, at most max_requeues times before failing it
    reconcile_interval_s: float = 30.0
    queued_grace_s: float = 120.0
    lease_timeout_s: float = 120.0
    max_requeues: int = 3
    # how long a job waits at its start for a model service that does not answer (a restart)
    service_wait_s: float = 300.0
    # an iteration whose model call found its service unavailable is rerun (after a backoff that
    # doubles from outage_backoff_s, and the wait above) up to this many times, then kept as it is
    outage_retries: int = 3
    outage_backoff_s: float = 5.0

    def job_defaults(self) -> JobSpec:
        """The spec a job gets for every knob its submission leaves out."""
        return JobSpec(**{name: getattr(self, name) for name in JobSpec.model_fields})


class LocalLLMSettings(BaseModel):
    """``websynth serve openai``, the local OpenAI-compatible server (its flags override these)."""

    max_concurrency: int = Field(1, ge=1)  # requests generating at once
    # requests waiting beyond those; a request past the queue is answered 503 with Retry-After
    max_queue: int = Field(8, ge=0)
    threads: int | None = Field(None, ge=1)  # torch CPU threads (default: torch's own choice)


class EvalSettings(BaseModel):
    """The evaluation harness: its Celery queue, early-stop rules and where traces go."""

    queue: str = "websynth.evaluation"  # its own queue, so evaluation workers scale apart from search
    # JSONL traces, one file per episode under <trace_dir>/<run id>/; default <output_dir>/eval
    trace_dir: str | None = None
    max_steps: int | None = None  # the step budget; default: the suite's own
    # WebArena's run.py defaults: stop after this many consecutive steps without a valid action,
    # and after the same action this many times in a row (a type action: this many in the episode)
    parsing_failure_threshold: int = 3
    repeating_action_threshold: int = 3
    max_attempts: int = 3  # deliveries of one episode before it is stored as an error
    policy_timeout_s: float = 300.0  # one policy call over HTTP


class WebArenaSettings(BaseModel):
    """Where a WebArena deployment lives, and how its tasks are judged (evaluation/webarena).

    Each site is the base URL that replaces its placeholder in the task configs
    (``__SHOPPING__`` -> ``shopping``, ...), e.g. ``WEBSYNTH_WEBARENA__SHOPPING=http://host:7770``;
    a site left unset takes WebArena's own variable (``SHOPPING``, ``SHOPPING_ADMIN``, ...), which
    ``websynth capture`` reads too. A task naming a site set in neither is refused with the
    variable to set.
    """

    shopping: str | None = None  # __SHOPPING__ (OneStopShop, port 7770 in WebArena's setup)
    shopping_admin: str | None = None  # __SHOPPING_ADMIN__ (Magento admin, :7780/admin)
    reddit: str | None = None  # __REDDIT__ (Postmill, :9999)
    gitlab: str | None = None  # __GITLAB__ (:8023)
    wikipedia: str | None = None  # __WIKIPEDIA__ (Kiwix, :8888/wikipedia_en_all_maxi_2022-05/A/...)
    map: str | None = None  # __MAP__ (OpenStreetMap, :3000)
    homepage: str | None = None  # __HOMEPAGE__ (:4399)
    # Playwright storage-state files of logged-in users, WebArena's .auth/<site>_state.json (made by
    # its browser_env/auto_login.py); a config's "./.auth/x_state.json" is looked up in this folder.
    auth_dir: str | None = None
    # the task files the "webarena" and "webarena-lite" suites read (test.raw.json and VAB's
    # test_webarena_lite.raw.json; neither ships with the project)
    test_file: str | None = None
    lite_file: str | None = None
    # vab: VisualAgentBench's WebArena-Lite evaluator (the paper's numbers); webarena: the original
    rules: Literal["vab", "webarena"] = "vab"
    # the fuzzy_match / N/A judge (gpt-4-1106-preview upstream); scripted by default, so a run
    # with fuzzy tasks must name a real model: WEBSYNTH_WEBARENA__JUDGE__BACKEND=openai ...
    judge: BackendSettings = Field(default_factory=lambda: BackendSettings(temperature=0.0, max_tokens=768))
    # the Magento admin account the shopping_* helper functions of program_html use (REST API)
    shopping_admin_user: str = "admin"
    shopping_admin_password: str = "admin1234"
    # seconds to wait on a program_html target page after it loads (upstream sleeps 3)
    settle_s: float = 3.0

    @model_validator(mode="after")
    def _webarena_variables(self) -> WebArenaSettings:
        for site in ("shopping", "shopping_admin", "reddit", "gitlab", "wikipedia", "map", "homepage"):
            if not getattr(self, site) and os.environ.get(site.upper()):
                setattr(self, site, os.environ[site.upper()])
        return self


class Settings(BaseSettings):
    model_config = SettingsConfigDict(
        env_prefix="WEBSYNTH_", env_nested_delimiter="__", env_file=".env", extra="ignore"
    )

    database_url: str = "sqlite:///websynth.db"
    redis_url: str = "redis://127.0.0.1:6379/0"
    # RabbitMQ redelivers a dead worker's job as soon as its connection drops (see docs/architecture.md).
    broker_url: str = "amqp://guest:guest@127.0.0.1:5672//"
    output_dir: str = "websynth-out"
    log_level: str = "INFO"

    policy: PolicySettings = Field(default_factory=PolicySettings)
    world_model: WorldModelSettings = Field(default_factory=WorldModelSettings)
    reward: RewardSettings = Field(default_factory=RewardSettings)
    search: SearchSettings = Field(default_factory=SearchSettings)
    local_llm: LocalLLMSettings = Field(default_factory=LocalLLMSettings)
    eval: EvalSettings = Field(default_factory=EvalSettings)
    webarena: WebArenaSettings = Field(default_factory=WebArenaSettings)
    # the model that answers TextUI questions for `websynth dataset textui` (GPT-4o in the paper)
    teacher: BackendSettings = Field(default_factory=lambda: BackendSettings(temperature=0.0))


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings; tests build ``Settings(...)`` directly instead."""
    return Settings()
