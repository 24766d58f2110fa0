"""The model services' verbs, in one table that the app factory and the client both read.

The three services are one shape over three roles (vLLM's entrypoints are likewise one router and
protocol over different serving classes): a verb is ``POST /v1/<name>`` and ``/v1/<name>/batch``
answered by the role object's method of the same name. Adding a verb is one row here and one
method on its role.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

from pydantic import BaseModel

from common.schemas import (
    BatchItemResult,
    BatchRequest,
    BatchResponse,
    CompareRequest,
    CompareResponse,
    PolicyRequest,
    PolicyResponse,
    ReflectionRequest,
    ReflectionResponse,
    RewardRequest,
    RewardResponse,
    UrlPrediction,
    WorldModelRequest,
    WorldModelResponse,
)


@dataclass(frozen=True)
class Verb:
    role: str  # the service: policy | world_model | reward (its settings section)
    name: str  # the route and the role object's method
    request: type[BaseModel]
    response: type[BaseModel]
    summary: str

    @property
    def path(self) -> str:
        return f"/v1/{self.name}"

    @property
    def batch_path(self) -> str:
        return f"/v1/{self.name}/batch"

    @cached_property
    def batch_request(self) -> type[BaseModel]:
        """``BatchRequest[request]``, made once (pydantic builds a class per parametrization)."""
        return BatchRequest[self.request]  # type: ignore[name-defined]

    @cached_property
    def batch_response(self) -> type[BaseModel]:
        return BatchResponse[self.response]  # type: ignore[name-defined]

    @cached_property
    def item_result(self) -> type[BaseModel]:
        return BatchItemResult[self.response]  # type: ignore[name-defined]


PROPOSE = Verb("policy", "propose", PolicyRequest, PolicyResponse, "Propose distinct valid candidate actions")
PREDICT = Verb(
    "world_model", "predict", WorldModelRequest, WorldModelResponse, "Predict the next page and its URL"
)
PREDICT_URL = Verb(
    "world_model",
    "predict_url",
    WorldModelRequest,
    UrlPrediction,
    "The reply up to the next page's URL (the first of two phases; predict continues it)",
)
SCORE = Verb("reward", "score", RewardRequest, RewardResponse, "Score a step 1-5 with the paper's rubric")
REFLECT = Verb(
    "reward",
    "reflect",
    ReflectionRequest,
    ReflectionResponse,
    "Write the rollback reflection for a failed sibling",
)
COMPARE = Verb(
    "reward",
    "compare",
    CompareRequest,
    CompareResponse,
    "Whether two sibling actions are redundant (pruning merges one into the other)",
)
VERBS = (PROPOSE, PREDICT, PREDICT_URL, SCORE, REFLECT, COMPARE)


@dataclass(frozen=True)
class Role:
    name: str  # settings section, /healthz role, metrics label
    title: str
    command: str  # websynth serve <command>

    @property
    def verbs(self) -> tuple[Verb, ...]:
        return tuple(v for v in VERBS if v.role == self.name)

    @property
    def label(self) -> str:
        return self.name.replace("_", " ")


ROLES = {
    role.name: role
    for role in (
        Role("policy", "WebSynthesis policy", "policy"),
        Role("world_model", "WebSynthesis world model", "world-model"),
        # the reward judge also writes the rollback reflections: the paper has one judge (GPT-4)
        Role("reward", "WebSynthesis reward", "reward"),
    )
}
