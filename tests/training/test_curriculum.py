"""The curriculum's data (order, mix, held-out split) and its stages (stage 2 continues stage 1)."""

from __future__ import annotations

import json
from pathlib import Path

import torch
import yaml
from safetensors.torch import load_file

from training.adapter import check_adapter
from training.config import DatasetSpec, StageSpec, load_config
from training.data import held_out, read_records, stage_data
from training.trainer import train


def chats(tag: str, n: int) -> list[dict]:
    return [
        {
            "messages": [
                {"role": "user", "content": f"{tag} question {i}"},
                {"role": "assistant", "content": f"{tag} answer {i}."},
            ]
        }
        for i in range(n)
    ]


def write(path: Path, records: list[dict]) -> Path:
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    return path


def tags(records) -> list[str]:
    return [r.messages[0]["content"].split()[0] for r in records]


def test_sequential_stages_take_the_files_in_order_each_epoch(tmp_path) -> None:
    a, b = write(tmp_path / "a.jsonl", chats("A", 20)), write(tmp_path / "b.jsonl", chats("B", 10))
    stage = StageSpec(name="s", datasets=[DatasetSpec(path=a), DatasetSpec(path=b)], eval_fraction=0.2)
    data = stage_data(stage, epochs=2, seed=0)
    train_a, train_b = data.files[str(a)][0], data.files[str(b)][0]
    assert tags(data.train) == (["A"] * train_a + ["B"] * train_b) * 2
    first, second = data.train[:train_a], data.train[train_a + train_b : 2 * train_a + train_b]
    assert [r.key for r in first] != [r.key for r in second]  # a fresh shuffle each epoch
    assert sorted(r.key for r in first) == sorted(r.key for r in second)
    mixed = stage_data(stage.model_copy(update={"order": "shuffled"}), epochs=1, seed=0)
    assert sorted(tags(mixed.train)) == sorted(tags(data.train[: train_a + train_b]))
    assert tags(mixed.train) != sorted(tags(mixed.train))


def test_weights_repeat_or_subsample_a_file(tmp_path) -> None:
    a, b = write(tmp_path / "a.jsonl", chats("A", 20)), write(tmp_path / "b.jsonl", chats("B", 20))
    stage = StageSpec(
        name="s", datasets=[DatasetSpec(path=a, weight=2), DatasetSpec(path=b, weight=0.5)], eval_fraction=0.0
    )
    data = stage_data(stage, epochs=1, seed=1)
    assert tags(data.train).count("A") == 40 and tags(data.train).count("B") == 10
    assert len({r.key for r in data.train if r.messages[0]["content"].startswith("B")}) == 10


def test_the_held_out_split_is_a_property_of_the_record(tmp_path) -> None:
    a = read_records(write(tmp_path / "a.jsonl", chats("A", 50)))
    b = read_records(write(tmp_path / "b.jsonl", chats("B", 50)))
    alone = held_out(a, 0.1)
    together = held_out(a + b, 0.1)
    assert alone and alone == {k for k in together if k in {r.key for r in a}}
    assert 0 < len(alone) < len(a)
    assert held_out(a[:2], 0.01) and len(held_out(a[:2], 0.01)) == 1  # at least one, never all


def test_stage_two_continues_stage_ones_adapter(tmp_path, tiny_checkpoint) -> None:
    write(tmp_path / "a.jsonl", chats("A", 24))
    write(tmp_path / "b.jsonl", chats("B", 24))
    config_file = tmp_path / "c.yaml"
    config_file.write_text(
        yaml.safe_dump(
            {
                "base_model": str(tiny_checkpoint),
                "output_dir": "out",
                "max_length": 64,
                "seed": 1,
                "lora": {"r": 8, "alpha": 16, "dropout": 0.0},
                "optim": {
                    "learning_rate": 0.01,
                    "batch_size": 4,
                    "gradient_accumulation_steps": 1,
                    "max_steps": 3,
                },
                "save_steps": 10,
                "eval_steps": 10,
                "stages": [
                    {"name": "first", "datasets": [{"path": "a.jsonl"}]},
                    # a learning rate of ~0 keeps the weights it starts from: stage 1's, if it continues them
                    {"name": "second", "datasets": [{"path": "b.jsonl"}], "learning_rate": 1e-12},
                ],
            }
        )
    )
    config = load_config(config_file)
    result = train(config)
    first, second = (load_file(str(Path(s.adapter_dir) / "adapter_model.safetensors")) for s in result.stages)
    assert first.keys() == second.keys()
    assert any(not torch.equal(t, torch.zeros_like(t)) for k, t in first.items() if ".lora_B." in k)
    for key in first:
        assert torch.allclose(first[key], second[key], atol=1e-6), key
    assert [Path(s.adapter_dir).parent.name for s in result.stages] == ["stage-1-first", "stage-2-second"]
    for stage in result.stages:
        check_adapter(stage.adapter_dir, tiny_checkpoint)  # each loads alone on the base model
