"""LLM backends behind one interface; ``build_backend`` picks one from settings.

Importing this package never imports torch, transformers or vllm: those load only when their
backend is built, so services on the ``openai`` or ``scripted`` backend stay light.
"""

from __future__ import annotations

from common.llm.base import (
    Completion,
    Constraint,
    Generation,
    LLMBackend,
    LLMError,
    LLMRequestError,
    LLMTimeout,
    Message,
)
from common.llm.openai_backend import OpenAIBackend
from common.llm.scripted import ScriptedBackend
from common.settings import BackendSettings

__all__ = [
    "BackendSettings",
    "Completion",
    "Constraint",
    "Generation",
    "LLMBackend",
    "LLMError",
    "LLMRequestError",
    "LLMTimeout",
    "Message",
    "OpenAIBackend",
    "ScriptedBackend",
    "build_backend",
]


def build_backend(settings: BackendSettings) -> LLMBackend:
    """The backend ``settings.backend`` names, configured from the rest of ``settings``."""
    if settings.backend == "scripted":
        if not settings.script:
            raise LLMError("the scripted backend needs settings.script (a JSON file or 'module:function')")
        return ScriptedBackend.from_script(settings.script, model=settings.model)
    if settings.backend == "openai":
        return OpenAIBackend(
            settings.base_url,
            settings.model,
            api_key=settings.api_key,
            timeout_s=settings.timeout_s,
            max_retries=settings.max_retries,
        )
    if settings.backend == "transformers":
        if not settings.model_path:
            raise LLMError("the transformers backend needs settings.model_path (a checkpoint directory)")
        from common.llm.transformers_backend import TransformersBackend

        return TransformersBackend(
            settings.model_path,
            model=settings.model,
            gguf_file=settings.gguf_file,
            adapter_path=settings.adapter_path,
            device=settings.device,
            max_model_len=settings.max_model_len,
        )
    if settings.backend == "vllm":
        from common.llm.vllm_backend import VLLMBackend

        return VLLMBackend.from_settings(settings)
    raise LLMError(f"unknown backend {settings.backend!r}; choose openai, vllm, transformers or scripted")
