"""The example configs shipped in training/configs are valid and say what the docs say."""

from __future__ import annotations

from pathlib import Path

from common.llm.vllm_backend import LORA_RANKS
from training.config import load_config
from training.textui import KINDS

CONFIGS = Path(__file__).resolve().parents[2] / "training" / "configs"


def test_the_policy_config_is_the_papers_two_stage_curriculum() -> None:
    config = load_config(CONFIGS / "policy.yaml")
    assert [s.name for s in config.stages] == ["textui", "trajectories"]
    textui = config.stages[0]
    assert textui.order == "sequential"
    assert [d.path.stem for d in textui.datasets] == list(KINDS)  # captions, functionality, transitions
    assert [d.path.stem for d in config.stages[1].datasets] == ["valuable", "rollback"]
    assert config.lora.r in LORA_RANKS and config.packing is False


def test_the_world_model_config_is_one_stage_on_world_model_rows() -> None:
    config = load_config(CONFIGS / "world_model.yaml")
    assert [d.path.name for s in config.stages for d in s.datasets] == ["world_model.jsonl"]
    assert config.lora.r in LORA_RANKS
