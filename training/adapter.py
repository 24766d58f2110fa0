"""What a stage's adapter folder must hold for vLLM's ``--lora-modules`` and the transformers backend
(``PeftModel.from_pretrained``) to load it, checked after every save; and its model card.

vLLM reads ``adapter_config.json`` (``r`` and any ``rank_pattern`` within its ``max_lora_rank``
choices, no ``modules_to_save``, no DoRA, ``bias: none``: its ``PEFTHelper.validate_legal``) and
``adapter_model.safetensors``, and maps each LoRA weight onto a linear layer of the base model, so
every target module must exist there as a linear layer.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml

from common.llm.vllm_backend import LORA_RANKS, lora_rank_for


class AdapterError(ValueError):
    """An adapter folder vLLM or the transformers backend would not load; names the problem."""


def linear_module_names(base_model: str | Path) -> set[str]:
    """The dotted names of the base model's linear layers (built on the meta device: no weights)."""
    import torch
    from transformers import AutoConfig, AutoModelForCausalLM

    config = AutoConfig.from_pretrained(str(base_model))
    with torch.device("meta"):
        model = AutoModelForCausalLM.from_config(config)
    return {name for name, module in model.named_modules() if isinstance(module, torch.nn.Linear)}


def check_adapter(adapter_dir: str | Path, base_model: str | Path) -> dict[str, Any]:
    """The adapter's config when the folder is loadable as described above; ``AdapterError`` if not."""
    from safetensors import safe_open

    folder = Path(adapter_dir)
    config_file, weights = folder / "adapter_config.json", folder / "adapter_model.safetensors"
    if not config_file.is_file() or not weights.is_file():
        raise AdapterError(f"{folder} needs adapter_config.json and adapter_model.safetensors")
    config = json.loads(config_file.read_text())
    problems = []
    if config.get("peft_type") != "LORA":
        problems.append(f"peft_type is {config.get('peft_type')!r}, not LORA")
    if config.get("modules_to_save"):
        problems.append("modules_to_save is set (vLLM only supports none)")
    if config.get("use_dora"):
        problems.append("DoRA is on (vLLM does not support it)")
    if config.get("bias", "none") != "none":
        problems.append(f"bias is {config.get('bias')!r} (vLLM needs none)")
    rank = max([int(config.get("r", 0)), *(config.get("rank_pattern") or {}).values()])
    if not 1 <= rank <= LORA_RANKS[-1]:
        problems.append(f"rank {rank} is outside vLLM's 1..{LORA_RANKS[-1]} (r and rank_pattern)")
    if config.get("trainable_token_indices"):
        problems.append("trainable_token_indices is set (new tokens: vLLM would need extra vocabulary)")
    linear = linear_module_names(base_model)
    targets = config.get("target_modules") or []
    targets = [targets] if isinstance(targets, str) else list(targets)
    missing = [t for t in targets if not any(n == t or n.endswith(f".{t}") for n in linear)]
    if missing or not targets:
        problems.append(f"target modules {missing or targets} are not linear layers of {base_model}")
    with safe_open(str(weights), framework="pt") as tensors:
        keys = list(tensors.keys())
    if not keys or not all(".lora_A." in k or ".lora_B." in k for k in keys):
        problems.append("the weights are not only lora_A/lora_B matrices")
    adapted = {k.split(".lora_")[0].removeprefix("base_model.model.") for k in keys}
    if not adapted <= linear:
        problems.append(f"weights name modules the base does not have: {sorted(adapted - linear)[:3]}")
    if problems:
        raise AdapterError(f"{folder}: " + "; ".join(problems))
    return config


def write_model_card(adapter_dir: Path, facts: dict[str, Any]) -> Path:
    """``README.md`` (Hugging Face model-card format) saying what the adapter is and how to serve it."""
    config = json.loads((adapter_dir / "adapter_config.json").read_text())
    front = {
        "base_model": str(facts["base_model"]),
        "library_name": "peft",
        "tags": ["lora", "websynthesis", "sft", facts["stage"]],
    }
    targets = config["target_modules"]
    served = adapter_dir.name if adapter_dir.name != "adapter" else f"{facts['stage']}-adapter"
    lines = [
        f"# WebSynthesis LoRA adapter: stage {facts['index']} ({facts['stage']})",
        "",
        f"LoRA rank {config['r']}, alpha {config['lora_alpha']}, on {', '.join(sorted(targets))}.",
        f"Trained with `websynth train` ({facts['steps']} optimiser steps, seed {facts['seed']}) on:",
        "",
        *(
            f"- `{name}`: {train} train / {held} held-out records"
            for name, (train, held) in facts["files"].items()
        ),
        "",
        f"Held-out loss: {facts['eval_loss_before']:.4f} before this stage, "
        f"{facts['eval_loss_after']:.4f} after (train loss {facts['train_loss']:.4f}).",
        "",
        "Serve it:",
        "",
        "```",
        f"vllm serve {facts['base_model']} --enable-lora --max-lora-rank {lora_rank_for(str(adapter_dir))} "
        f"--lora-modules {served}={adapter_dir}",
        f"websynth serve openai --model-path {facts['base_model']} --adapter-path {adapter_dir}",
        "```",
    ]
    card = adapter_dir / "README.md"
    card.write_text(f"---\n{yaml.safe_dump(front, sort_keys=False)}---\n\n" + "\n".join(lines) + "\n")
    return card
