"""What a run is asked to do: the suite and split, the policy, trials, sampling and step budget.

``RunSpec`` is what the CLI and the REST API accept and what ``eval_runs`` stores (with the
problems fixed at creation); ``PolicySpec`` says how to build the agent, so any process (the
CLI's own, a Celery worker) can rebuild the same policy from the stored row.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field, model_validator

from common.settings import BackendName

PolicyKind = Literal["oracle", "scripted-agent", "scripted", "model", "service"]


class PolicySpec(BaseModel):
    """How to build the policy an evaluation runs.

    - ``oracle``: the suite's scripted oracle (the ceiling);
    - ``scripted-agent``: a named scripted agent (``evaluation.oracles.SCRIPTED_AGENTS``);
    - ``scripted``: the policy role over the scripted backend (``script`` as in ``common.llm.scripted``);
    - ``model``: the policy role in process over a backend (``transformers``: ``model_path`` and
      ``adapter_path``; ``openai``: ``base_url`` and ``model``; ``vllm``: ``model_path``);
    - ``service``: the policy service at ``url`` (its token from ``WEBSYNTH_POLICY__AUTH_TOKEN``).
    """

    kind: PolicyKind
    name: str | None = None
    script: str | None = None
    backend: BackendName | None = None
    model: str | None = None
    model_path: str | None = None
    adapter_path: str | None = None
    gguf_file: str | None = None
    base_url: str | None = None
    url: str | None = None
    device: str = "auto"
    constrain_actions: bool = False
    max_tokens: int = Field(default=512, ge=16, le=32_768)

    @model_validator(mode="after")
    def _needs(self) -> PolicySpec:
        required = {
            "scripted-agent": ("name",),
            "scripted": ("script",),
            "service": ("url",),
            "model": ("backend",),
        }.get(self.kind, ())
        missing = [f for f in required if not getattr(self, f)]
        if self.kind == "model" and self.backend in ("transformers", "vllm") and not self.model_path:
            missing.append("model_path")
        if self.kind == "model" and self.backend == "openai" and not self.base_url:
            missing.append("base_url")
        if missing:
            raise ValueError(f"a {self.kind} policy needs {', '.join(missing)}")
        return self

    def label(self) -> str:
        """What reports call this policy."""
        match self.kind:
            case "oracle":
                return "scripted oracle"
            case "scripted-agent":
                return f"scripted:{self.name}"
            case "scripted":
                return f"scripted backend:{self.script}"
            case "service":
                return f"policy service {self.url}"
            case _:
                return self.model or self.model_path or self.base_url or str(self.backend)


class RunSpec(BaseModel):
    """One evaluation run as submitted."""

    suite: str = Field(min_length=1, max_length=64)
    split: str | None = Field(default=None, max_length=64, description="default: the suite's first split")
    policy: PolicySpec
    trials: int = Field(default=1, ge=1, le=100)
    temperature: float | None = Field(default=None, ge=0.0, le=2.0)
    max_steps: int | None = Field(default=None, ge=1, le=200, description="default: the suite's own")
    seed: int = Field(default=0, ge=0, lt=2**63)
    tasks: list[str] | None = Field(default=None, description="only these tasks of the suite")
    seeds_per_task: int | None = Field(default=None, ge=1, description="only the first N seeds of each task")
    parsing_failure_threshold: int | None = Field(default=None, ge=1)
    repeating_action_threshold: int | None = Field(default=None, ge=1)
    ks: list[int] = Field(default_factory=lambda: [1, 3], description="the k of the Pass@k columns")
