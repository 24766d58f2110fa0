"""World-model role on real WebArena pages with scripted replies: prompt, page, URL, retries, bad input."""

from __future__ import annotations

import asyncio
import hashlib

import pytest

from common.llm import LLMRequestError, ScriptedBackend
from common.schemas import WorldModelRequest
from common.settings import WorldModelSettings
from services.roles import RoleError, RoleInputError
from services.seeds import attempt_seed
from services.world_model.role import WorldModel, derived_url


def wm_reply(page: str, url: str | None = None) -> str:
    """A reply in the template's format: reasoning, the URL line, the phrase and the fenced page."""
    url_line = f"URL: {url}\n" if url else ""
    return (
        f"Let's think step-by-step. The click opens the forum.\n{url_line}"
        f"In summary, the next web page observation is ```{page}``` [END]"
    )


def predict(
    rounds, page, action: str, retries: int = 2, observed: list[str] | None = None, **request: object
):
    role = WorldModel(
        rounds.backend,
        WorldModelSettings(retries=retries),
        observer=observed.append if observed is not None else (lambda kind: None),
    )
    req = WorldModelRequest(observation=page.observation, url=page.url, action=action, **request)
    return asyncio.run(role.predict(req))


def test_prompt_has_objective_page_url_and_canonical_action(scripted, admin_page, forum_page):
    rounds = scripted([wm_reply(forum_page.observation, forum_page.url)])
    field = admin_page.ids[2]
    predict(rounds, admin_page, f"type [{field}] [Zing Jump Rope]", objective=admin_page.objective)
    system, user = rounds.calls[0]["messages"]
    assert "predict the next web page observation" in system["content"]
    assert "In summary, the next web page observation is" in system["content"]
    text = user["content"]
    assert text.startswith(f"OBJECTIVE:\n{admin_page.objective}\n\n")
    page_block = f"Current web page observation:\n{admin_page.observation}\nURL: {admin_page.url}\n\n"
    action_block = f"Executed action:\ntype [{field}] [Zing Jump Rope] [1]\n\n"  # the canonical form
    assert text.index(page_block) < text.index(action_block)


def test_returns_the_predicted_page_and_the_url_the_model_stated(scripted, admin_page, forum_page):
    rounds = scripted([wm_reply(forum_page.observation, "http://forum.example/f/pics")])
    resp = predict(rounds, admin_page, f"click [{admin_page.ids[0]}]")
    assert resp.observation == forum_page.observation  # byte for byte
    assert (resp.url, resp.url_source) == ("http://forum.example/f/pics", "model")
    assert resp.usage.calls == 1 and resp.usage.completion_tokens > 0
    assert resp.prompt_version.startswith("v")


def test_goto_takes_its_own_url_over_the_models(scripted, admin_page, forum_page):
    rounds = scripted([wm_reply(forum_page.observation, "http://elsewhere.example/")])
    resp = predict(rounds, admin_page, "goto [http://forum.example/forums]")
    assert (resp.url, resp.url_source) == ("http://forum.example/forums", "goto")


def test_go_back_returns_to_the_last_url_of_the_history(scripted, admin_page, forum_page):
    rounds = scripted([wm_reply(forum_page.observation, "http://elsewhere.example/")])
    resp = predict(rounds, admin_page, "go_back", url_history=["http://a.example/1", "http://a.example/2"])
    assert (resp.url, resp.url_source) == ("http://a.example/2", "history")


def test_without_a_stated_url_the_key_is_derived_from_url_and_action(scripted, admin_page, forum_page):
    action = f"click [{admin_page.ids[0]}]"
    rounds = scripted(*[[wm_reply(forum_page.observation)]] * 4)
    first = predict(rounds, admin_page, action)
    again = predict(rounds, admin_page, action)
    other_action = predict(rounds, admin_page, f"click [{admin_page.ids[1]}]")
    back_without_history = predict(rounds, admin_page, "go_back")

    digest = hashlib.sha256(f"{admin_page.url}\n{action}".encode()).hexdigest()[:8]
    assert (first.url, first.url_source) == (f"{admin_page.url}#ws-{digest}", "derived")
    assert again.url == first.url
    assert other_action.url != first.url and other_action.url.startswith(f"{admin_page.url}#ws-")
    assert back_without_history.url_source == "derived"


def test_derived_urls_chain_through_earlier_derived_urls(admin_page):
    from common.actions import parse_action

    click = parse_action(f"click [{admin_page.ids[0]}]")
    once = derived_url(admin_page.url, click)
    twice = derived_url(once, click)
    assert twice != once  # the path that led here is part of the key
    assert twice.startswith(f"{admin_page.url}#ws-") and twice.count("#") == 1


def test_malformed_pages_are_retried_with_new_seeds(scripted, admin_page, forum_page):
    observed: list[str] = []
    rounds = scripted(
        ["I think the page will show the forum."],  # no page at all
        ["In summary, the next web page observation is ```Tab 0 (current): Projects```"],  # header, no tree
        [wm_reply(forum_page.observation, forum_page.url)],
    )
    resp = predict(rounds, admin_page, f"click [{admin_page.ids[0]}]", seed=11, observed=observed)
    assert resp.observation == forum_page.observation
    assert [call["seed"] for call in rounds.calls] == [11, attempt_seed(11, 1), attempt_seed(11, 2)]
    assert observed == ["malformed_page", "malformed_page"]
    assert resp.usage.calls == 3


def test_gives_up_after_the_bounded_retries_with_the_last_problem(scripted, admin_page):
    rounds = scripted(["no page here"], ["In summary, the next web page observation is ```just words```"])
    with pytest.raises(RoleError, match="2 attempts") as caught:
        predict(rounds, admin_page, f"click [{admin_page.ids[0]}]", retries=1)
    assert "no elements" in str(caught.value)
    assert caught.value.usage.calls == 2
    assert len(rounds.calls) == 2


@pytest.mark.parametrize(
    ("action", "message"),
    [
        ("clik [12]", "unknown action 'clik'"),
        ("click [abc]", "invalid click action"),
        ("scroll [left]", "scroll"),
    ],
)
def test_an_action_that_does_not_parse_is_the_callers_error(scripted, admin_page, action, message):
    rounds = scripted()
    with pytest.raises(RoleInputError, match=message):
        predict(rounds, admin_page, action)
    assert rounds.calls == []


def test_an_action_on_an_element_not_on_the_page_is_the_callers_error(scripted, admin_page):
    rounds = scripted()
    with pytest.raises(RoleInputError, match=f"\\[{admin_page.missing_id}\\]"):
        predict(rounds, admin_page, f"click [{admin_page.missing_id}]")
    assert rounds.calls == []


def test_a_request_page_that_is_no_tree_is_the_callers_error(scripted):
    rounds = scripted()
    role = WorldModel(rounds.backend, WorldModelSettings())
    with pytest.raises(RoleInputError, match="observation"):
        asyncio.run(role.predict(WorldModelRequest(observation="<html>not a tree</html>", action="go_back")))
    assert rounds.calls == []


def test_a_stated_path_is_resolved_against_the_current_url(scripted, admin_page, forum_page):
    rounds = scripted([wm_reply(forum_page.observation, "/admin/sales/order/")])
    resp = predict(rounds, admin_page, f"click [{admin_page.ids[0]}]")
    host = admin_page.url.split("/admin")[0]
    assert (resp.url, resp.url_source) == (f"{host}/admin/sales/order/", "model")


def test_a_reply_stopped_on_end_keeps_its_page_though_the_fence_stays_open(scripted, admin_page, forum_page):
    # The backend stops on the paper's [END] mark, so the closing fence written after it never
    # arrives; the reply still ended by itself and holds the whole page.
    reply = f"In summary, the next web page observation is ```\n{forum_page.observation}\n[END]```"
    rounds = scripted([reply])
    resp = predict(rounds, admin_page, f"click [{admin_page.ids[0]}]", retries=0)
    assert resp.observation == forum_page.observation


def test_a_reply_cut_at_the_token_limit_is_malformed(scripted, admin_page, forum_page):
    rounds = scripted([f"In summary, the next web page observation is ```\n{forum_page.observation}"])
    role = WorldModel(rounds.backend, WorldModelSettings(retries=0, llm={"max_tokens": 40}))
    req = WorldModelRequest(observation=admin_page.observation, url=admin_page.url, action="go_back")
    with pytest.raises(RoleError, match=r"cut off|token|incomplete|limit"):
        asyncio.run(role.predict(req))


# --- two phases: the URL first, the page only on a cache miss -------------------------------------


def test_the_url_phase_stops_at_the_url_and_its_continuation_is_the_one_call_page(
    scripted, admin_page, forum_page
):
    reply = wm_reply(forum_page.observation, "http://forum.example/f/pics")
    rounds = scripted([reply], [reply], [reply])
    role = WorldModel(rounds.backend, WorldModelSettings())
    req = WorldModelRequest(
        observation=admin_page.observation, url=admin_page.url, action=f"click [{admin_page.ids[0]}]"
    )
    guess = asyncio.run(role.predict_url(req))
    assert (guess.url, guess.url_source, guess.observation) == ("http://forum.example/f/pics", "model", None)
    assert guess.draft.endswith("\nIn summary, the next web page observation is") and "```" not in guess.draft
    page = asyncio.run(role.predict(req.model_copy(update={"draft": guess.draft})))
    whole = asyncio.run(role.predict(req))
    assert (page.observation, page.url, page.url_source) == (whole.observation, whole.url, whole.url_source)
    assert page.note == "" and page.usage.calls == guess.usage.calls == 1
    # the URL phase is a short completion; the page phase does not repeat it
    assert guess.usage.completion_tokens < page.usage.completion_tokens < whole.usage.completion_tokens


def test_an_action_that_names_its_url_gets_it_without_a_model_call(scripted, admin_page):
    rounds = scripted()  # no scripted round: any backend call would fail the test
    role = WorldModel(rounds.backend, WorldModelSettings())
    base = {
        "observation": admin_page.observation,
        "url": admin_page.url,
        "url_history": ["http://a.test/prev"],
    }
    back = asyncio.run(role.predict_url(WorldModelRequest(action="go_back", **base)))
    goto = asyncio.run(role.predict_url(WorldModelRequest(action="goto [http://a.test/x]", **base)))
    assert (back.url, back.url_source, back.draft) == ("http://a.test/prev", "history", "")
    assert (goto.url, goto.url_source, goto.draft) == ("http://a.test/x", "goto", "")
    assert rounds.calls == [] and back.usage.calls == goto.usage.calls == 0


def test_a_backend_that_cannot_continue_a_reply_gets_one_call_and_the_answer_says_so(
    scripted, admin_page, forum_page
):
    class FakeNoContinuation(ScriptedBackend):
        async def generate(self, messages, *, continue_final_message=False, **kwargs):
            if continue_final_message:
                raise LLMRequestError("this server knows no continue_final_message")
            return await super().generate(messages, **kwargs)

    reply = wm_reply(forum_page.observation, "http://forum.example/f/pics")
    role = WorldModel(FakeNoContinuation([reply]), WorldModelSettings())
    req = WorldModelRequest(
        observation=admin_page.observation, url=admin_page.url, action=f"click [{admin_page.ids[0]}]"
    )
    guess = asyncio.run(role.predict_url(req))
    page = asyncio.run(role.predict(req.model_copy(update={"draft": guess.draft})))
    assert (page.observation, page.url) == (forum_page.observation, "http://forum.example/f/pics")
    assert "could not continue a reply" in page.note and "knows no continue_final_message" in page.note
