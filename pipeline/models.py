"""The backend settings of the pipeline's roles: the base model on CPU, with or without an adapter."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from common.settings import BackendSettings
from pipeline.config import PipelineConfig
from pipeline.training import base_model_path


def local_backend(
    config: PipelineConfig, name: str, adapter: str | None, max_tokens: int, temperature: float = 1.0
) -> BackendSettings:
    """The transformers backend over the base model (``adapter``: a LoRA adapter on top)."""
    return BackendSettings(
        backend="transformers",
        model=name,
        model_path=str(base_model_path(config)),
        adapter_path=adapter,
        device="cpu",
        temperature=temperature,
        max_tokens=max_tokens,
        timeout_s=3600.0,
        max_model_len=config.context,
    )


def reward_backend(config: PipelineConfig, reward: dict[str, Any], max_tokens: int) -> BackendSettings:
    """The reward role's backend: the configured judge as it is (its own ``max_tokens``: a judge
    reasons before it scores), else the base model with the reward stage's adapter."""
    if config.judge is not None:
        return config.judge
    return local_backend(config, "reward", reward["adapter"], max_tokens)


def set_threads(threads: int) -> None:
    """Torch's CPU threads for the whole run (the machine is shared)."""
    import torch

    torch.set_num_threads(threads)


def adapter_exists(path: str | None) -> bool:
    return path is not None and (Path(path) / "adapter_config.json").is_file()
