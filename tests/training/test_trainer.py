"""The curriculum trainer's mechanics on the tiny random Qwen2: the loss falls, only answer tokens
are labelled, a killed run resumes to the same adapter, adapters load in vLLM's format and change
what the transformers backend writes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
import yaml
from safetensors.torch import load_file
from transformers import AutoModelForCausalLM, AutoTokenizer

from common.llm.transformers_backend import TransformersBackend
from common.llm.vllm_backend import LORA_RANKS
from training.adapter import AdapterError, check_adapter, linear_module_names
from training.config import TrainConfigError, load_config
from training.data import stage_data
from training.trainer import stage_trainer, train

ROOT = Path(__file__).resolve().parents[2]
NAMES = ["Cart", "Search", "Home", "Orders", "Reviews", "Account", "Help", "Deals"]


def chats(n: int, offset: int = 0) -> list[dict]:
    return [
        {
            "messages": [
                {"role": "system", "content": "You're a helpful web GUI assistant."},
                {"role": "user", "content": f"OBSERVATION: [{i}] link '{NAMES[i % 8]}'\nWhat does [{i}] do?"},
                {
                    "role": "assistant",
                    "content": f"The functionality of this element is to open {NAMES[i % 8]}.",
                },
            ]
        }
        for i in range(offset, offset + n)
    ]


def write_jsonl(path: Path, records: list[dict]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    return path


def make_config(tmp_path: Path, tiny_checkpoint: Path, name: str = "run", **overrides) -> Path:
    write_jsonl(tmp_path / "data" / "a.jsonl", chats(40))
    config = {
        "base_model": str(tiny_checkpoint),
        "output_dir": name,
        "max_length": 256,
        "seed": 3,
        "lora": {"r": 8, "alpha": 16, "dropout": 0.1},
        "optim": {
            "learning_rate": 0.01,
            "batch_size": 4,
            "gradient_accumulation_steps": 1,
            "max_steps": 6,
            "lr_scheduler": "constant",
        },
        "save_steps": 2,
        "eval_steps": 3,
        "logging_steps": 1,
        "stages": [{"name": "ef", "datasets": [{"path": "data/a.jsonl"}], "eval_fraction": 0.2}],
    }
    config.update(overrides)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def adapter_tensors(folder: str | Path) -> dict[str, torch.Tensor]:
    return load_file(str(Path(folder) / "adapter_model.safetensors"))


@pytest.fixture(scope="module")
def trained(tmp_path_factory, tiny_checkpoint):
    """One uninterrupted 6-step run (shared by the checks that only read its output)."""
    tmp = tmp_path_factory.mktemp("trained")
    config = load_config(make_config(tmp, tiny_checkpoint))
    events = []
    return config, train(config, on_progress=events.append), events


def test_labels_cover_the_answer_and_its_end_of_turn_token_by_token(tmp_path, tiny_checkpoint) -> None:
    config = load_config(make_config(tmp_path, tiny_checkpoint))
    data = stage_data(config.stages[0], 1, config.seed)
    tokenizer = AutoTokenizer.from_pretrained(str(tiny_checkpoint))
    trainer = stage_trainer(config, 0, data, tokenizer)
    batch = next(iter(trainer.get_train_dataloader()))
    record = data.train[0].messages
    prompt_ids = tokenizer.apply_chat_template(record[:-1], add_generation_prompt=True, return_dict=False)
    full_ids = tokenizer.apply_chat_template(record, return_dict=False)
    ids, labels = batch["input_ids"][0].tolist(), batch["labels"][0].tolist()
    assert ids[: len(full_ids)] == full_ids
    for j, (token, label) in enumerate(zip(ids, labels, strict=True)):
        if j < len(prompt_ids) or j >= len(full_ids):
            assert label == -100, (
                j,
                tokenizer.decode([token]),
            )  # system, user, the "assistant" header, padding
        else:
            assert label == token, j
    answer = tokenizer.decode([t for t, lab in zip(ids, labels, strict=True) if lab != -100])
    assert answer == record[-1]["content"] + "<|im_end|>\n"
    assert trainer.args.packing is False


def test_the_loss_on_a_fixed_batch_falls(trained, tiny_checkpoint) -> None:
    from peft import PeftModel

    _, result, _ = trained
    tokenizer = AutoTokenizer.from_pretrained(str(tiny_checkpoint))
    records = [r["messages"] for r in chats(4)]
    prompt_lens = [
        len(tokenizer.apply_chat_template(m[:-1], add_generation_prompt=True, return_dict=False))
        for m in records
    ]

    def loss(model) -> float:
        total = 0.0
        for messages, start in zip(records, prompt_lens, strict=True):
            ids = torch.tensor([tokenizer.apply_chat_template(messages, return_dict=False)])
            labels = ids.clone()
            labels[0, :start] = -100
            with torch.no_grad():
                total += float(model(input_ids=ids, labels=labels).loss)
        return total / len(records)

    base = AutoModelForCausalLM.from_pretrained(str(tiny_checkpoint))
    before = loss(base)
    after = loss(PeftModel.from_pretrained(base, result.adapter_dir).eval())
    assert after < before - 0.2
    stage = result.stages[0]
    assert stage.eval_loss_after < stage.eval_loss_before
    assert stage.steps == 6 and stage.eval_records == 40 - stage.train_records > 0


def test_progress_reports_every_step_with_the_loss(trained) -> None:
    _, _, events = trained
    steps = [e.done for e in events]
    assert steps == sorted(steps) and steps[-1] == 6 and all(e.total == 6 for e in events)
    assert all(e.phase == "stage 1/1 ef" for e in events)
    assert "loss" in events[-1].metrics and "eval_loss" in events[-1].metrics


def test_the_adapter_folder_is_what_vllm_and_the_transformers_backend_load(trained, tiny_checkpoint) -> None:
    _, result, _ = trained
    folder = Path(result.adapter_dir)
    config = check_adapter(folder, tiny_checkpoint)
    assert config["r"] == 8 and 8 in LORA_RANKS and not config.get("modules_to_save")
    assert config["peft_type"] == "LORA" and config["bias"] == "none" and not config["use_dora"]
    linear = linear_module_names(tiny_checkpoint)
    assert all(any(n.endswith("." + t) for n in linear) for t in config["target_modules"])
    tensors = adapter_tensors(folder)
    assert tensors and all(".lora_A." in k or ".lora_B." in k for k in tensors)
    assert not list(folder.glob("*.bin"))
    card = (folder / "README.md").read_text()
    assert "library_name: peft" in card and "--lora-modules" in card and "--adapter-path" in card
    tampered = folder.parent / "tampered"
    tampered.mkdir()
    (tampered / "adapter_model.safetensors").write_bytes((folder / "adapter_model.safetensors").read_bytes())
    (tampered / "adapter_config.json").write_text(
        json.dumps({**config, "modules_to_save": ["lm_head"], "target_modules": ["q_proj", "c_attn"]})
    )
    with pytest.raises(AdapterError, match=r"modules_to_save is set.*\['c_attn'\] are not linear layers"):
        check_adapter(tampered, tiny_checkpoint)


@pytest.mark.anyio
async def test_the_saved_adapter_reloads_through_the_transformers_backend_and_changes_its_output(
    trained, tiny_checkpoint, tiny_backend
) -> None:
    _, result, _ = trained
    adapted = TransformersBackend(tiny_checkpoint, adapter_path=result.adapter_dir, device="cpu")
    prompt = chats(1)[0]["messages"][:-1]
    plain = await tiny_backend.generate(prompt, max_tokens=12, temperature=0)
    tuned = await adapted.generate(prompt, max_tokens=12, temperature=0)
    assert tuned.texts != plain.texts
    assert "functionality" in tuned.texts[0] or tuned.texts[0] != plain.texts[0]


KILLER = textwrap.dedent(
    """
    import os, signal, sys
    from training.config import load_config
    from training.trainer import train

    def kill_at_step_3(progress):
        if progress.done == 3:
            os.kill(os.getpid(), signal.SIGKILL)  # no cleanup, no final save: as an OOM kill or a power cut

    train(load_config(sys.argv[1]), on_progress=kill_at_step_3)
    """
)


def test_a_killed_run_resumes_from_its_last_checkpoint_to_the_same_adapter(
    trained, tmp_path, tiny_checkpoint
) -> None:
    _, uninterrupted, _ = trained
    config_file = make_config(tmp_path, tiny_checkpoint, name="killed")
    script = tmp_path / "kill.py"
    script.write_text(KILLER)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    run = subprocess.run(
        [sys.executable, str(script), str(config_file)],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == -signal.SIGKILL, run.stderr[-2000:]
    config = load_config(config_file)
    checkpoints = config.stage_dir(0) / "checkpoints"
    assert sorted(p.name for p in checkpoints.glob("checkpoint-*")) == ["checkpoint-2"]
    assert not (config.stage_dir(0) / "adapter").exists()
    resumed = train(config)
    stage = resumed.stages[0]
    assert stage.resumed_from == str(checkpoints / "checkpoint-2") and stage.steps == 6
    expected, got = adapter_tensors(uninterrupted.adapter_dir), adapter_tensors(resumed.adapter_dir)
    assert expected.keys() == got.keys()
    for key in expected:
        assert torch.equal(expected[key], got[key]), key
    assert stage.eval_loss_before == uninterrupted.stages[0].eval_loss_before
    again = train(config)  # a finished stage is not trained again
    assert again.stages[0].skipped and again.adapter_dir == resumed.adapter_dir


def test_a_half_written_checkpoint_is_not_resumed_from(tmp_path, tiny_checkpoint) -> None:
    from training.trainer import last_complete_checkpoint

    good, partial = tmp_path / "checkpoint-2", tmp_path / "checkpoint-4"
    good.mkdir()
    (good / "trainer_state.json").write_text("{}")
    partial.mkdir()
    (partial / "trainer_state.json").write_text('{"global_st')
    assert last_complete_checkpoint(tmp_path) == good and not partial.exists()


def test_it_refuses_to_start_when_a_record_would_lose_its_answer(tmp_path, tiny_checkpoint) -> None:
    config_file = make_config(tmp_path, tiny_checkpoint, max_length=40)
    with pytest.raises(
        TrainConfigError, match=r"would lose their answer to truncation, e\.g\. .*a\.jsonl:\d+ \(\d+ tokens\)"
    ):
        train(load_config(config_file))
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("change", "problem"),
    [
        ({"lora": {"r": 1024}}, "lora.r"),
        ({"lora": {"target_modules": ["lm_head"]}}, "vLLM's LoRA loader takes linear layers"),
        ({"epochs": 2}, "epochs: Extra inputs are not permitted"),
        ({"stages": []}, "stages: List should have at least 1 item"),
    ],
)
def test_config_mistakes_are_refused_naming_the_field(tmp_path, tiny_checkpoint, change, problem) -> None:
    with pytest.raises(TrainConfigError, match=problem):
        load_config(make_config(tmp_path, tiny_checkpoint, **change))


def test_lora_targets_the_base_does_not_have_are_refused_before_training(tmp_path, tiny_checkpoint) -> None:
    config_file = make_config(tmp_path, tiny_checkpoint, lora={"target_modules": ["c_attn"]})
    with pytest.raises(
        TrainConfigError, match=r"\['c_attn'\] are not linear layers of the base model; it has"
    ):
        train(load_config(config_file))
