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


@pytest.fixture(scope="session", autouse=True)
def _one_torch_thread():
    """Run torch single-threaded here unless OMP_NUM_THREADS says otherwise.

    The test machines share two cores between many parallel jobs; oversubscribed OpenMP threads
    spin-wait, which made one SmolLM2 decode step 16x slower (1.3 s of CPU against 0.08 s) when
    measured under that load. Restored after the session.
    """
    import torch

    before = torch.get_num_threads()
    if "OMP_NUM_THREADS" not in os.environ:
        torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
