"""Training-ready exports of the demo's job (issue 11): trajectories that finish, records that fit
a trainer's context under SmolLM2's tokenizer, REST and CLI that agree, and a card that counts
what the file holds.

One demo run (scripted models, SQLite) serves every test; the search API runs over its database
on a real port and ``websynth export`` talks to it as a user's would.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from pathlib import Path

import httpx
import pytest
import yaml
from typer.testing import CliRunner

from cli.main import app
from common.db import make_engine, session_factory
from common.prompts import POLICY
from common.settings import Settings
from services.local_server import LocalServer
from services.search.api import create_app
from services.search.jobs import JobService
from tests.helpers.models import smollm2_checkpoint, tiny_qwen2_checkpoint

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
TOKEN = "export-secret"


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demo") / "out"
    result = CliRunner().invoke(app, ["demo", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


@pytest.fixture(scope="module")
def api(demo_dir: Path):
    """The search API over the demo's database, on a real port."""
    settings = Settings(_env_file=None, database_url=f"sqlite:///{demo_dir / 'websynth-demo.db'}")
    settings = settings.model_copy(
        update={"search": settings.search.model_copy(update={"auth_token": TOKEN})}
    )
    service = JobService(
        session_factory(make_engine(settings.database_url)), settings, enqueue=lambda *_: None
    )
    server = LocalServer(create_app(settings, service), name="search API").start()
    try:
        with httpx.Client(
            base_url=server.url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=120
        ) as c:
            yield c
    finally:
        server.stop()


@pytest.fixture(scope="module")
def job_id(api: httpx.Client) -> str:
    return api.get("/v1/jobs").json()["items"][0]["id"]


@pytest.fixture(scope="module")
def tokenizer_dir() -> Path:
    return smollm2_checkpoint()


@pytest.fixture(scope="module")
def tokenizer(tokenizer_dir: Path):
    from transformers import AutoTokenizer

    return AutoTokenizer.from_pretrained(str(tokenizer_dir))


def chat_tokens(tokenizer, messages: list[dict]) -> int:
    return len(tokenizer.apply_chat_template(messages, tokenize=True, return_dict=False))


def export(api: httpx.Client, tmp: Path, *args: str) -> tuple[Path, list[dict], str]:
    out = tmp / "sft.jsonl"
    result = CliRunner().invoke(
        app, ["export", "-o", str(out), "--api", str(api.base_url), "--token", TOKEN, *args]
    )
    assert result.exit_code == 0, result.output
    records = [json.loads(line) for line in out.read_text(encoding="utf-8").splitlines()]
    return out, records, " ".join(result.output.split())


@pytest.fixture(scope="module")
def whole(api, tokenizer_dir, tmp_path_factory) -> tuple[Path, list[dict], str]:
    """``websynth export --tokenizer``: every record as stored, with its length."""
    return export(api, tmp_path_factory.mktemp("whole"), "--tokenizer", str(tokenizer_dir))


@pytest.fixture(scope="module")
def fitted(api, tokenizer_dir, tmp_path_factory) -> tuple[Path, list[dict], str]:
    """``websynth export --max-tokens 1024 --tokenizer``: TRL's default max_length."""
    directory = tmp_path_factory.mktemp("fitted")
    return export(api, directory, "--max-tokens", "1024", "--tokenizer", str(tokenizer_dir))


def key(record: dict) -> tuple:
    return (record["job_id"], record["trajectory_index"], record["step_index"])


def test_every_valuable_trajectory_of_the_demo_ends_in_stop_or_is_unfinished(api, job_id) -> None:
    items = api.get(f"/v1/jobs/{job_id}/trajectories").json()["items"]
    valuable = [t for t in items if t["kind"] == "valuable"]
    assert valuable
    for traj in valuable:
        assert traj["finished"] == traj["steps"][-1]["action"].startswith("stop ["), traj
    # some targets were clicks onto the answer page that the policy closed (a step beyond the path)
    closed = [t for t in valuable if len(t["steps"]) == len(t["node_path"])]
    assert closed and all(t["finished"] for t in closed)
    answers = {t["steps"][-1]["action"] for t in closed}
    assert answers == {"stop [Dana Whitfield, Marcus Lee]"}
    # a rollback through a closed target ends in the same closing step
    assert any(t["finished"] and t["kind"] == "rollback" for t in items)
    note = next(n for n in api.get(f"/v1/jobs/{job_id}").json()["notes"] if n.startswith("extraction:"))
    assert f"{len(closed)} given the policy's closing stop" in note


def test_unfinished_trajectories_are_left_out_unless_asked(api, job_id, tmp_path) -> None:
    items = api.get(f"/v1/jobs/{job_id}/trajectories").json()["items"]
    unfinished = [t for t in items if not t["finished"]]
    assert unfinished  # the demo's targets one page short of the answer page stay unfinished
    _, default, said = export(api, tmp_path)
    assert {r["trajectory_index"] for r in default}.isdisjoint(t["ordinal"] for t in unfinished)
    assert all(r["messages"][-1]["content"] for r in default)
    assert f"left out {len(unfinished)} unfinished trajectories" in said
    _, everything, _ = export(api, tmp_path, "--unfinished")
    assert {t["ordinal"] for t in unfinished} <= {r["trajectory_index"] for r in everything}


def test_records_fit_1024_smollm2_tokens_with_the_answer_whole(whole, fitted, tokenizer) -> None:
    _, stored, said = whole
    longest = max(chat_tokens(tokenizer, r["messages"]) for r in stored)
    assert longest > 1024  # the issue: a trainer's default max_length would cut every answer off
    assert f"longest record: {longest} tokens" in said
    assert all(r["tokens"] == chat_tokens(tokenizer, r["messages"]) for r in stored)

    _, cut, said = fitted
    by_key = {key(r): r for r in stored}
    dropped = len(stored) - len(cut)
    assert f"{dropped} dropped (cannot fit)" in said
    assert cut and dropped < len(stored)
    for record in cut:
        assert chat_tokens(tokenizer, record["messages"]) <= 1024
        original = by_key[key(record)]["messages"]
        assert record["messages"][0] == original[0] and record["messages"][0]["content"] == POLICY.system
        assert record["messages"][2] == original[2]  # the assistant turn, whole
        assert record.get("fitted") is True


def test_trls_sft_collator_keeps_an_answer_in_every_fitted_record(fitted, tmp_path, tokenizer) -> None:
    from datasets import Dataset
    from transformers import AutoModelForCausalLM
    from trl import SFTConfig, SFTTrainer

    _, cut, _ = fitted
    rows = [{"prompt": r["messages"][:-1], "completion": r["messages"][-1:]} for r in cut]
    # the data path only needs the tokenizer: a tiny random model stands in for SmolLM2's weights
    trainer = SFTTrainer(
        model=AutoModelForCausalLM.from_pretrained(str(tiny_qwen2_checkpoint())),
        processing_class=tokenizer,
        args=SFTConfig(output_dir=str(tmp_path / "trl"), max_length=1024, report_to=[], use_cpu=True),
        train_dataset=Dataset.from_list(rows),
    )
    prepared = trainer.train_dataset
    assert len(prepared) == len(cut)  # none left fully masked by truncation
    for i in range(len(prepared)):
        labels = trainer.data_collator([prepared[i]])["labels"][0]
        learned = tokenizer.decode(labels[labels != -100])
        assert f"In summary, the next action I will perform is ```{cut[i]['action']}```" in learned


def test_the_rest_export_fits_the_same_records_as_the_cli(api, job_id, whole, fitted, tokenizer_dir) -> None:
    _, by_cli, _ = fitted
    params = {"max_tokens": 1024, "tokenizer": str(tokenizer_dir)}
    response = api.get(f"/v1/jobs/{job_id}/export.jsonl", params=params)
    assert response.status_code == 200, response.text
    by_rest = [json.loads(line) for line in response.text.splitlines()]
    assert by_rest == by_cli
    _, stored, _ = whole
    assert int(response.headers["X-Websynth-Records"]) == len(by_rest)
    assert int(response.headers["X-Websynth-Dropped"]) == len(stored) - len(by_rest)
    assert int(response.headers["X-Websynth-Longest-Tokens"]) == max(r["tokens"] for r in by_rest) <= 1024


def test_the_rest_export_refuses_what_it_cannot_do(api, job_id, tmp_path) -> None:
    answer = api.get(f"/v1/jobs/{job_id}/export.jsonl", params={"max_tokens": 1024})
    assert answer.status_code == 422 and "tokenizer" in answer.json()["detail"]
    answer = api.get("/v1/export.jsonl", params={"max_tokens": 1024, "tokenizer": str(tmp_path / "none")})
    assert answer.status_code == 422 and "not a folder" in answer.json()["detail"]
    answer = api.get("/v1/export.jsonl", params={"max_tokens": 3, "tokenizer": str(tmp_path)})
    assert answer.status_code == 422


def test_the_cli_refuses_max_tokens_without_a_tokenizer(api, tmp_path) -> None:
    result = CliRunner().invoke(
        app, ["export", "-o", str(tmp_path / "x.jsonl"), "--api", str(api.base_url), "--max-tokens", "1024"]
    )
    assert result.exit_code == 2 and "--tokenizer" in result.output
    assert not (tmp_path / "x.jsonl").exists()


def test_the_card_counts_what_the_file_holds(job_id, fitted, tokenizer_dir, tokenizer) -> None:
    out, records, _ = fitted
    text = (out.parent / "README.md").read_text(encoding="utf-8")
    front = yaml.safe_load(text.split("---")[1])
    assert front["configs"][0]["data_files"][0]["path"] == out.name
    assert front["dataset_info"][0]["splits"][0]["num_examples"] == len(records)
    kinds = Counter(r["kind"] for r in records)
    for kind, n in kinds.items():
        assert f"| {kind} | {n} |" in text
    assert f"| **total** | {len(records)} |" in text
    lengths = sorted(chat_tokens(tokenizer, r["messages"]) for r in records if r["kind"] == "valuable")
    assert f"| valuable | {len(lengths)} | {lengths[(len(lengths) + 1) // 2 - 1]} |" in text
    assert f"Fitted to 1024 tokens under the tokenizer `{tokenizer_dir}`" in text
    assert f"`{job_id}`" in text and f"policy ({len(records)} rows) `{POLICY.version}`" in text
    assert "| trajectory_threshold | 0.7 |" in text and "| failure_threshold | 0.5 |" in text
    info = json.loads((out.parent / "dataset_info.json").read_text(encoding="utf-8"))
    assert info["websynth_export_sft"]["file_name"] == out.name
    assert info["websynth_export_sft"]["formatting"] == "sharegpt"


def test_the_cli_will_not_overwrite_a_readme_that_is_not_a_card(api, tmp_path) -> None:
    (tmp_path / "README.md").write_text("# my project\n", encoding="utf-8")
    result = CliRunner().invoke(
        app, ["export", "-o", str(tmp_path / "sft.jsonl"), "--api", str(api.base_url), "--token", TOKEN]
    )
    assert result.exit_code == 2 and "not a WebSynthesis dataset card" in result.output
    assert (tmp_path / "README.md").read_text(encoding="utf-8") == "# my project\n"
    assert not (tmp_path / "sft.jsonl").exists()


def test_the_rest_card_is_the_card_the_cli_writes(api, job_id, fitted, tokenizer_dir) -> None:
    from services.search.api.results import REST_BUILT_BY

    out, records, _ = fitted
    params = {"max_tokens": 1024, "tokenizer": str(tokenizer_dir), "file_name": out.name}
    answer = api.get(f"/v1/jobs/{job_id}/export/card", params=params)
    assert answer.status_code == 200, answer.text
    card = answer.json()
    assert card["records"] == len(records) and card["file_name"] == out.name
    by_cli = (out.parent / "README.md").read_text(encoding="utf-8")
    cli_built_by = "`websynth export` (one file, both kinds: filter on the `kind` column)"
    assert card["readme"].replace(REST_BUILT_BY, cli_built_by) == by_cli
    assert card["dataset_info"] == json.loads((out.parent / "dataset_info.json").read_text(encoding="utf-8"))
    # over all jobs (the demo has one), without a tokenizer: the card says the longest record in characters
    answer = api.get("/v1/export/card")
    assert answer.status_code == 200, answer.text
    assert answer.json()["file_name"] == "export.jsonl" and "characters" in answer.json()["readme"]


def test_the_rest_card_refuses_a_file_name_that_is_a_path(api, job_id) -> None:
    for name in ("../x.jsonl", "sft.json", "/etc/sft.jsonl"):
        answer = api.get(f"/v1/jobs/{job_id}/export/card", params={"file_name": name})
        assert answer.status_code == 422, name
    answer = api.get("/v1/jobs/no-such-job/export/card")
    assert answer.status_code == 404 and "no-such-job" in answer.json()["detail"]
