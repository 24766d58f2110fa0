"""Fixtures for the LLM backend tests: the tiny random model, loaded once per session."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.helpers.models import tiny_qwen2_checkpoint

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

SYSTEM = "You are an autonomous intelligent agent tasked with navigating a web browser."
MESSAGES = [
    {"role": "system", "content": SYSTEM},
    {
        "role": "user",
        "content": "OBJECTIVE: open the account page\nURL: http://localhost:7770/\n[12] link 'My Account'",
    },
]


@pytest.fixture(scope="session")
def tiny_checkpoint() -> Path:
    return tiny_qwen2_checkpoint()


@pytest.fixture(scope="session")
def tiny_backend(tiny_checkpoint: Path):
    from common.llm.transformers_backend import TransformersBackend

    return TransformersBackend(tiny_checkpoint, model="tiny-qwen2", device="cpu")


@pytest.fixture
def messages() -> list[dict[str, str]]:
    return [dict(m) for m in MESSAGES]


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"
