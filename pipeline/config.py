"""The pipeline's config file (YAML): tasks, seeds, budgets of every stage, the base model.

Seeds: collection and synthesis use the MiniWoB++ suite's *train* seeds only, evaluation its
*heldout* seeds; ``PipelineConfig`` refuses a config whose seed ranges leave the train split or
overlap each other, so nothing trained on can be evaluated on.
"""

from __future__ import annotations

import os
from pathlib import Path

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from common.settings import BackendSettings
from evaluation.suites.miniwob import HELDOUT_SEEDS, TASKS, TRAIN_SEEDS

CONDITIONS = ("base", "synthetic", "real", "mixed")


class PipelineConfigError(ValueError):
    """A config the pipeline will not start with; the message says what to change."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class CollectSpec(_Strict):
    """Random exploration on train seeds ``first_seed .. first_seed + seeds - 1`` of every task."""

    first_seed: int = Field(0, ge=0)
    seeds: int = Field(20, ge=2)
    steps_per_episode: int = Field(4, ge=1, le=30)
    # every n-th seed's episodes are held out: never trained on, they measure the reward model's
    # agreement with the real reward and the world model's fidelity
    holdout_every: int = Field(4, ge=2)


class TrainSpec(_Strict):
    max_length: int = Field(1024, ge=64)
    lora_r: int = Field(8, ge=1, le=64)
    learning_rate: float = Field(2e-4, gt=0)
    gradient_accumulation_steps: int = Field(1, ge=1)
    world_model_steps: int = Field(60, ge=1)
    textui_steps: int = Field(20, ge=1, description="stage 1 of each policy adapter (with a teacher)")
    reward_steps: int = Field(40, ge=1)
    policy_steps: int = Field(40, ge=1)
    eval_fraction: float = Field(0.1, ge=0, lt=1)


class FidelitySpec(_Strict):
    transitions: int = Field(8, ge=0, description="held-out real transitions predicted (0: skip)")
    max_tokens: int = Field(512, ge=16)


class RewardSpec(_Strict):
    episodes: int = Field(24, ge=1, description="held-out real episodes scored for agreement")
    max_tokens: int = Field(48, ge=8)


class SynthesisSpec(_Strict):
    """WebMCTS jobs on train seeds ``first_seed ..`` (after the collection's), one job per seed."""

    first_seed: int = Field(100, ge=0)
    seeds_per_task: int = Field(2, ge=1)
    iterations: int = Field(6, ge=1)
    max_depth: int = Field(3, ge=1)
    parallel: int = Field(2, ge=1)
    k: int = Field(3, ge=1)
    wall_time_s: float = Field(900.0, gt=0)
    policy_max_tokens: int = Field(48, ge=16)
    world_model_max_tokens: int = Field(512, ge=16)
    reward_max_tokens: int = Field(48, ge=8)


class EvalSpec(_Strict):
    seeds_per_task: int = Field(5, ge=1, le=len(HELDOUT_SEEDS))
    max_steps: int = Field(4, ge=1)
    max_tokens: int = Field(48, ge=16)
    conditions: list[str] = Field(default_factory=lambda: list(CONDITIONS))


class PipelineConfig(_Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
    # a checkpoint directory, or "smollm2" for SmolLM2-135M-Instruct (converted once from the GGUF)
    base_model: str = "smollm2"
    out_dir: Path = Path("websynth-out/pipeline")
    database_url: str | None = None  # default: WEBSYNTH_DATABASE_URL
    report_path: Path | None = None  # also write the report here (e.g. docs/miniature-loop.md)
    threads: int = Field(2, ge=1)
    # the served context in tokens (default: the checkpoint's max_position_embeddings)
    context: int | None = Field(None, ge=256)
    seed: int = 0
    tasks: list[str] = Field(min_length=1)
    collect: CollectSpec = Field(default_factory=CollectSpec)
    train: TrainSpec = Field(default_factory=TrainSpec)
    fidelity: FidelitySpec = Field(default_factory=FidelitySpec)
    reward: RewardSpec = Field(default_factory=RewardSpec)
    synthesis: SynthesisSpec = Field(default_factory=SynthesisSpec)
    eval: EvalSpec = Field(default_factory=EvalSpec)
    # An OpenAI-compatible endpoint (any backend of common.llm) answering the TextUI questions on
    # the train episodes' transitions: with one, every policy adapter is the two-stage curriculum
    # (stage 1 TextUI, stage 2 its trajectories); without, stage 2 alone.
    teacher: BackendSettings | None = None
    # An LLM judge as the reward model (the paper's GPT-4o role): with one, no reward adapter is
    # trained; agreement and synthesis ask the judge. Without, a LoRA reward model is trained on
    # the real episodes' rewards.
    judge: BackendSettings | None = None

    @model_validator(mode="after")
    def _check(self) -> PipelineConfig:
        unknown = sorted(set(self.tasks) - set(TASKS))
        if unknown:
            raise ValueError(f"tasks {unknown} are not in the MiniWoB++ suite; its tasks: {', '.join(TASKS)}")
        collected = set(range(self.collect.first_seed, self.collect.first_seed + self.collect.seeds))
        synth = set(
            range(self.synthesis.first_seed, self.synthesis.first_seed + self.synthesis.seeds_per_task)
        )
        for label, seeds in (("collect", collected), ("synthesis", synth)):
            if not seeds <= set(TRAIN_SEEDS):
                raise ValueError(f"{label} seeds must be train seeds ({TRAIN_SEEDS[0]}-{TRAIN_SEEDS[-1]})")
        if collected & synth:
            raise ValueError("collect and synthesis seeds overlap: give synthesis.first_seed past them")
        bad = sorted(set(self.eval.conditions) - set(CONDITIONS))
        if bad or "base" not in self.eval.conditions:
            raise ValueError(f"eval.conditions must include base and come from {list(CONDITIONS)}")
        return self

    @property
    def run_dir(self) -> Path:
        return self.out_dir / self.name


def load_pipeline_config(path: str | Path, **overrides: object) -> PipelineConfig:
    """Read and validate the YAML; ``out_dir`` and ``report_path`` stay relative to the working folder."""
    path = Path(path)
    try:
        raw = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise PipelineConfigError(f"cannot read {path}: {exc.strerror or exc}") from exc
    except yaml.YAMLError as exc:
        raise PipelineConfigError(f"{path} is not YAML: {exc}") from exc
    if not isinstance(raw, dict):
        raise PipelineConfigError(f"{path}: the config must be a mapping (name, tasks, ...)")
    raw.update({k: v for k, v in overrides.items() if v is not None})
    for role in ("teacher", "judge"):
        spec = raw.get(role)
        if isinstance(spec, dict) and isinstance(spec.get("api_key"), str):
            # `api_key: ${OPENAI_API_KEY}`: the key stays out of the file
            key = os.path.expandvars(spec["api_key"])
            if "$" in key:
                raise PipelineConfigError(
                    f"{path}: {role}.api_key {spec['api_key']} names an environment variable that is not set"
                )
            raw[role] = {**spec, "api_key": key}
    try:
        return PipelineConfig.model_validate(raw)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(map(str, e['loc'])) or 'config'}: {e['msg'].removeprefix('Value error, ')}"
            for e in exc.errors()
        )
        raise PipelineConfigError(f"{path}: {problems}") from None
