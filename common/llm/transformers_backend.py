"""The ``transformers`` backend: a local checkpoint on CPU or GPU, for laptops and tests.

Loads ``model_path`` (a checkpoint directory, or with ``gguf_file`` a GGUF file inside it that
transformers dequantizes), optionally wraps it with a PEFT adapter, and applies the tokenizer's
chat template. The ``n`` completions of one call are sampled in ONE batched ``generate`` of ``n``
rows that share one prefill of the prompt. Sampling is plain temperature sampling (``top_k=0,
top_p=1``, as vLLM's defaults); ``temperature=0`` is greedy decoding, whose single result is
repeated ``n`` times. A seed fixes the texts: the global torch generator is forked, seeded, and
restored around the call.

``generate`` blocks, so it runs in a worker thread and a lock lets one call at a time use the
model; the event loop keeps serving other requests meanwhile.

Supported constraints: ``regex`` and ``choice`` (see ``common.llm.constraints``); ``json_schema``
raises ``LLMRequestError``.
"""

from __future__ import annotations

import asyncio
import inspect
import threading
import time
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
    cut_at_stop,
)


class TransformersBackend:
    name = "transformers"

    def __init__(
        self,
        model_path: str | Path,
        *,
        model: str | None = None,
        gguf_file: str | None = None,
        adapter_path: str | Path | None = None,
        device: str = "auto",
        max_model_len: int | None = None,
    ) -> None:
        import torch
        from transformers import AutoModelForCausalLM, AutoTokenizer

        path = Path(model_path)
        if not path.is_dir():
            raise LLMError(f"transformers backend: model_path {path} is not a directory")
        if gguf_file is not None and not (path / gguf_file).is_file():
            raise LLMError(f"transformers backend: GGUF file {path / gguf_file} not found")
        self.device = ("cuda" if torch.cuda.is_available() else "cpu") if device == "auto" else device
        dtype = torch.bfloat16 if self.device.startswith("cuda") else torch.float32
        extra: dict[str, Any] = {"gguf_file": gguf_file} if gguf_file else {}
        try:
            self.tokenizer = AutoTokenizer.from_pretrained(path, **extra)
            network = AutoModelForCausalLM.from_pretrained(path, dtype=dtype, **extra)
        except (OSError, ValueError) as exc:
            raise LLMError(f"transformers backend: cannot load a checkpoint from {path}: {exc}") from exc
        if adapter_path is not None:
            from peft import PeftModel

            try:
                network = PeftModel.from_pretrained(network, str(adapter_path))
            except (OSError, ValueError) as exc:
                raise LLMError(f"transformers backend: cannot load adapter {adapter_path}: {exc}") from exc
        if self.tokenizer.chat_template is None:
            raise LLMError(f"transformers backend: the tokenizer in {path} has no chat template")
        self.network = network.to(self.device).eval()
        self.model = model or path.name
        config = self.network.config
        self.max_model_len = max_model_len or getattr(config, "max_position_embeddings", None)
        self.end_ids = _end_token_ids(self.tokenizer, self.network)
        self.pad_id = (
            self.tokenizer.pad_token_id if self.tokenizer.pad_token_id is not None else self.end_ids[0]
        )
        self._lock = threading.Lock()
        self._trie = None
        # transformers 5.2x renamed the KV-cache argument and output field past_key_values -> cache
        base = network.get_base_model() if hasattr(network, "get_base_model") else network
        forward_args = inspect.signature(base.forward).parameters
        self._cache_key = "cache" if "cache" in forward_args else "past_key_values"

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
    ) -> Generation:
        check_request(messages, n, temperature, max_tokens)
        pattern = None
        if constraint is not None:
            from common.llm.constraints import constraint_pattern

            pattern = constraint_pattern(constraint)
        start = time.perf_counter()
        try:
            generation = await asyncio.to_thread(
                self._generate_blocking, messages, n, temperature, max_tokens, seed, stop, pattern
            )
        except RuntimeError as exc:  # torch failures, out of memory included
            if isinstance(exc, LLMError):
                raise
            raise LLMError(f"transformers generation failed: {type(exc).__name__}: {exc}") from exc
        generation.latency_s = time.perf_counter() - start
        return generation

    def _generate_blocking(
        self,
        messages: list[Message],
        n: int,
        temperature: float,
        max_tokens: int,
        seed: int | None,
        stop: list[str] | None,
        pattern: Any,
    ) -> Generation:
        import torch

        try:
            prompt = self.tokenizer.apply_chat_template(messages, tokenize=False, add_generation_prompt=True)
        except Exception as exc:  # the template's own checks (e.g. roles it cannot render) raise anything
            raise LLMRequestError(f"the chat template rejected the messages: {exc}") from exc
        encoded = self.tokenizer(prompt, return_tensors="pt", add_special_tokens=False).to(self.device)
        prompt_len = int(encoded["input_ids"].shape[1])
        if self.max_model_len is not None and prompt_len + max_tokens > self.max_model_len:
            raise LLMRequestError(
                f"prompt ({prompt_len} tokens) + max_tokens ({max_tokens}) exceeds the model's "
                f"context of {self.max_model_len} tokens"
            )
        sample = temperature > 0
        rows = n if sample else 1
        kwargs: dict[str, Any] = {
            "max_new_tokens": max_tokens,
            "do_sample": sample,
            "eos_token_id": self.end_ids,
            "pad_token_id": self.pad_id,
        }
        if sample:
            kwargs.update(temperature=temperature, top_k=0, top_p=1.0)
        else:
            kwargs.update(temperature=None, top_k=None, top_p=None)
        if stop:
            kwargs.update(stop_strings=list(stop), tokenizer=self.tokenizer)
        with self._lock:
            if pattern is not None:
                kwargs["logits_processor"] = [self._regex_processor(pattern, prompt_len, temperature)]
            devices = [self.device] if self.device.startswith("cuda") else []
            with torch.random.fork_rng(devices=devices), torch.inference_mode():
                if seed is not None:
                    torch.manual_seed(seed)
                output = self.network.generate(**self._rows_with_shared_prefill(encoded, rows), **kwargs)
        rows = output[:, prompt_len:].tolist()
        completions = [self._completion(row, stop) for row in rows]
        if not sample:
            completions = [Completion(c.text, c.finish_reason, c.completion_tokens) for c in completions * n]
        return Generation(
            completions=completions,
            prompt_tokens=prompt_len,
            completion_tokens=sum(c.completion_tokens for c in completions),
            latency_s=0.0,
            model=self.model,
        )

    def _rows_with_shared_prefill(self, encoded: Any, rows: int) -> dict[str, Any]:
        """``generate`` inputs for ``rows`` samples of one prompt whose prefill is computed once.

        ``num_return_sequences`` would prefill the same prompt once per row; on CPU, with long
        pages, that prefill is most of the cost. Instead all prompt tokens but the last run through
        the model once, the key/value cache is repeated for each row, and ``generate`` continues
        the rows from there (same tokens, measured 2.4x faster for n=4 on a 667-token prompt).
        """
        ids, mask = encoded["input_ids"], encoded["attention_mask"]
        if rows == 1 or ids.shape[1] < 2:
            return {"input_ids": ids, "attention_mask": mask}
        prefill = self.network(input_ids=ids[:, :-1], attention_mask=mask[:, :-1], use_cache=True)
        cache = prefill[self._cache_key]
        cache.batch_repeat_interleave(rows)
        repeated = {"input_ids": ids.repeat(rows, 1), "attention_mask": mask.repeat(rows, 1)}
        return {**repeated, self._cache_key: cache}

    def _regex_processor(self, pattern: Any, prompt_len: int, temperature: float) -> Any:
        from common.llm.constraints import RegexLogitsProcessor, TokenTrie

        if self._trie is None:
            self._trie = TokenTrie(self.tokenizer, self.network.config.vocab_size)
        return RegexLogitsProcessor(
            self._trie, pattern, self.tokenizer, prompt_len, self.end_ids, temperature
        )

    def _completion(self, row: list[int], stop: list[str] | None) -> Completion:
        """One returned row: text up to the first end/pad token, its reason and its token count."""
        from common.llm.constraints import decode

        end = next((i for i, t in enumerate(row) if t in self.end_ids or t == self.pad_id), None)
        generated = row if end is None else row[:end]
        text, stopped_by_string = cut_at_stop(decode(self.tokenizer, generated), stop)
        if end is None and not stopped_by_string:
            return Completion(text, "length", len(generated))
        # an end-of-text token the model chose counts; padding after a stop string does not
        chose_end = end is not None and row[end] in self.end_ids and not stopped_by_string
        return Completion(text, "stop", len(generated) + int(chose_end))

    async def aclose(self) -> None:
        self._trie = None


def _end_token_ids(tokenizer: Any, network: Any) -> list[int]:
    configured = network.generation_config.eos_token_id
    ids = configured if isinstance(configured, list) else [configured]
    ids = [i for i in [*ids, tokenizer.eos_token_id] if i is not None]
    if not ids:
        raise LLMError("transformers backend: the model defines no end-of-text token")
    return list(dict.fromkeys(ids))
