"""Fixtures of the training tests: the tiny random model and its tokenizer, torch on one thread."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.helpers.models import tiny_qwen2_checkpoint

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
# as tests/llm: oversubscribed OpenMP threads spin-wait on the shared two-core machines
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture(scope="session")
def tiny_checkpoint() -> Path:
    return tiny_qwen2_checkpoint()


@pytest.fixture(scope="session")
def tiny_count(tiny_checkpoint: Path):
    from common.prompts.fit import load_token_counter

    return load_token_counter(tiny_checkpoint)


@pytest.fixture(scope="session")
def tiny_backend(tiny_checkpoint: Path):
    from common.llm.transformers_backend import TransformersBackend

    return TransformersBackend(tiny_checkpoint, model="tiny-qwen2", device="cpu")


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"
