"""Training one LoRA adapter for a pipeline stage with the project's trainer (``training.trainer``).

Every adapter of the pipeline (world model, reward model, each policy condition) is one stage of a
``TrainConfig`` built here from the pipeline's ``train`` section, so all of them share the base
model, the LoRA shape and the step budget logic; the trainer's own resume makes a killed stage
continue from its last checkpoint.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from pipeline.config import PipelineConfig
from training.config import DatasetSpec, LoraSpec, OptimSpec, StageSpec, TrainConfig
from training.progress import ProgressCallback, no_progress


def base_model_path(config: PipelineConfig) -> Path:
    """The checkpoint directory of ``base_model`` ("smollm2": converted once from the GGUF)."""
    if config.base_model == "smollm2":
        from common.llm.smollm2 import ensure_smollm2_checkpoint

        return Path(ensure_smollm2_checkpoint())
    return Path(config.base_model)


def train_adapter(
    config: PipelineConfig,
    name: str,
    datasets: list[Path],
    output_dir: Path,
    max_steps: int,
    on_progress: ProgressCallback = no_progress,
    first: tuple[str, list[Path], int] | None = None,
) -> dict[str, Any]:
    """Train one adapter on ``datasets``; returns its directory and the last stage's numbers.

    ``first`` (name, files, steps): a stage trained before it on the same adapter, the files in
    the order given (the curriculum's stage 1: TextUI in the paper's order)."""
    from training.trainer import train

    spec = config.train

    def stage(stage_name: str, files: list[Path], steps: int, order: str) -> StageSpec:
        records = sum(1 for p in files for line in p.open(encoding="utf-8") if line.strip())
        # enough passes over the data for the step budget, no more (the trainer tokenizes every pass)
        epochs = max(1, math.ceil(steps * spec.gradient_accumulation_steps / max(1, records)))
        return StageSpec(
            name=stage_name,
            datasets=[DatasetSpec(path=p) for p in files],
            order=order,
            eval_fraction=spec.eval_fraction,
            epochs=epochs,
            max_steps=steps,
        )

    stages = [stage(first[0], first[1], first[2], "sequential")] if first else []
    stages.append(stage(name, datasets, max_steps, "shuffled"))
    train_config = TrainConfig(
        base_model=base_model_path(config),
        output_dir=output_dir,
        seed=config.seed,
        max_length=spec.max_length,
        lora=LoraSpec(r=spec.lora_r, alpha=2 * spec.lora_r),
        optim=OptimSpec(
            learning_rate=spec.learning_rate,
            gradient_accumulation_steps=spec.gradient_accumulation_steps,
            warmup_steps=0,
            lr_scheduler="constant",
        ),
        save_steps=max(10, max_steps // 3),
        eval_steps=max(10, max_steps // 2),
        logging_steps=5,
        stages=stages,
    )
    result = train(train_config, on_progress=on_progress)
    last = result.stages[-1]
    out = {
        "adapter": last.adapter_dir,
        "train_records": last.train_records,
        "eval_records": last.eval_records,
        "steps": last.steps,
        "train_loss": last.train_loss,
        "eval_loss_before": last.eval_loss_before,
        "eval_loss_after": last.eval_loss_after,
    }
    if first:
        s1 = result.stages[0]
        out["stage1"] = {"name": first[0], "train_records": s1.train_records, "steps": s1.steps}
    return out
