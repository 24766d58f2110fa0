"""The async clients against the live services: typed results, batches in order, one error class per
kind of failure, each carrying the server's reason."""

from __future__ import annotations

import asyncio
import socket

import httpx
import pytest
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import Response
from starlette.routing import Route

from common.schemas import (
    PolicyRequest,
    PolicyResponse,
    ReflectionRequest,
    RewardRequest,
    WorldModelRequest,
    WorldModelResponse,
)
from services.client import (
    BadRequestError,
    BatchItemError,
    ModelOutputError,
    ServiceClient,
    ServiceTimeoutError,
    ServiceUnavailableError,
    UnauthorizedError,
)
from services.verbs import PREDICT, PROPOSE, REFLECT, SCORE
from tests.helpers.servers import running_server


def run(coro):
    return asyncio.run(coro)


def policy_request(page, **extra: object) -> PolicyRequest:
    fields: dict = {"objective": page.objective, "observation": page.observation, "url": page.url, **extra}
    return PolicyRequest(**fields)


def test_policy_client_single_and_batch(policy_service, admin_page, forum_page):
    async def go():
        async with ServiceClient(policy_service.base_url, token=policy_service.token) as client:
            single = await client.call(PROPOSE, policy_request(admin_page))
            batch = await client.call_batch(
                PROPOSE,
                [policy_request(forum_page), policy_request(admin_page, objective="an unscripted objective")],
            )
            health = await client.health()
            return single, batch, health

    single, batch, health = run(go())
    assert isinstance(single, PolicyResponse) and len(single.candidates) == 3
    assert isinstance(batch[0], PolicyResponse)
    assert [c.action for c in batch[0].candidates] == [f"click [{i}]" for i in forum_page.ids[:3]]
    assert isinstance(batch[1], BatchItemError)
    assert batch[1].kind == "backend_unavailable" and "no scripted rule matched" in batch[1].detail
    assert health["role"] == "policy"


def test_world_model_client_errors_carry_the_servers_reason(world_model_service, admin_page):
    def request(action: str, **extra: object) -> WorldModelRequest:
        return WorldModelRequest(
            observation=admin_page.observation, url=admin_page.url, action=action, **extra
        )

    async def go():
        async with ServiceClient(world_model_service.base_url, token=world_model_service.token) as client:
            with pytest.raises(BadRequestError) as bad:
                await client.call(PREDICT, request("clik [3]"))
            with pytest.raises(ModelOutputError) as garbage:
                await client.call(PREDICT, request("go_back", objective="GARBAGE"))
            batch = await client.call_batch(
                PREDICT, [request("go_back", objective="GARBAGE"), request("scroll [down]")]
            )
        async with ServiceClient(world_model_service.base_url, token="wrong") as intruder:
            with pytest.raises(UnauthorizedError) as refused:
                await intruder.call(PREDICT, request("go_back"))
        return bad.value, garbage.value, batch, refused.value

    bad, garbage, batch, refused = run(go())
    assert (bad.status, bad.kind) == (422, "invalid_input") and "unknown action 'clik'" in bad.detail
    assert (garbage.status, garbage.kind) == (502, "model_output") and "2 attempts" in garbage.detail
    assert isinstance(batch[0], BatchItemError) and batch[0].kind == "model_output"
    assert isinstance(batch[1], WorldModelResponse) and batch[1].url_source == "model"
    # the unparsable replies' tokens come back with the failure (the job's cost counts them)
    for failed in (garbage, batch[0]):
        assert failed.usage.calls == 2 and failed.usage.completion_tokens > 0 < failed.usage.prompt_tokens
    assert bad.usage.calls == 0  # refused before any model call
    assert refused.status == 401 and "invalid bearer token" in refused.detail


def test_reward_client_scores_reflects_and_batches(reward_service, admin_page, forum_page):
    score_req = RewardRequest(objective=admin_page.objective, observation=forum_page.observation)
    reflect_req = ReflectionRequest(
        objective=admin_page.objective,
        parent_observation=admin_page.observation,
        failed_action=f"click [{admin_page.ids[1]}]",
        failed_observation=forum_page.observation,
    )

    async def go():
        async with ServiceClient(reward_service.base_url) as client:
            return (
                await client.call(SCORE, score_req),
                await client.call_batch(
                    SCORE, [score_req, score_req.model_copy(update={"objective": "NO-SCORE"})]
                ),
                await client.call(REFLECT, reflect_req),
                await client.call_batch(REFLECT, [reflect_req]),
            )

    score, batch, reflection, reflections = run(go())
    assert (score.score, score.value) == (4, 0.75)
    assert batch[0].score == 4 and isinstance(batch[1], BatchItemError)
    assert (
        reflection.reflection == reflections[0].reflection == "The forum holds no sales data; the reports do."
    )


def test_a_batch_too_large_for_the_service_raises_as_a_whole(policy_service, admin_page):
    async def go():
        async with ServiceClient(policy_service.base_url, token=policy_service.token) as client:
            await client.call_batch(PROPOSE, [policy_request(admin_page)] * 5)

    with pytest.raises(BadRequestError) as caught:
        run(go())
    assert caught.value.status == 413 and "limit of 4" in caught.value.detail


def test_503_is_retried_then_raised(metric, policy_service, admin_page):
    before = metric(policy_service, "http_requests_total", handler="/v1/propose", status="503")

    async def go():
        async with ServiceClient(
            policy_service.base_url, token=policy_service.token, retries=2, backoff_s=0.01
        ) as c:
            await c.call(PROPOSE, policy_request(admin_page, objective="another unscripted objective"))

    with pytest.raises(ServiceUnavailableError) as caught:
        run(go())
    assert caught.value.status == 503
    assert (
        metric(policy_service, "http_requests_total", handler="/v1/propose", status="503") == before + 3
    )


def test_an_unreachable_service_is_reported_as_unavailable(admin_page):
    with socket.socket() as probe:  # a port nothing listens on once the probe is closed
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]

    async def go():
        async with ServiceClient(f"http://127.0.0.1:{port}", retries=1, backoff_s=0.01) as client:
            await client.call(PROPOSE, policy_request(admin_page))

    with pytest.raises(ServiceUnavailableError) as caught:
        run(go())
    assert caught.value.kind == "unreachable" and str(port) in caught.value.detail


def test_a_service_that_never_answers_times_out_with_its_limit(admin_page):
    """A timeout is its own error (not "unavailable"), with the limit, and is never retried."""
    with socket.socket() as silent:  # accepts connections (the kernel backlog) but never replies
        silent.bind(("127.0.0.1", 0))
        silent.listen(8)
        port = silent.getsockname()[1]

        async def go():
            async with ServiceClient(f"http://127.0.0.1:{port}", timeout=0.3) as client:
                await client.call(PROPOSE, policy_request(admin_page))

        with pytest.raises(ServiceTimeoutError, match=r"within 0.3 s") as caught:
            run(go())
    assert not isinstance(caught.value, ServiceUnavailableError)
    assert caught.value.kind == "timeout"
    assert caught.value.limit_s == 0.3
    assert isinstance(caught.value.__cause__, httpx.TimeoutException)


def flaky_gateway(answers: list[tuple[int, str, bytes]]) -> tuple[Starlette, list[str]]:
    """A real HTTP server standing in for a proxy in front of a service: it gives the scripted
    answers in turn (the last one from then on) and records the paths it was asked for."""
    seen: list[str] = []

    async def answer(request: Request) -> Response:
        seen.append(request.url.path)
        status, media_type, body = answers[min(len(seen) - 1, len(answers) - 1)]
        return Response(body, status_code=status, media_type=media_type)

    return Starlette(routes=[Route("/v1/propose", answer, methods=["POST"])]), seen


def test_a_proxys_502_page_is_unavailability_retried_then_raised(admin_page):
    app, seen = flaky_gateway([(502, "text/html", b"<html><h1>502 Bad Gateway</h1></html>")])

    async def go(url: str):
        async with ServiceClient(url, retries=2, backoff_s=0.01) as client:
            await client.call(PROPOSE, policy_request(admin_page))

    with running_server(app) as url, pytest.raises(ServiceUnavailableError) as caught:
        run(go(url))
    assert (caught.value.status, caught.value.kind) == (502, "http")
    assert "502 Bad Gateway" in caught.value.detail
    assert len(seen) == 3


def test_unavailability_followed_by_an_answer_succeeds(admin_page):
    ok = PolicyResponse(candidates=[], prompt_version="v1-test").model_dump_json().encode()
    unavailable = b'{"detail": "model backend failed: warming up", "kind": "backend_unavailable"}'
    app, seen = flaky_gateway([(503, "application/json", unavailable), (200, "application/json", ok)])

    async def go(url: str):
        async with ServiceClient(url, retries=2, backoff_s=0.01) as client:
            return await client.call(PROPOSE, policy_request(admin_page))

    with running_server(app) as url:
        resp = run(go(url))
    assert resp.prompt_version == "v1-test"
    assert len(seen) == 2


def test_a_model_server_slower_than_the_services_timeout_is_a_504_timeout_naming_the_setting(admin_page):
    """Issue 12: the policy service's own model call times out; the worker hears a timeout of the
    policy with the limit and the setting that raises it, not "unavailable", and nothing is re-sent."""
    asked: list[str] = []

    async def slow_completions(request: Request) -> Response:
        asked.append(request.url.path)
        await asyncio.sleep(2)
        return Response("{}", media_type="application/json")

    model_server = Starlette(routes=[Route("/v1/chat/completions", slow_completions, methods=["POST"])])
    with running_server(model_server) as model_url:
        from common.llm import OpenAIBackend
        from common.settings import PolicySettings
        from services.app import create_app
        from services.policy.role import Policy

        settings = PolicySettings()
        backend = OpenAIBackend(f"{model_url}/v1", "slow", timeout_s=0.3, max_retries=3)
        with running_server(create_app("policy", Policy(backend, settings), settings)) as service_url:
            answer = httpx.post(
                f"{service_url}/v1/propose",
                content=policy_request(admin_page).model_dump_json(),
                headers={"Content-Type": "application/json"},
                timeout=30,
            )

            async def go():
                async with ServiceClient(service_url, timeout=30) as client:
                    await client.call(PROPOSE, policy_request(admin_page))

            with pytest.raises(ServiceTimeoutError) as caught:
                run(go())
    assert answer.status_code == 504
    body = answer.json()
    assert body["kind"] == "timeout"
    assert "within 0.3 s" in body["detail"] and "WEBSYNTH_POLICY__LLM__TIMEOUT_S" in body["detail"]
    assert not isinstance(caught.value, ServiceUnavailableError) and caught.value.status == 504
    assert asked == ["/v1/chat/completions"] * 2  # one request per call: a timeout is not re-sent


def test_healthz_is_ready_only_when_the_backend_answers_and_live_whenever_the_process_does():
    """Issue 12: a policy service whose model server is down (or still loading) is live but not ready,
    and says which server; the worker waits on readiness before a job."""
    from common.llm import OpenAIBackend
    from common.settings import PolicySettings
    from services.app import create_app
    from services.policy.role import Policy

    with socket.socket() as closed:
        closed.bind(("127.0.0.1", 0))
        nowhere = f"http://127.0.0.1:{closed.getsockname()[1]}/v1"
    loading = [True]

    async def models(_: Request) -> Response:
        if loading[0]:
            return Response('{"detail": "loading"}', status_code=503, media_type="application/json")
        return Response('{"data": [{"id": "m"}]}', media_type="application/json")

    model_server = Starlette(routes=[Route("/v1/models", models)])
    with running_server(model_server) as model_url:
        for base, expect in ((nowhere, "does not answer"), (f"{model_url}/v1", "HTTP 503")):
            app = create_app("policy", Policy(OpenAIBackend(base, "m"), PolicySettings()), PolicySettings())
            loading[0] = True
            with running_server(app) as url:
                ready = httpx.get(f"{url}/healthz", timeout=10)
                live = httpx.get(f"{url}/healthz/live", timeout=10)
                assert live.json() == {"status": "ok", "role": "policy"}
                loading[0] = False
                again = httpx.get(f"{url}/healthz", timeout=10)
            assert ready.status_code == 503 and ready.json()["kind"] == "not_ready"
            assert base in ready.json()["detail"] and expect in ready.json()["detail"]
            assert ready.headers["Retry-After"] == "5"
            if base != nowhere:  # the model loaded: ready
                assert again.status_code == 200 and again.json()["backend"] == "openai"
