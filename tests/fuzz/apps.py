"""The HTTP apps under fuzzing, each over a scripted backend whose replies are always usable.

The replies are well formed for their role on purpose: then a 5xx can only come from the app's own
handling of the request (the bug being hunted), never from a model that was told to misbehave
(the 502 the services give for that is covered by the role tests).
"""

from __future__ import annotations

from fastapi import FastAPI

from common.llm.base import Message
from common.llm.scripted import ScriptedBackend
from common.settings import PolicySettings, RewardSettings, WorldModelSettings
from services.app import create_app
from services.openai_compat.app import create_app as openai_app
from services.policy.role import Policy
from services.reward.role import Reward
from services.world_model.role import WorldModel

TOKEN = "fuzz-token"
MODEL = "fuzz-model"
MAX_REQUEST_BYTES = 200_000
MAX_BATCH = 8

# Actions valid on any page, so every reply is a candidate whatever page the fuzzer sent.
_POLICY_ACTIONS = ("scroll [down]", "go_back", "stop [done]", "goto [http://example.com/a]", "press [Enter]")
_PREDICTED_PAGE = "Tab 0 (current): Next\n\n[5] RootWebArea 'Next'\n\t[6] link 'More'"


def policy_reply(messages: list[Message], *, n: int, seed: int | None, temperature: float) -> list[str]:
    start = (seed or 0) % len(_POLICY_ACTIONS)
    return [
        "Let's think step-by-step. It fits. In summary, the next action I will perform is "
        f"```{_POLICY_ACTIONS[(start + i) % len(_POLICY_ACTIONS)]}```"
        for i in range(n)
    ]


def world_model_reply(messages: list[Message], *, n: int, seed: int | None, temperature: float) -> list[str]:
    reply = (
        "Let's think step-by-step. The page changes.\nURL: /next\n"
        f"In summary, the next web page observation is ```{_PREDICTED_PAGE}```"
    )
    return [reply] * n


def reward_reply(messages: list[Message], *, n: int, seed: int | None, temperature: float) -> list[str]:
    if "Previously, the action:" in messages[-1]["content"]:  # the rollback reflection
        reply = (
            "Let's think step-by-step. That step led away from the goal. "
            "In summary, the next action I will perform is ```go_back```"
        )
    elif "Are action A and action B redundant?" in messages[-1]["content"]:  # pruning's compare
        reply = f"Reason: Compared.\nRedundant: {'yes' if (seed or 0) % 2 else 'no'}"
    else:
        reply = f"Reason: The step is partly useful.\nScore: {(seed or 0) % 5 + 1}"
    return [reply] * n


def model_service(role: str) -> tuple[FastAPI, ScriptedBackend]:
    """The ``role`` service with auth, a small body and batch limit, and the backend it calls."""
    limits = {"auth_token": TOKEN, "max_request_bytes": MAX_REQUEST_BYTES, "max_batch": MAX_BATCH}
    if role == "policy":
        settings = PolicySettings(**limits, max_rounds=1)
        backend = ScriptedBackend(policy_reply)
        return create_app("policy", Policy(backend, settings), settings), backend
    if role == "world_model":
        wm_settings = WorldModelSettings(**limits)
        backend = ScriptedBackend(world_model_reply)
        return create_app("world_model", WorldModel(backend, wm_settings), wm_settings), backend
    if role == "reward":
        reward_settings = RewardSettings(**limits)
        backend = ScriptedBackend(reward_reply)
        return create_app("reward", Reward(backend, reward_settings), reward_settings), backend
    raise ValueError(f"no model service {role!r}")


def openai_server() -> tuple[FastAPI, ScriptedBackend]:
    backend = ScriptedBackend(["A reply.", "Another reply with more words."], model=MODEL)
    app = openai_app(backend, MODEL, api_key=TOKEN, max_request_bytes=MAX_REQUEST_BYTES)
    return app, backend
