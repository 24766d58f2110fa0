"""A local OpenAI-compatible endpoint over any LLM backend (see app.py for what it serves)."""

from services.openai_compat.app import create_app
from services.openai_compat.server import serve

__all__ = ["create_app", "serve"]
