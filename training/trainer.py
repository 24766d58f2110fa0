"""The curriculum trainer: LoRA through TRL's ``SFTTrainer``, one stage after another.

``train(config)`` runs the config's stages in order. Stage 1 starts a fresh LoRA adapter on the
base model; each later stage continues the previous stage's adapter (loaded trainable), so every
stage's adapter loads alone on the base model, as vLLM's ``--lora-modules`` needs. Per stage:

- all stages' data is read and checked before any training (``training.data``): a record over
  ``max_length`` stops the run at once, not hours later in stage 2;
- the held-out loss is measured before the stage and after it (``eval_loss_before/after``) and
  every ``eval_steps`` in between;
- checkpoints go to ``<stage>/checkpoints`` every ``save_steps``; a run killed at any point
  resumes from the last *complete* checkpoint (one whose ``trainer_state.json``, written last,
  reads back; half-written ones are removed) and ends with the adapter an uninterrupted run with
  the same seed would have;
- the adapter is saved to ``<stage>/adapter`` (safetensors + ``adapter_config.json``), checked
  loadable (``training.adapter.check_adapter``) and given a model card; ``<stage>/result.json``
  marks the stage done, so a rerun skips it.

Multi-GPU: ``accelerate launch -m cli.main train CONFIG`` runs the same code in each process
(transformers' Trainer does the data-parallel part); only the main process writes files.
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from transformers import PrinterCallback, TrainerCallback

from common.prompts.fit import chat_token_counter
from training.adapter import check_adapter, write_model_card
from training.config import TrainConfig, TrainConfigError
from training.data import StageData, check_lengths, stage_data, to_prompt_completion
from training.progress import Progress, ProgressCallback, no_progress

log = logging.getLogger(__name__)


@dataclass
class StageResult:
    index: int
    name: str
    adapter_dir: str
    train_records: int
    eval_records: int
    steps: int
    train_loss: float
    eval_loss_before: float
    eval_loss_after: float
    longest_record_tokens: int
    files: dict[str, tuple[int, int]] = field(default_factory=dict)
    resumed_from: str | None = None
    skipped: bool = False  # done by an earlier run


@dataclass
class TrainResult:
    stages: list[StageResult]

    @property
    def adapter_dir(self) -> str:
        return self.stages[-1].adapter_dir


def train(config: TrainConfig, on_progress: ProgressCallback = no_progress) -> TrainResult:
    """Run (or finish) the curriculum; see the module docstring. ``TrainConfigError`` before any
    training when the base model, the data or the LoRA targets will not do."""
    from transformers import AutoTokenizer

    if not (config.base_model / "config.json").is_file():
        raise TrainConfigError(
            f"base_model {config.base_model} is not a checkpoint directory (no config.json)"
        )
    tokenizer = AutoTokenizer.from_pretrained(str(config.base_model))
    if tokenizer.chat_template is None:
        raise TrainConfigError(f"the tokenizer of {config.base_model} has no chat template")
    if tokenizer.pad_token is None:
        tokenizer.pad_token = tokenizer.eos_token
    count = chat_token_counter(tokenizer)
    _check_targets(config)
    prepared = []
    for i, stage in enumerate(config.stages):
        data = stage_data(stage, stage.epochs or config.optim.epochs, config.seed)
        longest = check_lengths(stage, data, config.max_length, count)
        if not data.eval and stage.eval_fraction > 0:
            raise TrainConfigError(f"stage {stage.name!r} needs at least two records for a held-out split")
        prepared.append((i, data, longest))
    results: list[StageResult] = []
    for i, data, longest in prepared:
        previous = Path(results[-1].adapter_dir) if results else None
        results.append(_run_stage(config, i, data, longest, tokenizer, previous, on_progress))
    return TrainResult(results)


def _check_targets(config: TrainConfig) -> None:
    from training.adapter import linear_module_names

    linear = linear_module_names(config.base_model)
    missing = [t for t in config.lora.target_modules if not any(n.endswith(f".{t}") for n in linear)]
    if missing:
        suffixes = sorted({n.rsplit(".", 1)[-1] for n in linear})
        raise TrainConfigError(
            f"lora.target_modules {missing} are not linear layers of the base model; it has {suffixes}"
        )


def _run_stage(
    config: TrainConfig,
    index: int,
    data: StageData,
    longest: int,
    tokenizer: Any,
    previous_adapter: Path | None,
    on_progress: ProgressCallback,
) -> StageResult:
    stage = config.stages[index]
    stage_dir = config.stage_dir(index)
    done_file = stage_dir / "result.json"
    if done_file.is_file():
        result = StageResult(**json.loads(done_file.read_text()))
        result.skipped = True
        on_progress(
            Progress(_phase(config, index), result.steps, result.steps, {"eval_loss": result.eval_loss_after})
        )
        return result
    trainer = stage_trainer(config, index, data, tokenizer, previous_adapter, on_progress)
    checkpoints = stage_dir / "checkpoints"
    resume = last_complete_checkpoint(checkpoints)
    before_file = stage_dir / "eval_before.json"
    if resume is None or not before_file.is_file():
        before = trainer.evaluate()["eval_loss"] if data.eval else float("nan")
        if trainer.is_world_process_zero():
            stage_dir.mkdir(parents=True, exist_ok=True)
            before_file.write_text(json.dumps({"eval_loss": before}))
    else:
        before = json.loads(before_file.read_text())["eval_loss"]
    output = trainer.train(resume_from_checkpoint=str(resume) if resume else None)
    after = trainer.evaluate()["eval_loss"] if data.eval else float("nan")
    steps = trainer.state.global_step
    on_progress(
        Progress(_phase(config, index), steps, steps, {"loss": output.training_loss, "eval_loss": after})
    )
    adapter_dir = stage_dir / "adapter"
    result = StageResult(
        index=index + 1,
        name=stage.name,
        adapter_dir=str(adapter_dir),
        train_records=len(data.train),
        eval_records=len(data.eval),
        steps=trainer.state.global_step,
        train_loss=float(output.training_loss),
        eval_loss_before=float(before),
        eval_loss_after=float(after),
        longest_record_tokens=longest,
        files=data.files,
        resumed_from=str(resume) if resume else None,
    )
    if trainer.is_world_process_zero():
        trainer.model.save_pretrained(str(adapter_dir), safe_serialization=True)
        check_adapter(adapter_dir, config.base_model)
        write_model_card(
            adapter_dir,
            {**asdict(result), "stage": stage.name, "base_model": config.base_model, "seed": config.seed},
        )
        done_file.write_text(json.dumps(asdict(result), indent=2))
    return result


def _phase(config: TrainConfig, index: int) -> str:
    return f"stage {index + 1}/{len(config.stages)} {config.stages[index].name}"


def last_complete_checkpoint(checkpoints: Path) -> Path | None:
    """The newest ``checkpoint-N`` whose trainer state (written last) reads back; newer half-written
    ones are removed so the resumed run can write its own."""
    if not checkpoints.is_dir():
        return None
    found = sorted(
        (p for p in checkpoints.glob("checkpoint-*") if p.name.split("-")[-1].isdigit()),
        key=lambda p: int(p.name.split("-")[-1]),
        reverse=True,
    )
    for path in found:
        try:
            json.loads((path / "trainer_state.json").read_text())
        except (OSError, ValueError):
            log.warning("removing the half-written checkpoint %s", path)
            shutil.rmtree(path, ignore_errors=True)
            continue
        return path
    return None


def stage_trainer(
    config: TrainConfig,
    index: int,
    data: StageData,
    tokenizer: Any,
    previous_adapter: Path | None = None,
    on_progress: ProgressCallback = no_progress,
) -> Any:
    """The ``SFTTrainer`` of one stage: a fresh LoRA (stage 1) or the previous stage's adapter
    continued, prompt-completion data (loss on the answer), a sequential sampler, no packing by
    default, and the progress forwarded instead of printed."""
    import datasets
    import torch
    from datasets import Dataset
    from peft import LoraConfig, PeftModel
    from transformers import AutoModelForCausalLM, set_seed
    from trl import SFTConfig, SFTTrainer

    stage, optim = config.stages[index], config.optim
    precision = optim.precision
    if precision == "auto":
        precision = "bf16" if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else "fp32"
    dtype = {"bf16": torch.bfloat16, "fp16": torch.float16}.get(precision, torch.float32)
    set_seed(config.seed)  # the new adapter's initial weights
    model = AutoModelForCausalLM.from_pretrained(str(config.base_model), dtype=dtype)
    peft_config = None
    if previous_adapter is None:
        peft_config = LoraConfig(
            r=config.lora.r,
            lora_alpha=config.lora.alpha,
            lora_dropout=config.lora.dropout,
            target_modules=list(config.lora.target_modules),
            bias="none",
            task_type="CAUSAL_LM",
        )
    else:
        model = PeftModel.from_pretrained(model, str(previous_adapter), is_trainable=True)
    args = SFTConfig(
        output_dir=str(config.stage_dir(index) / "checkpoints"),
        per_device_train_batch_size=optim.batch_size,
        per_device_eval_batch_size=optim.batch_size,
        gradient_accumulation_steps=optim.gradient_accumulation_steps,
        learning_rate=stage.learning_rate or optim.learning_rate,
        num_train_epochs=1,  # epochs are laid out in the data (training.data)
        max_steps=stage.max_steps or optim.max_steps or -1,
        warmup_steps=optim.warmup_steps,
        weight_decay=optim.weight_decay,
        lr_scheduler_type=optim.lr_scheduler,
        activation_checkpointing=optim.gradient_checkpointing,  # transformers >= 5.23's name
        bf16=precision == "bf16",
        fp16=precision == "fp16",
        max_length=config.max_length,
        packing=config.packing,
        train_sampling_strategy="sequential",
        logging_steps=config.logging_steps,
        save_strategy="steps",
        save_steps=config.save_steps,
        save_total_limit=config.save_total_limit,
        eval_strategy="steps" if data.eval else "no",
        eval_steps=config.eval_steps,
        seed=config.seed,
        data_seed=config.seed,
        report_to=[],
        disable_tqdm=True,
        dataloader_num_workers=0,
        dataloader_pin_memory=torch.cuda.is_available(),
    )
    datasets.disable_progress_bars()
    trainer = SFTTrainer(
        model=model,
        args=args,
        train_dataset=Dataset.from_list(to_prompt_completion(data.train)),
        eval_dataset=Dataset.from_list(to_prompt_completion(data.eval)) if data.eval else None,
        processing_class=tokenizer,
        peft_config=peft_config,
        callbacks=[_ProgressCallback(_phase(config, index), on_progress)],
    )
    trainer.remove_callback(PrinterCallback)  # the caller shows progress (a bar in the CLI)
    return trainer


class _ProgressCallback(TrainerCallback):
    """Forwards the trainer's steps and logs (loss, eval loss, learning rate) to ``on_progress``."""

    def __init__(self, phase: str, on_progress: ProgressCallback) -> None:
        self.phase = phase
        self.on_progress = on_progress
        self.metrics: dict[str, float] = {}

    def on_step_end(self, args: Any, state: Any, control: Any, **kwargs: Any) -> None:
        if state.is_world_process_zero:
            self.on_progress(Progress(self.phase, state.global_step, state.max_steps, dict(self.metrics)))

    def on_log(self, args: Any, state: Any, control: Any, logs: dict | None = None, **kwargs: Any) -> None:
        numbers = {k: float(v) for k, v in (logs or {}).items() if isinstance(v, int | float)}
        self.metrics.update({k: v for k, v in numbers.items() if k in ("loss", "eval_loss", "learning_rate")})
