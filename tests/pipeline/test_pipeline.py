"""The closed loop's mechanics on the tiny random model: one MiniWoB++ task, a handful of seeds.

The tiny model's text is noise, so what this checks is that every stage runs on the real parts
(browser, collector, trainer, model services, WebMCTS, the evaluation harness), stores its artifact
where the rest of the system keeps it, that the report names each one, and that a rerun skips
every finished stage. Results are not checked: they are the real run's business.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch
import yaml
from sqlalchemy import func, select

from common.db import CollectionRun, EvalRun, Transition, make_engine, session_factory
from common.llm import ScriptedBackend
from pipeline.config import PipelineConfig, PipelineConfigError, load_pipeline_config
from pipeline.run import run_pipeline, stage_names
from services.openai_compat import create_app
from services.search.jobs.tables import Job
from tests.helpers.models import tiny_qwen2_checkpoint
from tests.helpers.servers import running_server
from tests.search_service.databases import create_database, drop_database
from training.textui import KINDS


@pytest.fixture
def pg_url() -> Iterator[str]:
    url = create_database()
    yield url
    drop_database(url)


def mechanics_config(tmp_path: Path, database_url: str) -> PipelineConfig:
    return PipelineConfig.model_validate(
        {
            "name": "mechanics",
            "base_model": str(tiny_qwen2_checkpoint()),
            "out_dir": str(tmp_path / "runs"),
            "database_url": database_url,
            "report_path": str(tmp_path / "docs" / "loop.md"),
            "threads": 1,
            "context": 4096,  # the tiny model's 2,048 positions hold no policy prompt in its tokens
            "tasks": ["click-test"],
            "collect": {"first_seed": 0, "seeds": 6, "steps_per_episode": 2, "holdout_every": 3},
            "train": {
                "max_length": 3072,  # the tiny tokenizer spends ~2,200 tokens on a reward row
                "lora_r": 4,
                "world_model_steps": 2,
                "reward_steps": 2,
                "policy_steps": 2,
                "eval_fraction": 0.0,
            },
            "fidelity": {"transitions": 2, "max_tokens": 32},
            "reward": {"episodes": 2, "max_tokens": 16},
            "synthesis": {
                "first_seed": 100,
                "seeds_per_task": 1,
                "iterations": 2,
                "max_depth": 2,
                "parallel": 1,
                "k": 2,
                "policy_max_tokens": 128,
                "world_model_max_tokens": 32,
                "reward_max_tokens": 16,
            },
            "eval": {"seeds_per_task": 2, "max_steps": 2, "max_tokens": 128},
        }
    )


def test_every_stage_leaves_its_artifact_and_the_report_names_it(tmp_path: Path, pg_url: str) -> None:
    torch.set_num_threads(1)
    config = mechanics_config(tmp_path, pg_url)
    result = run_pipeline(config)
    stages = result.stages
    report = result.report.read_text(encoding="utf-8")

    # collect: the collection run and its transitions are rows; the episodes carry the real reward
    collect = stages["collect"]
    engine = make_engine(pg_url)
    try:
        with session_factory(engine)() as session:
            run = session.get(CollectionRun, collect["collection_run"])
            assert run is not None and run.status == "succeeded"
            stored = session.execute(
                select(func.count()).select_from(Transition).where(Transition.run_id == run.id)
            ).scalar_one()
            assert stored == collect["transitions"] > 0
            jobs = session.execute(select(Job.id)).scalars().all()
            eval_runs = session.execute(select(EvalRun.id, EvalRun.status)).all()
    finally:
        engine.dispose()
    episodes = [json.loads(line) for line in Path(collect["episodes_file"]).read_text().splitlines()]
    assert len(episodes) == 6 and all("raw_reward" in e and e["task_id"] == "click-test" for e in episodes)
    assert collect["collection_run"] in report

    # the world model and the reward model: datasets and adapters on disk, named in the report
    for name in ("world-model", "reward"):
        record = stages[name]
        assert Path(record["dataset"]).is_file() and record["rows"] > 0
        assert (Path(record["adapter"]) / "adapter_config.json").is_file()
        assert record["adapter"] in report and record["dataset"] in report
    assert stages["fidelity"]["transitions"] == 2
    assert stages["fidelity"]["copy_floor"]["transitions"] == 2
    assert stages["agreement"]["episodes"] == 2
    assert "World-model fidelity" in report and "Reward model against the real reward" in report

    # synthesis: one search job per (task, seed), stored in the jobs table, and its export file
    synth = stages["synthesize"]
    assert set(synth["jobs"]) == {"click-test:100"}
    job = synth["jobs"]["click-test:100"]
    assert job["id"] in jobs and job["status"] in ("succeeded", "failed")
    assert job["id"] in report
    assert Path(synth["export"]).is_file() and synth["export"] in report

    # the policy datasets and adapters: equal sizes; a condition without samples is said so
    data = stages["policy-data"]
    sizes = {ds["samples"] for ds in data["datasets"].values()}
    assert len(sizes) <= 1
    for condition in ("synthetic", "real", "mixed"):
        if condition in data["datasets"]:
            trained = stages[f"train-{condition}"]
            assert (Path(trained["adapter"]) / "adapter_config.json").is_file()
            assert trained["adapter"] in report
        else:
            assert stages.get(f"train-{condition}") is None
            assert "not trained (no samples)" in report

    # evaluation: the base model and every trained condition on held-out seeds, as eval runs
    evaluated = [c for c in ("base", "synthetic", "real", "mixed") if stages.get(f"eval-{c}")]
    assert "base" in evaluated
    for condition in evaluated:
        record = stages[f"eval-{condition}"]
        assert record["episodes"] == 2
        assert (record["eval_run"], "succeeded") in [tuple(r) for r in eval_runs]
        assert record["eval_run"] in report
    assert (tmp_path / "docs" / "loop.md").read_text(encoding="utf-8") == report

    # a rerun skips every finished stage and changes nothing
    again = run_pipeline(config)
    assert set(again.skipped) == {n for n in stage_names(config) if stages.get(n) is not None}
    assert json.dumps(again.stages, sort_keys=True) == json.dumps(stages, sort_keys=True)


def test_a_config_with_seeds_off_the_train_split_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("name: bad\ntasks: [click-test]\ncollect: {first_seed: 190, seeds: 20}\n")
    with pytest.raises(PipelineConfigError, match="collect seeds must be train seeds"):
        load_pipeline_config(path)
    path.write_text("name: bad\ntasks: [click-link]\n")
    with pytest.raises(PipelineConfigError, match="not in the MiniWoB"):
        load_pipeline_config(path)


def test_the_report_shows_pending_stages_and_keeps_the_reading_below_its_mark(tmp_path: Path) -> None:
    from pipeline.report import READING_MARK, write_report

    config = mechanics_config(tmp_path, "sqlite://")
    path = tmp_path / "report.md"
    write_report(config, {}, path)
    first = path.read_text(encoding="utf-8")
    assert "| click-test | pending |" in first and first.endswith(READING_MARK)
    path.write_text(first + "\nThe reading.\n", encoding="utf-8")
    write_report(config, {"collect": None}, path)
    assert path.read_text(encoding="utf-8").endswith(READING_MARK + "\nThe reading.\n")


def test_agreement_episodes_take_each_task_in_turn() -> None:
    from collection.miniwob import MiniWoBEpisode
    from pipeline.reward import balanced

    episodes = [MiniWoBEpisode(task, seed, "") for task in ("a", "b", "c") for seed in range(4)]
    chosen = balanced(episodes, 7)
    assert [(e.task_id, e.seed) for e in chosen] == [
        ("a", 0), ("b", 0), ("c", 0), ("a", 1), ("b", 1), ("c", 1), ("a", 2)
    ]  # fmt: skip
    assert len(balanced(episodes[:2], 5)) == 2


TEACHER_REPLY = (
    "Let's think step-by-step. The page holds one button. The functionality of this element is to "
    "end the task. In summary, the web page now displays the next task."
)
JUDGE_REPLY = "Reason: the button was clicked.\nScore: 5"


def fake_teacher(messages, *, n, seed, temperature):  # type: ignore[no-untyped-def]
    return [TEACHER_REPLY] * n


def fake_judge(messages, *, n, seed, temperature):  # type: ignore[no-untyped-def]
    return [JUDGE_REPLY] * n


def test_a_teacher_adds_stage_1_and_a_judge_replaces_the_reward_model(
    tmp_path: Path, pg_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The teacher and the judge are OpenAI-compatible endpoints reached by the openai backend over
    HTTP: the project's own server (``websynth serve openai``'s app) with scripted replies behind
    it (FakeTeacher, FakeJudge), their keys read from the environment as a config file names them.
    The teacher's TextUI rows become stage 1 of the policy adapter, the judge scores agreement and
    the search, and no reward adapter is trained."""
    torch.set_num_threads(1)
    monkeypatch.setenv("WEBSYNTH_TEST_TEACHER_KEY", "teacher-key")
    monkeypatch.setenv("WEBSYNTH_TEST_JUDGE_KEY", "judge-key")
    teacher = ScriptedBackend(fake_teacher, model="fake-teacher")
    teacher_app = create_app(teacher, "fake-teacher", api_key="teacher-key")
    judge_app = create_app(ScriptedBackend(fake_judge, model="fake-judge"), "fake-judge", api_key="judge-key")
    with running_server(teacher_app) as teacher_url, running_server(judge_app) as judge_url:
        base = mechanics_config(tmp_path, pg_url).model_dump(mode="json")
        raw = {
            **base,
            "name": "with-teacher-and-judge",
            "report_path": None,
            "fidelity": {"transitions": 0},
            "eval": {**base["eval"], "conditions": ["base", "real"]},
            "train": {**base["train"], "textui_steps": 2},
            "teacher": {
                "backend": "openai",
                "base_url": f"{teacher_url}/v1",
                "model": "fake-teacher",
                "api_key": "${WEBSYNTH_TEST_TEACHER_KEY}",
            },
            "judge": {
                "backend": "openai",
                "base_url": f"{judge_url}/v1",
                "model": "fake-judge",
                "api_key": "${WEBSYNTH_TEST_JUDGE_KEY}",
            },
        }
        path = tmp_path / "loop.yaml"
        path.write_text(yaml.safe_dump(raw), encoding="utf-8")
        config = load_pipeline_config(path)
        assert config.teacher is not None and config.teacher.api_key == "teacher-key"
        assert stage_names(config)[:3] == ["collect", "textui", "world-model"]
        result = run_pipeline(config)
        stages, report = result.stages, result.report.read_text(encoding="utf-8")

        textui = stages["textui"]
        assert textui["teacher"] == "openai/fake-teacher" and textui["rows"] > 0
        assert [Path(f).stem for f in textui["files"]] == list(KINDS)  # the paper's order
        assert (Path(textui["dir"]) / "README.md").is_file()  # the dataset card
        assert textui["dir"] in report and "openai/fake-teacher" in report

        assert stages["reward"]["adapter"] is None and stages["reward"]["judge"] == "openai/fake-judge"
        assert not (result.run_dir / "adapters" / "reward").exists()
        agreement = stages["agreement"]
        assert agreement["episodes"] == 2 and agreement["failed"] == 0
        assert [r["score"] for r in agreement["rows"]] == [5, 5]  # the judge's verdicts, not a model's
        assert "the LLM judge `openai/fake-judge`" in report

        trained = stages["train-real"]
        assert trained["stage1"]["name"] == "textui" and trained["stage1"]["steps"] == 2
        assert (Path(trained["adapter"]) / "adapter_config.json").is_file()
        assert "after stage 1 textui" in report
