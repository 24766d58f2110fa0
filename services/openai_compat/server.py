"""Run the local OpenAI-compatible server from settings (``websynth serve openai`` calls this)."""

from __future__ import annotations

import asyncio

import uvicorn

from common.llm import build_backend
from common.settings import BackendSettings
from services.openai_compat.app import create_app


def serve(
    settings: BackendSettings,
    *,
    host: str = "127.0.0.1",
    port: int = 8000,
    model_name: str | None = None,
    api_key: str | None = None,
    log_level: str = "info",
) -> None:
    """Build the backend ``settings`` describes and serve it until interrupted (blocking).

    Typically ``settings`` names the transformers backend over a local checkpoint; the served model
    name defaults to ``settings.model``, which is what clients put in ``"model"``.
    """
    backend = build_backend(settings)
    app = create_app(backend, model_name or settings.model, api_key=api_key)
    try:
        uvicorn.run(app, host=host, port=port, log_level=log_level)
    finally:
        asyncio.run(backend.aclose())
