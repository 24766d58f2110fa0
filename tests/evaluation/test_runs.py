"""Runs in a fresh migrated Postgres database: every episode and step lands once, traces match the rows,
and a run that was stopped resumes with only its missing episodes."""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy import func, select

from common.db import EvalEpisode, EvalStep
from common.settings import Settings
from evaluation.executor import EpisodeExecutor, Played
from evaluation.runner import RunSpecError, create_run, run_local
from evaluation.spec import PolicySpec, RunSpec
from evaluation.store import EpisodeKey, EvalStore
from evaluation.traces import read_trace

pytestmark = pytest.mark.browser


def oracle_run(
    store: EvalStore, settings: Settings, trials: int = 3, name: str = "example-site-oracle"
) -> str:
    spec = RunSpec(suite="example-site", policy=PolicySpec(kind="scripted-agent", name=name), trials=trials)
    return create_run(store, settings, spec)


def test_a_run_stores_every_episode_and_step_and_its_traces(store: EvalStore, settings: Settings) -> None:
    run_id = oracle_run(store, settings)
    run = store.run(run_id)
    assert (run.status, run.episodes_total, run.max_steps, run.split) == ("queued", 3, 10, "test")
    assert run.config["parsing_failure_threshold"] == 3 and run.config["repeating_action_threshold"] == 3

    run_local(store, settings, run_id)

    run = store.run(run_id)
    assert (run.status, run.episodes_done, run.successes, run.errors) == ("succeeded", 3, 3, 0)
    assert run.started_at is not None and run.finished_at is not None
    episodes = store.episodes(run_id)
    assert [(e.trial, e.success, e.stop_reason, e.step_count) for e in episodes] == [
        (t, True, "stop", 4) for t in range(3)
    ]
    assert len({e.policy_seed for e in episodes}) == 3  # trials differ in the policy's seed
    detail = store.episode(run_id, EpisodeKey(episodes[0].task_id, 0, 0))
    assert [s.step_index for s in detail.steps] == [0, 1, 2, 3]
    assert detail.steps[-1].action == "stop [Dana Whitfield, Marcus Lee]"
    assert detail.answer == "Dana Whitfield, Marcus Lee" and detail.verdict_reason

    trace = read_trace(Path(detail.trace_path))
    head, steps = trace[0], trace[1:]
    assert head["schema"] == "websynth.eval_episode.v1" and head["record"] == "episode"
    assert (head["run_id"], head["success"], head["steps"], head["policy_seed"]) == (
        run_id,
        True,
        4,
        detail.policy_seed,
    )
    assert [s["action"] for s in steps] == [s.action for s in detail.steps]
    assert [s["observation"] for s in steps] == [s.observation for s in detail.steps]
    assert [s["url"] for s in steps] == [s.url for s in detail.steps]


def test_a_stored_episode_is_never_stored_twice(store: EvalStore, settings: Settings) -> None:
    run_id = oracle_run(store, settings, trials=1)
    view = store.view(run_id)
    executor = EpisodeExecutor(settings, store)
    try:
        key = view.episode_keys()[0]
        episode, seed = executor.run_trial(view, key)
        assert executor.store_trial(view, episode, seed, "worker-a") is True
        assert executor.store_trial(view, episode, seed, "worker-b") is False  # a redelivery
        assert executor.play(view, key) == Played(key, None, stored=False)  # skipped, not played
    finally:
        executor.close()
    with store.sessions() as session:
        assert session.scalar(select(func.count()).select_from(EvalEpisode)) == 1
        assert session.scalar(select(func.count()).select_from(EvalStep)) == 4
    run = store.run(run_id)
    assert (run.episodes_done, run.successes, run.status) == (1, 1, "succeeded")
    assert store.episodes(run_id)[0].worker_id == "worker-a"


def test_a_stopped_run_resumes_with_its_missing_episodes_only(store: EvalStore, settings: Settings) -> None:
    run_id = oracle_run(store, settings, trials=3)
    view = store.view(run_id)
    executor = EpisodeExecutor(settings, store)
    try:
        executor.play(view, view.episode_keys()[1])  # a run killed after one episode
        assert store.run(run_id).status == "queued"
        played: list[Played] = []
        run_local(store, settings, run_id, executor=executor, on_episode=played.append)
    finally:
        executor.close()
    assert [p.key.trial for p in played] == [0, 2] and all(p.stored for p in played)
    run = store.run(run_id)
    assert (run.status, run.episodes_done) == ("succeeded", 3)
    assert sorted(e.trial for e in store.episodes(run_id)) == [0, 1, 2]


def test_errored_episodes_can_be_played_again(store: EvalStore, settings: Settings) -> None:
    spec = RunSpec(
        suite="example-site", policy=PolicySpec(kind="service", url="http://127.0.0.1:9"), trials=2
    )
    run_id = create_run(store, settings, spec)
    run_local(store, settings, run_id)
    run = store.run(run_id)
    assert (run.status, run.episodes_done, run.errors, run.successes) == ("succeeded", 2, 2, 0)
    assert {e.stop_reason for e in store.episodes(run_id)} == {"policy_error"}
    assert store.delete_errored(run_id) == 2
    run = store.run(run_id)
    assert (run.status, run.episodes_done, run.errors) == ("running", 0, 0)
    assert len(store.pending(store.view(run_id))) == 2


def test_a_spec_the_suite_cannot_serve_is_refused(store: EvalStore, settings: Settings) -> None:
    with pytest.raises(RunSpecError, match="unknown suite 'nope'; known suites: example-site, miniwob"):
        create_run(store, settings, RunSpec(suite="nope", policy=PolicySpec(kind="oracle")))
    with pytest.raises(RunSpecError, match="no split 'dev'; its splits: heldout, train"):
        create_run(store, settings, RunSpec(suite="miniwob", split="dev", policy=PolicySpec(kind="oracle")))
    with pytest.raises(RunSpecError, match="no task click-buton"):
        create_run(
            store, settings, RunSpec(suite="miniwob", tasks=["click-buton"], policy=PolicySpec(kind="oracle"))
        )
    assert store.count_runs() == 0
