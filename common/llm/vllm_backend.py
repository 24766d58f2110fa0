"""The ``vllm`` backend: vLLM's ``AsyncLLM`` engine in this process (GPU machines).

vLLM is imported only inside this module's functions, so ``import common.llm`` works without it.
The engine and tokenizer are constructor arguments: ``from_settings`` builds the real ones, tests
pass a fake engine and check the request this backend builds.

Each call renders the chat template with the checkpoint's own tokenizer, then sends ONE request
with ``SamplingParams(n=..., seed=..., max_tokens=..., temperature=..., stop=...,
output_kind=FINAL_ONLY)`` so all ``n`` completions come back together; a constraint becomes
``StructuredOutputsParams(regex=|choice=|json=)``. An adapter is sent as a ``LoRARequest`` whose
name includes a hash of the adapter's path: vLLM keys its prefix cache by LoRA name, so a new
adapter version must never reuse an old name.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import time
import uuid
from pathlib import Path
from typing import Any

from common.llm.base import (
    Completion,
    Constraint,
    Generation,
    LLMError,
    LLMRequestError,
    Message,
    check_request,
    require_text_only,
)
from common.settings import BackendSettings

LORA_RANKS = (1, 8, 16, 32, 64, 128, 256, 320, 512)  # the values vLLM's max_lora_rank accepts


class VLLMBackend:
    name = "vllm"
    accepts_images = False  # text only: a message with an image part is refused (LLMRequestError)

    def __init__(self, engine: Any, tokenizer: Any, model: str, *, lora_request: Any = None) -> None:
        self.engine = engine
        self.tokenizer = tokenizer
        self.model = model
        self.lora_request = lora_request

    @classmethod
    def from_settings(cls, settings: BackendSettings) -> VLLMBackend:
        try:
            from transformers import AutoTokenizer
            from vllm import AsyncEngineArgs
            from vllm.v1.engine.async_llm import AsyncLLM
        except ImportError as exc:
            raise LLMError(f"the vllm backend needs the vllm extra (pip install '.[vllm]'): {exc}") from exc
        checkpoint = settings.model_path or settings.model
        model_arg = str(Path(checkpoint) / settings.gguf_file) if settings.gguf_file else checkpoint
        args: dict[str, Any] = {
            "model": model_arg,
            "tokenizer": checkpoint,
            "served_model_name": settings.model,
            "generation_config": "vllm",  # never apply generation_config.json's hidden sampling defaults
            "enable_prefix_caching": True,
        }
        if settings.max_model_len is not None:
            args["max_model_len"] = settings.max_model_len
        if settings.adapter_path is not None:
            args.update(enable_lora=True, max_loras=1, max_lora_rank=lora_rank_for(settings.adapter_path))
        engine = AsyncLLM.from_engine_args(AsyncEngineArgs(**args))
        tokenizer = AutoTokenizer.from_pretrained(checkpoint)
        return cls(engine, tokenizer, settings.model, lora_request=make_lora_request(settings.adapter_path))

    def render_prompt(self, messages: list[Message], continue_final_message: bool = False) -> str:
        """The chat template's prompt: a new assistant turn, or the last (assistant) message left
        open to be continued."""
        return self.tokenizer.apply_chat_template(
            messages,
            tokenize=False,
            add_generation_prompt=not continue_final_message,
            continue_final_message=continue_final_message,
        )

    def sampling_params(
        self,
        *,
        n: int,
        temperature: float,
        max_tokens: int,
        seed: int | None,
        stop: list[str] | None,
        constraint: Constraint | None,
    ) -> Any:
        from vllm import SamplingParams
        from vllm.sampling_params import RequestOutputKind, StructuredOutputsParams

        structured = None
        if constraint is not None:
            structured = StructuredOutputsParams(**constraint.to_structured_outputs())
        return SamplingParams(
            n=n,
            temperature=temperature,
            top_p=1.0,
            top_k=-1,
            max_tokens=max_tokens,  # vLLM's default is 16: always explicit
            seed=seed,
            stop=list(stop) if stop else None,
            output_kind=RequestOutputKind.FINAL_ONLY,
            structured_outputs=structured,
        )

    async def generate(
        self,
        messages: list[Message],
        *,
        n: int = 1,
        temperature: float = 1.0,
        max_tokens: int = 512,
        seed: int | None = None,
        stop: list[str] | None = None,
        constraint: Constraint | None = None,
        continue_final_message: bool = False,
    ) -> Generation:
        check_request(messages, n, temperature, max_tokens, continue_final_message)
        require_text_only(messages, self.name)
        start = time.perf_counter()
        prompt = self.render_prompt(messages, continue_final_message)
        try:
            params = self.sampling_params(
                n=n,
                temperature=temperature,
                max_tokens=max_tokens,
                seed=seed,
                stop=stop,
                constraint=constraint,
            )
            final = None
            async for output in self.engine.generate(
                prompt, params, request_id=uuid.uuid4().hex, lora_request=self.lora_request
            ):
                final = output
        except ValueError as exc:  # vLLM's validation errors (bad regex, prompt too long) are ValueErrors
            raise LLMRequestError(f"vllm refused the request: {exc}") from exc
        except Exception as exc:
            raise LLMError(f"vllm engine failed: {type(exc).__name__}: {exc}") from exc
        if final is None or not final.outputs:
            raise LLMError("vllm engine returned no output")
        completions = [
            Completion(
                text=o.text, finish_reason=o.finish_reason or "length", completion_tokens=len(o.token_ids)
            )
            for o in sorted(final.outputs, key=lambda o: o.index)
        ]
        return Generation(
            completions=completions,
            prompt_tokens=len(final.prompt_token_ids or []),
            completion_tokens=sum(c.completion_tokens for c in completions),
            latency_s=time.perf_counter() - start,
            model=self.model,
        )

    async def aclose(self) -> None:
        result = self.engine.shutdown()
        if inspect.isawaitable(result):
            await result


def make_lora_request(adapter_path: str | None) -> Any:
    """A ``LoRARequest`` named after the adapter directory and a hash of its absolute path."""
    if adapter_path is None:
        return None
    from vllm.lora.request import LoRARequest

    path = Path(adapter_path).resolve()
    digest = hashlib.sha1(str(path).encode()).hexdigest()[:8]
    return LoRARequest(lora_name=f"{path.name}-{digest}", lora_int_id=1, lora_path=str(path))


def lora_rank_for(adapter_path: str) -> int:
    """The smallest ``max_lora_rank`` vLLM accepts that fits the adapter's rank ``r``."""
    config_file = Path(adapter_path) / "adapter_config.json"
    try:
        rank = int(json.loads(config_file.read_text())["r"])
    except (OSError, ValueError, KeyError) as exc:
        raise LLMError(f"cannot read the LoRA rank from {config_file}: {exc}") from exc
    for allowed in LORA_RANKS:
        if allowed >= rank:
            return allowed
    raise LLMError(f"LoRA rank {rank} exceeds vLLM's largest max_lora_rank {LORA_RANKS[-1]}")
