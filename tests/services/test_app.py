"""The three services as real uvicorn processes, called over HTTP: endpoints, batches, health,
metrics, auth, limits and every bad-input answer (a 4xx with a reason, never a 500)."""

from __future__ import annotations

import httpx
import pytest

from tests.helpers.models import tiny_qwen2_checkpoint


def auth(service) -> dict[str, str]:
    return {"Authorization": f"Bearer {service.token}"} if service.token else {}


def post(service, path: str, body: object, **kwargs: object) -> httpx.Response:
    headers = {**auth(service), **kwargs.pop("headers", {})}  # type: ignore[dict-item]
    return httpx.post(f"{service.base_url}{path}", json=body, headers=headers, timeout=30, **kwargs)


def assert_error(response: httpx.Response, status: int, kind: str, *fragments: str) -> dict:
    assert response.status_code == status, response.text
    body = response.json()
    assert body["kind"] == kind
    for fragment in fragments:
        assert fragment in body["detail"]
    return body


def policy_body(page, **extra: object) -> dict:
    return {"objective": page.objective, "observation": page.observation, "url": page.url, **extra}


def wm_body(page, action: str, **extra: object) -> dict:
    return {"observation": page.observation, "url": page.url, "action": action, **extra}


# --- health, docs ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("fixture", "role", "model"),
    [
        ("policy_service", "policy", "scripted-policy"),
        ("world_model_service", "world_model", "scripted-world-model"),
        ("reward_service", "reward", "scripted-reward"),
    ],
)
def test_healthz_reports_role_backend_and_model_without_a_token(request, fixture, role, model):
    service = request.getfixturevalue(fixture)
    response = httpx.get(f"{service.base_url}/healthz", timeout=10)
    assert response.status_code == 200
    assert response.json() == {"status": "ok", "role": role, "backend": "scripted", "model": model}


def test_openapi_docs_list_the_single_and_batch_endpoints(policy_service, reward_service):
    assert httpx.get(f"{policy_service.base_url}/docs", timeout=10).status_code == 200
    paths = httpx.get(f"{policy_service.base_url}/openapi.json", timeout=10).json()["paths"]
    assert {"/v1/propose", "/v1/propose/batch", "/healthz", "/metrics"} <= set(paths)
    reward_paths = httpx.get(f"{reward_service.base_url}/openapi.json", timeout=10).json()["paths"]
    assert {"/v1/score", "/v1/score/batch", "/v1/reflect", "/v1/reflect/batch"} <= set(reward_paths)


# --- the verbs -------------------------------------------------------------------------------------


def test_propose_returns_distinct_candidates_and_metrics_count_the_call(metric, policy_service, admin_page):
    before_requests = metric(policy_service, "http_requests_total", handler="/v1/propose", status="200")
    before_prompt = metric(policy_service, "websynth_prompt_tokens_total")
    before_completion = metric(policy_service, "websynth_completion_tokens_total")

    response = post(policy_service, "/v1/propose", policy_body(admin_page, seed=1))
    assert response.status_code == 200, response.text
    body = response.json()
    a, b, field = admin_page.ids[:3]
    assert [c["action"] for c in body["candidates"]] == [
        f"click [{a}]",
        f"type [{field}] [Zing Jump Rope] [0]",
        f"hover [{b}]",
    ]
    assert body["candidates"][0]["reasoning"] == "Reports first."
    assert body["shortfall"] is None

    usage = body["usage"]
    assert metric(policy_service, "http_requests_total", handler="/v1/propose", status="200") == (
        before_requests + 1
    )
    assert metric(policy_service, "websynth_prompt_tokens_total") == before_prompt + usage["prompt_tokens"]
    assert metric(policy_service, "websynth_completion_tokens_total") == (
        before_completion + usage["completion_tokens"]
    )
    assert metric(policy_service, "http_request_duration_seconds_count", handler="/v1/propose") >= 1


def test_a_shortfall_is_answered_and_its_parse_failures_counted(metric, policy_service, admin_page):
    before = metric(policy_service, "websynth_parse_failures_total", kind="malformed_action")
    response = post(policy_service, "/v1/propose", policy_body(admin_page, objective="NOTHING-USEFUL"))
    assert response.status_code == 200
    body = response.json()
    assert body["candidates"] == []
    assert body["shortfall"]["malformed"] == body["shortfall"]["replies"] == 8  # 4 samples x 2 rounds
    assert metric(policy_service, "websynth_parse_failures_total", kind="malformed_action") == before + 8


def test_predict_returns_the_page_and_the_models_url(world_model_service, admin_page, forum_page):
    response = post(world_model_service, "/v1/predict", wm_body(admin_page, f"click [{admin_page.ids[0]}]"))
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["observation"] == forum_page.observation
    assert (body["url"], body["url_source"]) == ("http://forum.example/f/pics", "model")


def test_predict_url_answers_the_url_first_and_predict_continues_its_draft(
    world_model_service, admin_page, forum_page
):
    body = wm_body(admin_page, f"click [{admin_page.ids[0]}]")
    guess = post(world_model_service, "/v1/predict_url", body)
    assert guess.status_code == 200, guess.text
    first = guess.json()
    assert (first["url"], first["url_source"], first["observation"]) == (
        "http://forum.example/f/pics",
        "model",
        None,
    )
    assert first["draft"].endswith("In summary, the next web page observation is")
    page = post(world_model_service, "/v1/predict", {**body, "draft": first["draft"]})
    assert page.status_code == 200, page.text
    assert (page.json()["observation"], page.json()["url"], page.json()["note"]) == (
        forum_page.observation,
        "http://forum.example/f/pics",
        "",
    )
    batch = post(world_model_service, "/v1/predict_url/batch", {"items": [body, body]})
    assert [item["result"]["url"] for item in batch.json()["results"]] == ["http://forum.example/f/pics"] * 2


def test_score_and_reflect(reward_service, admin_page, forum_page):
    score = post(
        reward_service,
        "/v1/score",
        {"objective": admin_page.objective, "observation": forum_page.observation},
    )
    assert score.status_code == 200, score.text
    assert (score.json()["score"], score.json()["value"]) == (4, 0.75)
    reflection = post(reward_service, "/v1/reflect", {
        "objective": admin_page.objective, "parent_observation": admin_page.observation,
        "failed_action": f"click [{admin_page.ids[1]}]", "failed_observation": forum_page.observation,
    })  # fmt: skip
    assert reflection.status_code == 200, reflection.text
    assert reflection.json()["reflection"] == "The forum holds no sales data; the reports do."


# --- batches ---------------------------------------------------------------------------------------


def test_a_failing_item_fails_only_itself(metric, world_model_service, admin_page, forum_page):
    items = [
        wm_body(admin_page, f"click [{admin_page.ids[0]}]"),
        wm_body(admin_page, f"click [{admin_page.ids[1]}]", objective="GARBAGE"),
        wm_body(admin_page, "clik [12]"),
        wm_body(admin_page, "goto [http://forum.example/forums]"),
    ]
    before = metric(world_model_service, "websynth_parse_failures_total", kind="malformed_page")
    response = post(world_model_service, "/v1/predict/batch", {"items": items})
    assert response.status_code == 200, response.text
    results = response.json()["results"]
    assert [r["ok"] for r in results] == [True, False, False, True]
    assert results[0]["result"]["observation"] == forum_page.observation
    assert results[1]["error"].startswith("model_output: world model gave no usable page in 2 attempts")
    assert results[1]["usage"]["calls"] == 2 and results[1]["usage"]["completion_tokens"] > 0
    assert results[2].get("usage") is None  # refused before any model call
    assert results[2]["error"].startswith("invalid_input: action 'clik [12]' is not a WebArena action")
    assert results[3]["result"]["url"] == "http://forum.example/forums"
    # the usage of the batch covers the successes and the failed model calls alike (1 + 2 + 0 + 1)
    assert response.json()["usage"]["calls"] == 4
    assert metric(world_model_service, "websynth_parse_failures_total", kind="malformed_page") == before + 2


def test_policy_batch_keeps_the_order_of_its_items(policy_service, admin_page, forum_page):
    response = post(
        policy_service, "/v1/propose/batch", {"items": [policy_body(forum_page), policy_body(admin_page)]}
    )
    assert response.status_code == 200, response.text
    first, second = (r["result"] for r in response.json()["results"])
    assert [c["action"] for c in first["candidates"]] == [f"click [{i}]" for i in forum_page.ids[:3]]
    assert second["candidates"][0]["action"] == f"click [{admin_page.ids[0]}]"


def test_score_batch(reward_service, admin_page, forum_page):
    items = [
        {"objective": admin_page.objective, "observation": forum_page.observation},
        {"objective": "NO-SCORE", "observation": forum_page.observation},
    ]
    response = post(reward_service, "/v1/score/batch", {"items": items})
    results = response.json()["results"]
    assert results[0]["ok"] and results[0]["result"]["score"] == 4
    assert not results[1]["ok"] and "no parsable score" in results[1]["error"]


def test_a_batch_over_the_limit_is_refused_with_the_limit(policy_service, admin_page):
    response = post(policy_service, "/v1/propose/batch", {"items": [policy_body(admin_page)] * 5})
    assert_error(response, 413, "too_large", "batch of 5 items exceeds the limit of 4")


def test_an_empty_batch_is_refused(policy_service):
    assert_error(post(policy_service, "/v1/propose/batch", {"items": []}), 422, "validation", "items")


# --- auth ------------------------------------------------------------------------------------------


def test_a_missing_or_wrong_token_is_refused_but_health_and_metrics_stay_open(
    metric, world_model_service, admin_page
):
    url = f"{world_model_service.base_url}/v1/predict"
    body = wm_body(admin_page, "go_back")
    before = metric(world_model_service, "http_requests_total", handler="/v1/predict", status="401")
    missing = httpx.post(url, json=body, timeout=10)
    assert_error(missing, 401, "unauthorized", "missing bearer token")
    assert missing.headers["www-authenticate"] == "Bearer"
    wrong = httpx.post(url, json=body, headers={"Authorization": "Bearer nope"}, timeout=10)
    assert_error(wrong, 401, "unauthorized", "invalid bearer token")
    batch = httpx.post(f"{url}/batch", json={"items": [body]}, timeout=10)
    assert_error(batch, 401, "unauthorized")
    assert (
        metric(world_model_service, "http_requests_total", handler="/v1/predict", status="401")
        == before + 2
    )
    assert httpx.get(f"{world_model_service.base_url}/metrics", timeout=10).status_code == 200


# --- bad input -------------------------------------------------------------------------------------


def test_a_missing_field_is_named(policy_service, admin_page):
    response = post(policy_service, "/v1/propose", {"observation": admin_page.observation})
    assert_error(response, 422, "validation", "objective: Field required")


def test_an_out_of_range_field_is_named(policy_service, admin_page):
    response = post(policy_service, "/v1/propose", policy_body(admin_page, k=0))
    assert_error(response, 422, "validation", "k: Input should be greater than or equal to 1")


def test_a_body_that_is_not_json_is_refused(policy_service):
    response = httpx.post(
        f"{policy_service.base_url}/v1/propose",
        content=b'{"objective": "x", "observation": ',
        headers={**auth(policy_service), "Content-Type": "application/json"},
        timeout=10,
    )
    assert_error(response, 422, "validation", "not valid JSON")


@pytest.mark.parametrize(
    ("content", "content_type"),
    [(b"[]", "application/json"), (b'{"objective": "x"}', "text/plain"), (b"", "")],
)
def test_a_body_that_is_no_json_object_is_refused(policy_service, content, content_type):
    response = httpx.post(
        f"{policy_service.base_url}/v1/propose",
        content=content,
        headers={**auth(policy_service), "Content-Type": content_type},
        timeout=10,
    )
    assert_error(response, 422, "validation", "the body must be a JSON object")


def test_an_observation_that_is_no_tree_is_refused(policy_service):
    response = post(policy_service, "/v1/propose", {"objective": "x", "observation": "Service Unavailable"})
    assert_error(response, 422, "invalid_input", "observation has no elements")


@pytest.mark.parametrize(
    ("action", "fragment"),
    [("clik [12]", "unknown action 'clik'"), ("type [12]", "type"), ("click [99999999]", "not on the page")],
)
def test_an_unusable_action_is_refused_with_the_problem(world_model_service, admin_page, action, fragment):
    response = post(world_model_service, "/v1/predict", wm_body(admin_page, action))
    assert_error(response, 422, "invalid_input", fragment)


def test_a_body_over_the_limit_is_refused_before_parsing(policy_service, admin_page):
    big = policy_body(admin_page, objective="x" * 70_000)
    assert_error(
        post(policy_service, "/v1/propose", big), 413, "too_large", "exceeds the limit of 64000 bytes"
    )


def test_a_chunked_body_over_the_limit_is_refused_too(policy_service):
    def chunks():
        yield b'{"objective": "'
        for _ in range(100):
            yield b"x" * 1000
        yield b'", "observation": "x"}'

    response = httpx.post(
        f"{policy_service.base_url}/v1/propose",
        content=chunks(),
        headers={**auth(policy_service), "Content-Type": "application/json"},
        timeout=10,
    )
    assert_error(response, 413, "too_large")


def test_unknown_paths_and_methods_answer_with_an_error_body(metric, policy_service):
    assert_error(httpx.get(f"{policy_service.base_url}/v1/nothing", timeout=10), 404, "http", "Not Found")
    assert_error(httpx.get(f"{policy_service.base_url}/v1/propose", timeout=10), 405, "http")
    assert metric(policy_service, "http_requests_total", handler="other", status="404") >= 1


# --- the model misbehaving -------------------------------------------------------------------------


def test_malformed_model_output_is_a_502_with_the_reason(world_model_service, admin_page):
    response = post(world_model_service, "/v1/predict", wm_body(admin_page, "go_back", objective="GARBAGE"))
    body = assert_error(response, 502, "model_output", "world model gave no usable page in 2 attempts")
    # the two unparsable replies still cost their tokens, and the answer says how many (issue 12)
    assert body["usage"]["calls"] == 2 and body["usage"]["completion_tokens"] > 0
    assert body["usage"]["prompt_tokens"] > 0


def test_a_failing_backend_is_a_503_with_the_reason(policy_service, admin_page):
    response = post(
        policy_service, "/v1/propose", policy_body(admin_page, objective="an unscripted objective")
    )
    assert_error(response, 503, "backend_unavailable", "no scripted rule matched")


def test_a_prompt_beyond_the_models_context_is_a_422_with_the_reason(app_server, tmp_path, forum_page):
    """A real checkpoint behind the service: the transformers backend refuses an over-long prompt."""
    env = {
        "WEBSYNTH_POLICY__LLM__BACKEND": "transformers",
        "WEBSYNTH_POLICY__LLM__MODEL_PATH": str(tiny_qwen2_checkpoint()),
        "WEBSYNTH_POLICY__LLM__MAX_MODEL_LEN": "512",
    }
    with app_server("services.app:policy_from_env", env, tmp_path) as url:
        health = httpx.get(f"{url}/healthz", timeout=10).json()
        response = httpx.post(f"{url}/v1/propose", json=policy_body(forum_page), timeout=60)
    assert health["backend"] == "transformers"
    assert_error(response, 422, "unservable", "exceeds the model's context of 512 tokens")
