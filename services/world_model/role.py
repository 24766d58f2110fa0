"""The world-model role: the page an action leads to, and its URL (paper, section 3.2).

The predicted page must parse as a WebArena accessibility tree with at least one element; anything
else is retried with a derived seed, then reported as a ``RoleError`` naming the last problem.

The next URL matters as much as the page: the search's URL cache keys pages by it, so two branches
that reach the same URL see the same page. It is decided in this order (``url_source``):

- ``goto``, ``history``: ``goto [url]`` goes to its URL, ``go_back`` to the last entry of
  ``url_history`` (``common.cache.known_next_url``, the rule the search's cache lookups use);
- ``model``: the URL the model stated in its reply;
- ``derived``: otherwise ``<current URL without fragment>#ws-<h>``, where ``h`` is the first eight
  hex digits of sha256(``<current URL>\\n<canonical action>``). The key is stable (the same action
  on the same page always gives it), distinct per action and per page, and chains: an action
  taken on a derived URL hashes that URL, so the path that led here stays part of the key.

Two phases (the search's ``url_first``): ``predict_url`` lets the model write its reasoning and the
``URL:`` line and stops at "In summary, the next web page observation is" (a short completion);
the search looks that URL up in its cache, and only on a miss calls ``predict`` with the reply so
far as ``draft``, which the backend continues to the page (``continue_final_message``), so a
prefix-caching server pays little for the second part. A backend that cannot continue a reply
gets one ordinary call instead, and the response's ``note`` says so.
"""

from __future__ import annotations

import hashlib
from urllib.parse import urldefrag

from common import prompts
from common.actions import Action, ActionParseError, parse_action, validate
from common.cache import known_next_url
from common.llm import Completion, LLMBackend, LLMRequestError, Message
from common.observation import parse_observation
from common.schemas import UrlPrediction, Usage, WorldModelRequest, WorldModelResponse
from common.settings import WorldModelSettings
from services.roles import (
    ParseObserver,
    RoleError,
    RoleInputError,
    generate_until_parsed,
    ignore_parse_failure,
    parse_page,
    usage_of,
)

# Where the first phase stops: the template asks for the URL line just before this phrase.
URL_FIRST_STOP = "In summary, the next web page observation is"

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
        """The next page and its URL; with a ``draft`` (``predict_url``'s), its continuation."""
        action, messages = self._prompt(req)
        note, spent = "", Usage()
        if req.draft:
            try:
                answer, spent = await self._continue(req, action, messages)
            except LLMRequestError as exc:
                note = f"the backend could not continue a reply; the page was predicted in one call ({exc})"
            else:
                if answer is not None:
                    return answer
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
            max_tokens=req.max_tokens,
            spent=spent,
        )
        url, source = self._next_url(req, action, reply)
        return WorldModelResponse(
            observation=predicted,
            url=url,
            url_source=source,
            usage=usage,
            prompt_version=prompts.WORLD_MODEL.version,
            note=note,
        )

    async def predict_url(self, req: WorldModelRequest) -> UrlPrediction:
        """The reply up to the next page's URL (no model call when the action names it)."""
        action, messages = self._prompt(req)
        if known := known_next_url(action, req.url_history):
            return UrlPrediction(
                url=known[0], url_source=known[1], draft="", prompt_version=prompts.WORLD_MODEL.version
            )
        generation = await self.backend.generate(
            messages,
            n=1,
            temperature=self.settings.llm.temperature,
            max_tokens=req.max_tokens or self.settings.llm.max_tokens,
            seed=req.seed,
            stop=[URL_FIRST_STOP, prompts.WORLD_MODEL_END],
        )
        completion = generation.completions[0]
        try:  # the stop phrase did not come: the reply may hold the whole page already
            page, _ = self._read_page(completion)
        except ValueError:
            page = None
        stopped_at_phrase = page is None and completion.finish_reason == "stop"
        url, source = self._next_url(req, action, completion.text)
        return UrlPrediction(
            url=url,
            url_source=source,
            draft=completion.text + (URL_FIRST_STOP if stopped_at_phrase else ""),
            observation=page,
            usage=usage_of(generation),
            prompt_version=prompts.WORLD_MODEL.version,
        )

    def _prompt(self, req: WorldModelRequest) -> tuple[Action, list[Message]]:
        action = parse_request_action(req.action)
        page = parse_page(req.observation, "observation")
        if not validate(action, page):
            raise RoleInputError(
                f"action {action} names element [{action.element_id}], which is not on the page"
            )
        messages = prompts.world_model_messages(
            observation=req.observation, url=req.url, action=str(action), objective=req.objective
        )
        return action, messages

    async def _continue(
        self, req: WorldModelRequest, action: Action, messages: list[Message]
    ) -> tuple[WorldModelResponse | None, Usage]:
        """The draft continued to the page; None (with what it spent) when the continuation holds
        no usable page: the caller then predicts in one call, with its retries."""
        draft = req.draft or ""
        generation = await self.backend.generate(
            [*messages, {"role": "assistant", "content": draft}],
            n=1,
            temperature=self.settings.llm.temperature,
            max_tokens=req.max_tokens or self.settings.llm.max_tokens,
            seed=req.seed,
            stop=[prompts.WORLD_MODEL_END],
            continue_final_message=True,
        )
        completion, usage = generation.completions[0], usage_of(generation)
        whole = Completion(draft + completion.text, completion.finish_reason, completion.completion_tokens)
        try:
            predicted, reply = self._read_page(whole)
        except ValueError:
            self.observer("malformed_page")
            return None, usage
        url, source = self._next_url(req, action, reply)
        response = WorldModelResponse(
            observation=predicted,
            url=url,
            url_source=source,
            usage=usage,
            prompt_version=prompts.WORLD_MODEL.version,
        )
        return response, usage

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
        if known := known_next_url(action, req.url_history):
            return known
        stated = prompts.extract_predicted_url(reply, base_url=req.url or None)
        if stated:
            return stated, "model"
        return derived_url(req.url, action), "derived"
