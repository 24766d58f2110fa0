"""`websynth dataset ...` and `websynth train CONFIG` end to end through the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import yaml
from typer.testing import CliRunner

from cli.main import app

SCRIPT = "tests.training.scripted_teacher:textui_teacher"


def invoke(*args: str):
    return CliRunner().invoke(app, list(args), env={"WEBSYNTH_TEACHER__BACKEND": "scripted"})


def lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_dataset_commands_write_files_and_a_card_and_say_what_they_dropped(fixtures_dir, tmp_path) -> None:
    source = str(fixtures_dir / "webarena" / "transitions_shopping_admin.json")
    wm = invoke("dataset", "world-model", source, "-o", str(tmp_path / "wm"))
    assert wm.exit_code == 0, wm.output
    assert "wrote 4 rows" in wm.output and "dropped 4: the next URL is unknown" in wm.output
    assert (
        len(lines(tmp_path / "wm" / "world_model.jsonl")) == 4 and (tmp_path / "wm" / "README.md").is_file()
    )
    textui = invoke(
        "dataset",
        "textui",
        source,
        "-o",
        str(tmp_path / "ui"),
        "--teacher-script",
        SCRIPT,
        "--kind",
        "element_functionality",
    )
    assert textui.exit_code == 0, textui.output
    assert "dropped" in textui.output and "teacher scripted/" in textui.output
    assert not (tmp_path / "ui" / "dense_caption.jsonl").exists()
    assert lines(tmp_path / "ui" / "dropped.jsonl")


def test_trajectories_command_fits_records_under_a_tokenizer(tmp_path, tiny_checkpoint, tiny_count) -> None:
    from common.prompts import policy_messages, policy_reply

    page = "Tab 0 (current): Shop\n\n[1] RootWebArea 'Shop'\n" + "\n".join(
        f"\t[{i}] link 'Item {i}'" for i in range(2, 80)
    )
    record = {
        "messages": [
            *policy_messages("Open item 3", page, "http://shop/", []),
            {"role": "assistant", "content": policy_reply("Item 3 is listed.", "click [3]")},
        ],
        "kind": "valuable",
        "value": 0.9,
        "job_id": "j1",
    }
    export = tmp_path / "sft.jsonl"
    export.write_text(json.dumps(record) + "\n")
    result = invoke(
        "dataset",
        "trajectories",
        str(export),
        "-o",
        str(tmp_path / "out"),
        "--max-tokens",
        str(tiny_count(record["messages"]) - 100),
        "--tokenizer",
        str(tiny_checkpoint),
    )
    assert result.exit_code == 0, result.output
    [row] = lines(tmp_path / "out" / "valuable.jsonl")
    assert row["fitted"] is True and "[3] link 'Item 3'" in row["messages"][1]["content"]


def test_bad_input_is_one_line_and_exit_code_two(tmp_path, tiny_checkpoint) -> None:
    missing = invoke("dataset", "world-model", str(tmp_path / "nope.jsonl"), "-o", str(tmp_path / "o"))
    assert missing.exit_code == 2 and "no such transition file" in missing.output
    no_tokenizer = invoke("dataset", "world-model", "x.json", "-o", "o", "--max-tokens", "100")
    assert no_tokenizer.exit_code == 2 and "--max-tokens needs --tokenizer" in no_tokenizer.output
    images = invoke(
        "dataset",
        "textui",
        "x.json",
        "-o",
        "o",
        "--teacher-backend",
        "transformers",
        "--teacher-model-path",
        str(tiny_checkpoint),
        "--images",
    )
    assert images.exit_code == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text("base_model: /nowhere\noutput_dir: out\nstages: []\n")
    refused = invoke("train", str(bad))
    assert refused.exit_code == 2 and "stages: List should have at least 1 item" in refused.output
    assert "Traceback" not in refused.output


def test_train_command_runs_the_curriculum_and_prints_the_adapter(tmp_path, tiny_checkpoint) -> None:
    data = tmp_path / "d.jsonl"
    data.write_text(
        "".join(
            json.dumps(
                {
                    "messages": [
                        {"role": "user", "content": f"q{i}"},
                        {"role": "assistant", "content": f"a{i}"},
                    ]
                }
            )
            + "\n"
            for i in range(12)
        )
    )
    config = tmp_path / "c.yaml"
    config.write_text(
        yaml.safe_dump(
            {
                "base_model": str(tiny_checkpoint),
                "output_dir": "out",
                "max_length": 64,
                "optim": {"batch_size": 4, "gradient_accumulation_steps": 1, "max_steps": 2},
                "stages": [{"name": "only", "datasets": [{"path": "d.jsonl"}]}],
            }
        )
    )
    result = invoke("train", str(config))
    assert result.exit_code == 0, result.output
    adapter = tmp_path / "out" / "stage-1-only" / "adapter"
    assert result.stdout.strip().endswith(str(adapter))
    assert "stage 1 only:" in result.output and "held-out loss" in result.output
    again = invoke("train", str(config))
    assert again.exit_code == 0 and "done before, skipped" in again.output
    config.write_text(config.read_text().replace("max_length: 64", "max_length: 16"))
    refused = invoke("train", str(config), "--output-dir", str(tmp_path / "o3"))
    assert refused.exit_code == 2 and "would lose their answer" in refused.output


def test_world_model_data_from_the_collectors_database(fixtures_dir, tmp_path) -> None:
    from collection import TransitionRecord, TransitionStore, content_hash
    from common.db import make_engine, session_factory
    from common.db.migrate import upgrade
    from training.transitions import wma_transitions

    url = f"sqlite:///{tmp_path / 'db.sqlite'}"
    upgrade(url)
    engine = make_engine(url)
    store = TransitionStore(session_factory(engine))
    run_id = store.start_run(0, {})
    known = [
        t
        for t in wma_transitions(fixtures_dir / "webarena" / "transitions_shopping_admin.json")
        if t.url_after
    ]
    for i, t in enumerate(known):
        fields = (t.url_before, t.observation_before, t.action, t.url_after, t.observation_after)
        store.add(
            TransitionRecord(
                run_id=run_id,
                episode_index=0,
                step_index=i,
                start_url=t.url_before,
                url_before=fields[0],
                observation_before=fields[1],
                action=fields[2],
                url_after=fields[3],
                observation_after=fields[4],
                duration_s=0.1,
                content_hash=content_hash(*fields),
            )
        )
    engine.dispose()
    result = invoke(
        "dataset",
        "world-model",
        "--from-db",
        "--database-url",
        url,
        "--run",
        run_id,
        "-o",
        str(tmp_path / "wm"),
    )
    assert result.exit_code == 0, result.output
    rows = lines(tmp_path / "wm" / "world_model.jsonl")
    assert len(rows) == store.count(run_id) == 4 and {r["source"]["origin"] for r in rows} == {
        f"run:{run_id}"
    }
    missing = invoke(
        "dataset",
        "world-model",
        "--from-db",
        "--database-url",
        f"sqlite:///{tmp_path / 'x.db'}",
        "-o",
        str(tmp_path / "o"),
    )
    assert missing.exit_code == 2 and "websynth db upgrade" in missing.output
