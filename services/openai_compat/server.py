"""Run the local OpenAI-compatible server from settings (``websynth serve openai`` calls this)."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Sequence
from pathlib import Path

import uvicorn

from common.llm import LLMBackend, LLMError, build_backend
from common.settings import BackendSettings
from services.openai_compat.app import create_app

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def serve(
    settings: BackendSettings,
    *,
    host: str = "127.0.0.1",
    port: int = 8000,
    model_name: str | None = None,
    aliases: Sequence[str] = (),
    api_key: str | None = None,
    log_level: str = "info",
    max_concurrency: int = 1,
    max_queue: int = 8,
    threads: int | None = None,
) -> None:
    """Serve the backend ``settings`` describes until interrupted (blocking).

    The server starts listening first and loads the model in the background, so ``/health/live``
    answers at once and ``/health`` turns ready when the weights are in. A load that fails stops
    the server and raises its ``LLMError`` here, so the command prints one line, not a traceback.
    Typically ``settings`` names the transformers backend over a local checkpoint; the served model
    name defaults to ``settings.model``, which is what clients put in ``"model"`` (or an alias).
    ``threads`` sets torch's CPU threads (default: torch's own choice).
    """
    logging.basicConfig(level=log_level.upper(), format=LOG_FORMAT)
    if settings.backend in ("transformers", "vllm") and settings.model_path:
        path = Path(settings.model_path)
        if not path.is_dir():  # say so now, not after the server has started
            raise LLMError(f"{settings.backend} backend: model_path {path} is not a directory")
    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    failures: list[BaseException] = []
    loaded: list[LLMBackend] = []
    server: uvicorn.Server | None = None

    def load() -> LLMBackend:
        backend = build_backend(settings)
        loaded.append(backend)
        return backend

    def stop(exc: BaseException) -> None:
        failures.append(exc)
        if server is not None:
            server.should_exit = True

    app = create_app(
        model_name=model_name or settings.model,
        load=load,
        on_load_failure=stop,
        aliases=aliases,
        api_key=api_key,
        max_concurrency=max_concurrency,
        max_queue=max_queue,
    )
    server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level=log_level))
    try:
        server.run()
    finally:
        for backend in loaded:
            asyncio.run(backend.aclose())
    if failures:
        exc = failures[0]
        raise exc if isinstance(exc, LLMError) else LLMError(f"{type(exc).__name__}: {exc}") from exc
