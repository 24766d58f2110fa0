"""REST listing of evaluation runs and their results inside the search API, behind its bearer token."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from common.settings import Settings
from evaluation.runner import create_run
from evaluation.spec import PolicySpec, RunSpec
from evaluation.store import EvalStore
from evaluation.task import Episode, EpisodeStep, StopReason, Verdict
from services.search.api import create_app

TOKEN = "eval-secret"


def stored_run(store: EvalStore, settings: Settings) -> str:
    """A MiniWoB run of two problems, three trials each, with hand-made episodes (no browser needed)."""
    spec = RunSpec(
        suite="miniwob",
        policy=PolicySpec(kind="oracle"),
        tasks=["click-button", "enter-text"],
        seeds_per_task=1,
        trials=3,
    )
    run_id = create_run(store, settings, spec)
    view = store.view(run_id)
    wins = {("click-button", 0), ("enter-text", 0), ("enter-text", 2)}
    for key in view.episode_keys():
        won = (key.task_id, key.trial) in wins
        episode = Episode(
            suite="miniwob",
            task_id=key.task_id,
            seed=key.seed,
            trial=key.trial,
            objective='Click on the "ONE" button.',
            start_url="http://127.0.0.1/miniwob/x.html",
            steps=[
                EpisodeStep(
                    index=0, url="http://127.0.0.1/", observation="[1] RootWebArea 'x'", action="click [5]"
                )
            ],
            stop_reason=StopReason.ENDED,
            verdict=Verdict(
                score=float(won), success=won, reason="raw reward", details={"raw_reward": 1 if won else -1}
            ),
        )
        store.record_episode(view, episode, policy_seed=100 + key.trial)
    return run_id


@pytest.fixture
def api(settings: Settings) -> Iterator[TestClient]:
    app = create_app(
        settings.model_copy(update={"search": settings.search.model_copy(update={"auth_token": TOKEN})})
    )
    with TestClient(app) as client:
        client.headers["Authorization"] = f"Bearer {TOKEN}"
        yield client


def test_runs_are_listed_with_their_table_and_episodes(
    api: TestClient, store: EvalStore, settings: Settings
) -> None:
    run_id = stored_run(store, settings)
    page = api.get("/v1/eval/runs").json()
    assert page["total"] == 1 and page["runs"][0]["id"] == run_id
    assert page["runs"][0]["status"] == "succeeded" and page["runs"][0]["success_rate"] == pytest.approx(
        3 / 6
    )
    assert api.get("/v1/eval/runs", params={"suite": "webarena"}).json() == {"runs": [], "total": 0}

    detail = api.get(f"/v1/eval/runs/{run_id}").json()
    rows = {r["task_id"]: r for r in detail["table"]}
    assert list(rows) == ["click-button", "enter-text", "Overall"]
    assert rows["click-button"]["pass_at"] == {"1": pytest.approx(1 / 3), "3": 1.0}
    assert rows["enter-text"]["pass_at"]["1"] == pytest.approx(2 / 3)
    assert rows["Overall"]["successes"] == 3 and rows["Overall"]["episodes"] == 6
    assert 0 < rows["Overall"]["ci_low"] < 0.5 < rows["Overall"]["ci_high"] < 1

    episodes = api.get(f"/v1/eval/runs/{run_id}/episodes", params={"task_id": "enter-text"}).json()[
        "episodes"
    ]
    assert [(e["trial"], e["success"]) for e in episodes] == [(0, True), (1, False), (2, True)]
    one = api.get(f"/v1/eval/runs/{run_id}/episodes/enter-text/10000/2").json()
    assert one["policy_seed"] == 102 and one["step_list"][0]["action"] == "click [5]"
    assert one["verdict_details"] == {"raw_reward": 1}


def test_auth_and_missing_things(api: TestClient, store: EvalStore, settings: Settings) -> None:
    run_id = stored_run(store, settings)
    refused = api.get("/v1/eval/runs", headers={"Authorization": "Bearer wrong"})
    assert refused.status_code == 401
    assert api.get(f"/v1/eval/runs/{run_id}", headers={"Authorization": ""}).status_code == 401
    missing = api.get("/v1/eval/runs/nope")
    assert missing.status_code == 404 and missing.json()["kind"] == "not_found"
    assert api.get(f"/v1/eval/runs/{run_id}/episodes/enter-text/1/0").status_code == 404
    assert api.get(f"/v1/eval/runs/{run_id}/episodes/enter-text/1/-1").status_code == 422
    assert api.get("/v1/eval/runs", params={"limit": 0}).status_code == 422
