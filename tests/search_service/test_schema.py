"""The schema: Alembic builds it on fresh Postgres and SQLite, it matches the models, it is enforced."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect, select, text
from sqlalchemy.exc import IntegrityError

from common.db import Base, CollectionRun, Transition, make_engine, session_factory, transaction
from common.db.migrate import upgrade
from services.search.jobs import Job, Node

ROOT = Path(__file__).resolve().parents[2]
TABLES = {
    "jobs", "nodes", "trajectories", "model_calls", "collection_runs", "transitions",
    "eval_runs", "eval_episodes", "eval_steps", "alembic_version",
}


def test_upgrade_head_creates_every_table_on_fresh_postgres(empty_pg_url: str) -> None:
    engine = make_engine(empty_pg_url)
    assert set(inspect(engine).get_table_names()) == set()
    upgrade(empty_pg_url)
    inspector = inspect(engine)
    assert set(inspector.get_table_names()) == TABLES
    node_columns = {c["name"] for c in inspector.get_columns("nodes")}
    assert {"job_id", "node_index", "parent_index", "depth", "observation", "visits", "value"} <= node_columns
    uniques = {tuple(u["column_names"]) for u in inspector.get_unique_constraints("nodes")}
    assert ("job_id", "node_index") in uniques
    transition_uniques = {tuple(u["column_names"]) for u in inspector.get_unique_constraints("transitions")}
    assert ("content_hash",) in transition_uniques
    with engine.connect() as conn:
        # the migration and the models describe the same schema (what `alembic check` verifies)
        diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
    engine.dispose()
    assert diff == []


def test_upgrade_head_on_sqlite_for_the_embedded_demo(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'websynth.db'}"
    upgrade(url)
    engine = make_engine(url)
    assert set(inspect(engine).get_table_names()) == TABLES
    sessions = session_factory(engine)
    with transaction(sessions) as s:
        s.add(Job(id="j1", objective="o", start_observation="[1] RootWebArea 'x'"))
    with transaction(sessions) as s:
        s.add(Node(job_id="j1", node_index=0, observation="p"))
    with pytest.raises(IntegrityError), transaction(sessions) as s:
        s.add(Node(job_id="j1", node_index=0, observation="p again"))
    with sessions() as s:
        assert s.scalars(select(Node.observation)).all() == ["p"]
    engine.dispose()


def test_node_index_is_unique_per_job_and_parents_must_exist(sessions) -> None:
    with transaction(sessions) as s:
        s.add_all([Job(id=j, objective="o", start_observation="p") for j in ("a", "b")])
    with transaction(sessions) as s:
        s.add_all([Node(job_id=j, node_index=0, observation="p") for j in ("a", "b")])
    with pytest.raises(IntegrityError), transaction(sessions) as s:
        s.add(Node(job_id="a", node_index=0, observation="duplicate"))
    with pytest.raises(IntegrityError), transaction(sessions) as s:
        s.add(Node(job_id="a", node_index=5, parent_index=4, depth=1, observation="orphan"))
    with sessions() as s:
        assert s.scalars(select(Node.job_id).order_by(Node.job_id)).all() == ["a", "b"]


def test_transition_content_hash_is_unique_and_seen_count_defaults_to_one(sessions) -> None:
    def transition(run_id: str) -> Transition:
        return Transition(
            run_id=run_id,
            episode_index=0,
            step_index=0,
            observation_before="a",
            action="click [1]",
            observation_after="b",
            content_hash="h" * 64,
        )

    with transaction(sessions) as s:
        s.add(CollectionRun(id="r", seed=1))
    with transaction(sessions) as s:
        s.add(transition("r"))
    with pytest.raises(IntegrityError), transaction(sessions) as s:
        s.add(transition("r"))
    with sessions() as s:
        assert s.scalars(select(Transition.seen_count)).all() == [1]


def test_job_status_is_constrained(sessions) -> None:
    with pytest.raises(IntegrityError), transaction(sessions) as s:
        s.add(Job(objective="o", start_observation="p", status="exploded"))


def test_alembic_cli_with_x_url_upgrades_and_finds_no_drift(empty_pg_url: str) -> None:
    def alembic(*args: str) -> subprocess.CompletedProcess[str]:
        command = [sys.executable, "-m", "alembic", "-x", f"url={empty_pg_url}", *args]
        return subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=60)

    upgraded = alembic("upgrade", "head")
    assert upgraded.returncode == 0, upgraded.stderr
    assert "Running upgrade  -> 0001" in upgraded.stderr
    check = alembic("check")
    assert check.returncode == 0, check.stderr
    assert "No new upgrade operations detected" in check.stdout + check.stderr


def test_jobs_stored_before_the_parallel_knob_keep_one_leaf_per_batch(empty_pg_url: str) -> None:
    upgrade(empty_pg_url, "0001")
    engine = make_engine(empty_pg_url)
    columns = "objective, start_url, start_observation, status, cancel_requested, attempts, iterations, " \
        "node_count, best_value, prompt_tokens, completion_tokens, cache_hits, cache_misses, model_calls, " \
        "model_failures, search_time_s, trajectory_count, created_at, updated_at"  # fmt: skip
    with engine.begin() as conn:  # rows as the schema of revision 0001 has them
        for status in ("queued", "running", "succeeded"):
            conn.execute(
                text(f"INSERT INTO jobs (id, settings, {columns}) VALUES (:id, :settings, 'o', '', 'p', "
                     ":status, false, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, now(), now())"),
                {"id": status, "status": status, "settings": '{"k": 3}'},
            )  # fmt: skip
    upgrade(empty_pg_url)
    with session_factory(engine)() as s:
        stored = {status: s.get(Job, status).settings for status in ("queued", "running", "succeeded")}
    engine.dispose()
    # an unfinished job resumes building the tree it started one leaf at a time; a finished one is left
    one_leaf = {"k": 3, "parallel": 1}
    assert stored == {"queued": one_leaf, "running": one_leaf, "succeeded": {"k": 3}}
