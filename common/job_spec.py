"""The job spec: every knob of one search job, with its default and its bounds, written once.

Everything else about a job's knobs derives from this class (``mctx`` lists a policy's knobs in
one signature the same way):

- the service defaults are a ``JobSpec`` (``SearchSettings`` extends it, so each knob is also the
  setting ``WEBSYNTH_SEARCH__<KNOB>``, bounds included);
- a submission overrides some knobs (``SearchOptions``: the same fields, all optional);
- the resolved spec is what the job row stores (``jobs.settings``) and what the worker runs,
  whatever its own defaults are when it picks the job up or up again after a crash;
- the search's ``MCTSConfig`` and the extraction's ``ExtractionConfig`` are views of it.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model

from common.schemas import Seed


class JobSpec(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    # budgets: the search stops at the first one reached, checked between batches
    iterations: int = Field(30, ge=1, le=100_000, description="leaves to expand, one selection each")
    max_depth: int = Field(8, ge=1, le=100, description="a node at this depth is a leaf (the root is 0)")
    wall_time_s: float = Field(1800.0, gt=0, le=7 * 24 * 3600, description="search time, resumes included")
    max_tokens: int = Field(2_000_000, ge=1, description="prompt + completion tokens of the search")
    stop_at_goal: bool = Field(False, description="end the search at the first goal leaf")
    # the search
    seed: Seed = Field(0, description="the same seed gives the same tree (see services.seeds)")
    k: int = Field(3, ge=1, le=32, description="distinct candidate actions asked per expansion")
    exploration: float = Field(1.0, ge=0.0, le=100.0, description="c in U = v + c * sqrt(ln n_P / n_C)")
    value_threshold: float = Field(0.9, ge=0.0, le=1.0, description="a child this valuable is a goal leaf")
    parallel: int = Field(
        4, ge=1, le=32, description="W: leaves selected and expanded together per tree (a batch)"
    )
    url_first: bool | None = Field(
        None,
        description="ask the world model for the next URL first and for the page only when the URL "
        "cache misses (null: on for world models served by the openai or vllm backend)",
    )
    # trajectory extraction
    trajectory_threshold: float = Field(
        0.7,
        ge=0.0,
        le=1.0,
        description="a node this valuable ends a valuable trajectory (0.7 admits a score of 4 of 5; "
        "the authors' released code keeps leaves at 4.75 of 5, i.e. 0.9375 here)",
    )
    failure_threshold: float = Field(
        0.5, ge=0.0, le=1.0, description="a scored sibling below this failed (gives a rollback trajectory)"
    )
    closing_step: bool = Field(
        True,
        description="ask the policy once, on the last page of a valuable trajectory that does not end "
        "in stop, for its closing stop [answer]; without one the trajectory is unfinished",
    )
    comparer: Literal["text", "judge"] = Field(
        "text",
        description="what decides that two sibling actions are redundant when pruning: the text "
        "heuristic (offline) or the reward judge's compare verb (the paper's LLM judgement)",
    )
    reflection_concurrency: int = Field(8, ge=1, le=64, description="rollback reflections in flight")
    # the model calls: null keeps the role's own setting (WEBSYNTH_<ROLE>__LLM__TIMEOUT_S, ...), so a
    # job on a slow CPU model can ask for longer calls and shorter replies without a restart
    policy_timeout_s: float | None = Field(
        None, gt=0, le=24 * 3600, description="seconds the worker waits for one policy call"
    )
    world_model_timeout_s: float | None = Field(
        None, gt=0, le=24 * 3600, description="seconds the worker waits for one world-model call"
    )
    reward_timeout_s: float | None = Field(
        None, gt=0, le=24 * 3600, description="seconds the worker waits for one reward call"
    )
    policy_max_tokens: int | None = Field(None, ge=1, le=65_536, description="tokens per policy reply")
    world_model_max_tokens: int | None = Field(
        None, ge=1, le=65_536, description="tokens per world-model reply (a whole page)"
    )
    reward_max_tokens: int | None = Field(None, ge=1, le=65_536, description="tokens per reward reply")
    policy_samples: int | None = Field(
        None, ge=1, le=64, description="policy replies sampled per round (at least k are asked)"
    )
    policy_rounds: int | None = Field(
        None, ge=1, le=10, description="policy rounds while fewer than k distinct valid actions came"
    )

    def timeout_for(self, role: str) -> float | None:
        """The job's limit on one call of ``role`` (policy, world_model or reward); None: the role's."""
        name = "reward" if role == "reflection" else role
        return getattr(self, f"{name}_timeout_s", None)


def _optional(name: str, base: type[BaseModel], doc: str) -> type[BaseModel]:
    """``base``'s fields, each optional (None = keep the default) with the same bounds."""
    fields: dict[str, Any] = {}
    for field_name, info in base.model_fields.items():
        kind = Annotated[(info.annotation, *info.metadata)] if info.metadata else info.annotation
        fields[field_name] = (kind | None, Field(None, description=info.description))
    return create_model(name, __doc__=doc, **fields)


SearchOptions = _optional(
    "SearchOptions", JobSpec, "Per-job overrides of the job spec's defaults; null keeps the default."
)


def resolve(defaults: JobSpec, options: BaseModel) -> JobSpec:
    """``defaults`` with every knob ``options`` sets (a ``SearchOptions`` or a model extending it)."""
    chosen = options.model_dump(include=set(JobSpec.model_fields), exclude_none=True)
    return JobSpec.model_validate(defaults.model_dump() | chosen)


class InvalidSpec(ValueError):
    """A stored spec that does not validate (a row written by hand or by an older version)."""


def stored_spec(row: dict[str, Any]) -> JobSpec:
    """The spec a job row stores; a knob the row lacks (added since) takes its default."""
    try:
        return JobSpec.model_validate(row)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(map(str, e['loc'])) or 'settings'}: {e['msg']} (got {e.get('input')!r})"
            for e in exc.errors()
        )
        raise InvalidSpec(f"the job's settings are invalid: {problems}") from exc
