"""The ``transformers`` backend: a local checkpoint on CPU or GPU, for laptops and tests.

Loads ``model_path`` (a checkpoint directory, or with ``gguf_file`` a GGUF file inside it that
transformers dequantizes), optionally wraps it with a PEFT adapter, and applies the tokenizer's
chat template. The ``n`` completions of one call are sampled in ONE batched ``generate`` of ``n``
rows that share one prefill of the prompt. Sampling is plain temperature sampling (``top_k=0,
top_p=1``, as vLLM's defaults); ``temperature=0`` is greedy decoding, whose single result is
repeated ``n`` times. A seed fixes the texts: the global torch generator is forked, seeded, and
restored around the call.

``generate`` blocks, so it runs in a worker thread and a lock lets one call at a time use the
model; the event loop keeps serving other requests meanwhile. Cancelling the awaiting task (a
client that went away) stops the generation within one decoding step: a stopping criterion reads
the call's cancel flag after every token, and a call still waiting for the lock gives up its turn.
The cancelled call waits for its thread to stop before it re-raises, so the model is free again
and ``stats`` is exact.

``continue_final_message=True`` continues the last (assistant) message instead of opening a new
turn: the chat template is rendered without a generation prompt and cut after that message's
content (transformers' ``continue_final_message``), and the returned text is the continuation
only, as vLLM's chat API answers ``continue_final_message=True, add_generation_prompt=False``.

Supported constraints: ``regex`` and ``choice`` (see ``common.llm.constraints``); ``json_schema``
raises ``LLMRequestError``.
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import logging
import threading
import time
from dataclasses import dataclass, field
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
    require_text_only,
)

log = logging.getLogger(__name__)
_LOCK_POLL_S = 0.05  # how often a call waiting for the model checks whether it was cancelled


@dataclass
class DecodeRun:
    """One ``generate`` call as its worker thread runs it: decoding steps done and the cancel flag.

    ``steps`` is the number of tokens each row has generated so far (the stopping criterion counts
    them); ``cancelled_at`` is ``steps`` at the moment cancellation was asked for.
    """

    rows: int = 1
    steps: int = 0
    cancelled_at: int | None = None
    _flag: threading.Event = field(default_factory=threading.Event, repr=False)

    @property
    def cancelled(self) -> bool:
        return self._flag.is_set()

    def cancel(self) -> None:
        if self.cancelled_at is None:
            self.cancelled_at = self.steps
        self._flag.set()

    @property
    def steps_after_cancel(self) -> int:
        return 0 if self.cancelled_at is None else self.steps - self.cancelled_at


@dataclass
class DecodeStats:
    """What the backend has decoded since it was loaded, cancelled calls included (for ``/metrics``)."""

    tokens: int = 0  # every generated token, all rows, finished or cancelled
    cancelled: int = 0  # calls cancelled while waiting or generating
    tokens_after_cancel: int = 0  # tokens generated between a cancel and the stop, all rows
    last_cancelled: DecodeRun | None = None


class TransformersBackend:
    name = "transformers"
    accepts_images = False  # text only: a message with an image part is refused (LLMRequestError)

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
        self.stats = DecodeStats()
        self.running: DecodeRun | None = None  # the call that holds the model now
        # transformers 5.2x renamed the KV-cache argument and output field past_key_values -> cache
        base = network.get_base_model() if hasattr(network, "get_base_model") else network
        forward_args = inspect.signature(base.forward).parameters
        self._cache_key = "cache" if "cache" in forward_args else "past_key_values"
        self.info = {
            "model": self.model,
            "path": str(path),
            "gguf_file": gguf_file,
            "adapter": str(adapter_path) if adapter_path is not None else None,
            "dtype": str(dtype).removeprefix("torch."),
            "device": self.device,
            "threads": torch.get_num_threads(),
            "parameters": sum(p.numel() for p in self.network.parameters()),
            "max_model_len": self.max_model_len,
        }
        log.info(
            "loaded %s from %s%s: adapter %s, %s on %s, torch threads %d, %.1fM parameters, context %s",
            self.model,
            path,
            f" ({gguf_file})" if gguf_file else "",
            self.info["adapter"] or "none",
            self.info["dtype"],
            self.device,
            self.info["threads"],
            self.info["parameters"] / 1e6,
            self.max_model_len,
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
        check_request(messages, n, temperature, max_tokens)
        require_text_only(messages, self.name)
        if continue_final_message and messages[-1]["role"] != "assistant":
            raise LLMRequestError(
                "continue_final_message needs an assistant message last (the text to continue), "
                f"got a {messages[-1]['role']} message"
            )
        pattern = None
        if constraint is not None:
            from common.llm.constraints import constraint_pattern

            pattern = constraint_pattern(constraint)
        start = time.perf_counter()
        run = DecodeRun()
        work = asyncio.ensure_future(
            asyncio.to_thread(
                self._generate_blocking,
                messages,
                n,
                temperature,
                max_tokens,
                seed,
                stop,
                pattern,
                continue_final_message,
                run,
            )
        )
        try:
            generation = await asyncio.shield(work)
        except asyncio.CancelledError:
            run.cancel()
            # the thread stops within one decoding step; let it, so the model is free again (a
            # failure now has nobody to go to: the caller is gone)
            with contextlib.suppress(Exception):
                await work
            self._count_cancelled(run, time.perf_counter() - start)
            raise
        except RuntimeError as exc:  # torch failures, out of memory included
            if isinstance(exc, LLMError):
                raise
            raise LLMError(f"transformers generation failed: {type(exc).__name__}: {exc}") from exc
        assert generation is not None  # only a cancelled run returns None
        generation.latency_s = time.perf_counter() - start
        return generation

    def _count_cancelled(self, run: DecodeRun, seconds: float) -> None:
        self.stats.cancelled += 1
        self.stats.tokens_after_cancel += run.steps_after_cancel * run.rows
        self.stats.last_cancelled = run
        if run.steps == 0 and run.cancelled_at == 0:
            log.info("generation cancelled before it started (%.2f s after the call)", seconds)
        else:
            log.info(
                "generation cancelled after %d tokens per row x %d rows (%d steps after the cancel), %.2f s",
                run.steps,
                run.rows,
                run.steps_after_cancel,
                seconds,
            )

    def _generate_blocking(
        self,
        messages: list[Message],
        n: int,
        temperature: float,
        max_tokens: int,
        seed: int | None,
        stop: list[str] | None,
        pattern: Any,
        continue_final_message: bool,
        run: DecodeRun,
    ) -> Generation | None:
        import torch
        from transformers import StoppingCriteriaList

        try:
            prompt = self.tokenizer.apply_chat_template(
                messages,
                tokenize=False,
                add_generation_prompt=not continue_final_message,
                continue_final_message=continue_final_message,
            )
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
        run.rows = rows
        kwargs: dict[str, Any] = {
            "max_new_tokens": max_tokens,
            "do_sample": sample,
            "eos_token_id": self.end_ids,
            "pad_token_id": self.pad_id,
            "stopping_criteria": StoppingCriteriaList([_CancelCheck(run)]),
        }
        if sample:
            kwargs.update(temperature=temperature, top_k=0, top_p=1.0)
        else:
            kwargs.update(temperature=None, top_k=None, top_p=None)
        if stop:
            kwargs.update(stop_strings=list(stop), tokenizer=self.tokenizer)
        while not self._lock.acquire(timeout=_LOCK_POLL_S):
            if run.cancelled:
                return None
        try:
            if run.cancelled:
                return None
            self.running = run
            if pattern is not None:
                kwargs["logits_processor"] = [self._regex_processor(pattern, prompt_len, temperature)]
            devices = [self.device] if self.device.startswith("cuda") else []
            with torch.random.fork_rng(devices=devices), torch.inference_mode():
                if seed is not None:
                    torch.manual_seed(seed)
                inputs = self._rows_with_shared_prefill(encoded, rows)
                if run.cancelled:  # a long prompt's prefill is one step too
                    return None
                output = self.network.generate(**inputs, **kwargs)
        finally:
            self.stats.tokens += run.steps * run.rows
            self.running = None
            self._lock.release()
        if run.cancelled:
            return None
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


class _CancelCheck:
    """A stopping criterion that counts decoding steps and stops every row once the run is cancelled.

    ``generate`` calls it after each new token, so a cancel takes effect after at most the one
    step that was running when it came.
    """

    def __init__(self, run: DecodeRun) -> None:
        self.run = run

    def __call__(self, input_ids: Any, scores: Any, **kwargs: Any) -> Any:
        import torch

        self.run.steps += 1
        rows = input_ids.shape[0]
        return torch.full((rows,), self.run.cancelled, dtype=torch.bool, device=input_ids.device)


def _end_token_ids(tokenizer: Any, network: Any) -> list[int]:
    configured = network.generation_config.eos_token_id
    ids = configured if isinstance(configured, list) else [configured]
    ids = [i for i in [*ids, tokenizer.eos_token_id] if i is not None]
    if not ids:
        raise LLMError("transformers backend: the model defines no end-of-text token")
    return list(dict.fromkeys(ids))
