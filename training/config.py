"""The training config file (YAML): base model, the curriculum's stages in order, LoRA, optimiser.

One schema trains the world model, the policy and a reward model: a stage is a list of chat JSONL
files (a ``messages`` column), so the data decides what is learnt. Paths are resolved against
the config file's folder. Every field has a default that runs on one machine except
``base_model``, ``output_dir`` and the stages' datasets. See ``training/configs/*.yaml``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from common.llm.vllm_backend import LORA_RANKS

# Linear layers of the decoder blocks that vLLM's LoRA layers cover (q/k/v/o, the MLP). Embeddings
# and lm_head would need modules_to_save or vLLM's extra-vocab support: not offered.
DEFAULT_TARGETS = ["q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj"]
REFUSED_TARGETS = {"embed_tokens", "lm_head", "wte", "wpe", "embed_in", "embed_out"}


class TrainConfigError(ValueError):
    """A config (or its data) the trainer will not start with; the message says what to change."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class DatasetSpec(_Strict):
    path: Path
    # passes over this file per epoch: 1 = every record once, 0.5 = a seeded half, 2 = twice
    weight: float = Field(default=1.0, gt=0)


class LoraSpec(_Strict):
    r: int = 16
    alpha: int = 32
    dropout: float = Field(default=0.05, ge=0, lt=1)
    target_modules: list[str] = Field(default_factory=lambda: list(DEFAULT_TARGETS), min_length=1)

    @field_validator("r")
    @classmethod
    def _vllm_rank(cls, r: int) -> int:
        if not 1 <= r <= LORA_RANKS[-1]:
            raise ValueError(f"r must be in 1..{LORA_RANKS[-1]} (vLLM's largest max_lora_rank)")
        return r

    @field_validator("target_modules")
    @classmethod
    def _linear_only(cls, targets: list[str]) -> list[str]:
        refused = sorted(set(targets) & REFUSED_TARGETS)
        if refused:
            raise ValueError(
                f"{refused} are embeddings or the output head: vLLM's LoRA loader takes linear layers"
            )
        return targets


class OptimSpec(_Strict):
    learning_rate: float = Field(default=1e-4, gt=0)
    batch_size: int = Field(default=1, ge=1)  # per device
    gradient_accumulation_steps: int = Field(default=8, ge=1)
    epochs: int = Field(default=1, ge=1)
    max_steps: int | None = Field(default=None, ge=1)  # caps a stage's optimiser steps
    warmup_steps: int = Field(default=0, ge=0)
    weight_decay: float = Field(default=0.0, ge=0)
    lr_scheduler: Literal["linear", "cosine", "constant", "constant_with_warmup"] = "cosine"
    gradient_checkpointing: bool = False
    precision: Literal["auto", "fp32", "bf16", "fp16"] = "auto"  # auto: bf16 on a GPU that has it


class StageSpec(_Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
    datasets: list[DatasetSpec] = Field(min_length=1)
    # sequential: the files one after another in the listed order (the paper's curriculum within
    # a stage: captions, then functionality, then transitions); shuffled: one mixed, shuffled set
    order: Literal["sequential", "shuffled"] = "sequential"
    eval_fraction: float = Field(default=0.1, ge=0, lt=1)
    learning_rate: float | None = Field(default=None, gt=0)
    epochs: int | None = Field(default=None, ge=1)
    max_steps: int | None = Field(default=None, ge=1)


class TrainConfig(_Strict):
    base_model: Path  # a local checkpoint directory (config, weights, tokenizer with a chat template)
    output_dir: Path
    seed: int = 0
    max_length: int = Field(default=2048, ge=16)  # a record must fit whole: never cut
    packing: bool = False
    lora: LoraSpec = Field(default_factory=LoraSpec)
    optim: OptimSpec = Field(default_factory=OptimSpec)
    save_steps: int = Field(default=50, ge=1)
    eval_steps: int = Field(default=50, ge=1)
    logging_steps: int = Field(default=10, ge=1)
    save_total_limit: int = Field(default=2, ge=1)
    stages: list[StageSpec] = Field(min_length=1)

    @model_validator(mode="after")
    def _distinct_stage_names(self) -> TrainConfig:
        names = [s.name for s in self.stages]
        if len(set(names)) != len(names):
            raise ValueError(f"stage names must be distinct, got {names}")
        return self

    def stage_dir(self, index: int) -> Path:
        return self.output_dir / f"stage-{index + 1}-{self.stages[index].name}"


def load_config(path: str | Path, **overrides: object) -> TrainConfig:
    """Read and validate a YAML config; relative paths are taken from the file's folder."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise TrainConfigError(f"cannot read {path}: {exc.strerror or exc}") from exc
    except yaml.YAMLError as exc:
        raise TrainConfigError(f"{path} is not YAML: {exc}") from exc
    if not isinstance(raw, dict):
        raise TrainConfigError(f"{path}: the config must be a mapping (base_model, output_dir, stages, ...)")
    raw.update({k: v for k, v in overrides.items() if v is not None})
    try:
        config = TrainConfig.model_validate(raw)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
        raise TrainConfigError(f"{path}: {problems}") from None
    return resolve_paths(config, path.parent)


def resolve_paths(config: TrainConfig, root: Path) -> TrainConfig:
    def resolve(p: Path) -> Path:
        return p if p.is_absolute() else (root / p).resolve()

    stages = [
        s.model_copy(
            update={"datasets": [d.model_copy(update={"path": resolve(d.path)}) for d in s.datasets]}
        )
        for s in config.stages
    ]
    return config.model_copy(
        update={
            "base_model": resolve(config.base_model),
            "output_dir": resolve(config.output_dir),
            "stages": stages,
        }
    )
