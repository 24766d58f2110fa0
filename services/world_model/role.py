"""The world-model role: the page an action leads to, and its URL (paper, section 3.2).

The predicted page must parse as a WebArena accessibility tree with at least one element; anything
else is retried with a derived seed, then reported as a ``RoleError`` naming the last problem.

The next URL matters as much as the page: the search's URL cache keys pages by it, so two branches
that reach the same URL see the same page. It is decided in this order (``url_source``):

- ``goto``: a ``goto [url]`` action goes to its URL;
- ``history``: ``go_back`` returns to the last entry of ``url_history``;
- ``model``: the URL the model stated in its reply;
- ``derived``: otherwise ``<current URL without fragment>#ws-<h>``, where ``h`` is the first eight
  hex digits of sha256(``<current URL>\\n<canonical action>``). The key is stable (the same action
  on the same page always gives it), distinct per action and per page, and chains: an action
  taken on a derived URL hashes that URL, so the path that led here stays part of the key.
"""

from __future__ import annotations

import hashlib
from urllib.parse import urldefrag

from common import prompts
from common.actions import Action, ActionParseError, ActionType, parse_action, validate
from common.llm import Completion, LLMBackend
from common.observation import parse_observation
from common.schemas import WorldModelRequest, WorldModelResponse
from common.settings import WorldModelSettings
from services.roles import (
    ParseObserver,
    RoleError,
    RoleInputError,
    generate_until_parsed,
    ignore_parse_failure,
    parse_page,
)

__all__ = ["RoleError", "WorldModel", "derived_url"]


def derived_url(url: str, action: Action) -> str:
    """The stable stand-in URL of a page the model gave no URL for (see the module docstring)."""
    digest = hashlib.sha256(f"{url}\n{action}".encode()).hexdigest()[:8]
    return f"{urldefrag(url).url}#ws-{digest}"


def parse_request_action(text: str) -> Action:
    try:
        return parse_action(text)
    except ActionParseError as exc:
        raise RoleInputError(f"action {text!r} is not a WebArena action: {exc}") from exc


class WorldModel:
    def __init__(
        self,
        backend: LLMBackend,
        settings: WorldModelSettings,
        observer: ParseObserver = ignore_parse_failure,
    ) -> None:
        self.backend = backend
        self.settings = settings
        self.observer = observer

    async def predict(self, req: WorldModelRequest) -> WorldModelResponse:
        action = parse_request_action(req.action)
        page = parse_page(req.observation, "observation")
        if not validate(action, page):
            raise RoleInputError(
                f"action {action} names element [{action.element_id}], which is not on the page"
            )
        messages = prompts.world_model_messages(
            observation=req.observation, url=req.url, action=str(action), objective=req.objective
        )
        (predicted, reply), usage = await generate_until_parsed(
            self.backend,
            self.settings,
            messages,
            req.seed,
            self._read_page,
            malformed="malformed_page",
            observer=self.observer,
            failure="world model gave no usable page",
            stop=[prompts.WORLD_MODEL_END],
        )
        url, source = self._next_url(req, action, reply)
        return WorldModelResponse(
            observation=predicted,
            url=url,
            url_source=source,
            usage=usage,
            prompt_version=prompts.WORLD_MODEL.version,
        )

    @staticmethod
    def _read_page(completion: Completion) -> tuple[str, str]:
        """``(page, reply)`` when the reply holds a proper tree; otherwise ``ValueError`` says why.

        A reply that ended by itself or on [END] is whole even if its fence was left open.
        """
        finished = completion.finish_reason == "stop"
        page = prompts.extract_predicted_page(completion.text, finished=finished)
        if not parse_observation(page).elements:  # the parser's ValueError carries its own reason
            raise ValueError("the predicted page has no elements")
        return page, completion.text

    @staticmethod
    def _next_url(req: WorldModelRequest, action: Action, reply: str) -> tuple[str, str]:
        if action.type is ActionType.GOTO and action.text:
            return action.text, "goto"
        if action.type is ActionType.GO_BACK and req.url_history:
            return req.url_history[-1], "history"
        stated = prompts.extract_predicted_url(reply, base_url=req.url or None)
        if stated:
            return stated, "model"
        return derived_url(req.url, action), "derived"
