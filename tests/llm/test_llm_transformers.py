"""The transformers backend on the tiny random Qwen2: batching, seeds, counts, stop, constraints."""

from __future__ import annotations

import asyncio

import pytest
import regex

from common.llm import BackendSettings, Constraint, LLMError, LLMRequestError, build_backend
from common.llm.transformers_backend import TransformersBackend

pytestmark = pytest.mark.anyio


async def test_n_completions_come_from_one_batched_generate(tiny_backend, messages, monkeypatch) -> None:
    calls = []
    real_generate = tiny_backend.network.generate

    def counting_generate(**kwargs):
        cache = kwargs[tiny_backend._cache_key]
        calls.append({"rows": kwargs["input_ids"].shape[0], "cached": cache.get_seq_length()})
        return real_generate(**kwargs)

    monkeypatch.setattr(tiny_backend.network, "generate", counting_generate)
    generation = await tiny_backend.generate(messages, n=4, max_tokens=8, seed=3)
    assert len(generation.completions) == 4
    # one generate of 4 rows, continuing from one prefill of all prompt tokens but the last
    assert calls == [{"rows": 4, "cached": generation.prompt_tokens - 1}]


async def test_shared_prefill_samples_what_num_return_sequences_samples(tiny_backend, messages) -> None:
    import torch

    generation = await tiny_backend.generate(messages, n=3, max_tokens=10, seed=17)
    tokenizer = tiny_backend.tokenizer
    prompt = tokenizer.apply_chat_template(messages, tokenize=False, add_generation_prompt=True)
    encoded = tokenizer(prompt, return_tensors="pt", add_special_tokens=False)
    torch.manual_seed(17)
    with torch.inference_mode():
        plain = tiny_backend.network.generate(
            **encoded,
            do_sample=True,
            num_return_sequences=3,
            max_new_tokens=10,
            top_k=0,
            top_p=1.0,
            eos_token_id=tiny_backend.end_ids,
            pad_token_id=tiny_backend.pad_id,
        )
    prompt_len = encoded["input_ids"].shape[1]
    expected = [c.text for c in map(tiny_backend._completion, plain[:, prompt_len:].tolist(), [None] * 3)]
    assert generation.texts == expected


async def test_same_seed_same_texts_other_seed_other_texts(tiny_backend, messages) -> None:
    first = await tiny_backend.generate(messages, n=3, max_tokens=12, seed=11)
    again = await tiny_backend.generate(messages, n=3, max_tokens=12, seed=11)
    other = await tiny_backend.generate(messages, n=3, max_tokens=12, seed=12)
    assert first.texts == again.texts
    assert first.texts != other.texts


async def test_concurrent_calls_keep_their_seeds(tiny_backend, messages) -> None:
    """The lock and the forked generator keep concurrent callers from disturbing each other's RNG."""
    alone_a = await tiny_backend.generate(messages, n=2, max_tokens=10, seed=1)
    alone_b = await tiny_backend.generate(messages, n=2, max_tokens=10, seed=2)
    together = await asyncio.gather(
        tiny_backend.generate(messages, n=2, max_tokens=10, seed=1),
        tiny_backend.generate(messages, n=2, max_tokens=10, seed=2),
    )
    assert [g.texts for g in together] == [alone_a.texts, alone_b.texts]


async def test_token_counts_come_from_the_tokenizer(tiny_backend, messages) -> None:
    generation = await tiny_backend.generate(messages, n=2, max_tokens=7, seed=5)
    prompt = tiny_backend.tokenizer.apply_chat_template(messages, tokenize=False, add_generation_prompt=True)
    assert generation.prompt_tokens == len(
        tiny_backend.tokenizer(prompt, add_special_tokens=False)["input_ids"]
    )
    for completion in generation.completions:
        # a random model rarely stops by itself: each row ran to max_tokens or ended on its end token
        assert 1 <= completion.completion_tokens <= 7
        if completion.finish_reason == "length":
            assert completion.completion_tokens == 7
    assert generation.completion_tokens == sum(c.completion_tokens for c in generation.completions)
    assert generation.model == "tiny-qwen2"
    assert generation.latency_s > 0


async def test_stop_string_cuts_the_text_where_the_unstopped_text_has_it(tiny_backend, messages) -> None:
    free = await tiny_backend.generate(messages, n=1, max_tokens=24, seed=21)
    text = free.completions[0].text
    assert len(text) > 8
    stop = text[5:7]
    stopped = await tiny_backend.generate(messages, n=1, max_tokens=24, seed=21, stop=[stop])
    assert stopped.completions[0].text == text[: text.find(stop)]
    assert stopped.completions[0].finish_reason == "stop"
    assert stopped.completions[0].completion_tokens < free.completions[0].completion_tokens


async def test_temperature_zero_is_greedy_and_repeated_n_times(tiny_backend, messages) -> None:
    greedy = await tiny_backend.generate(messages, n=3, max_tokens=8, temperature=0.0, seed=1)
    again = await tiny_backend.generate(messages, n=1, max_tokens=8, temperature=0.0, seed=99)
    assert len(set(greedy.texts)) == 1
    assert greedy.texts[0] == again.texts[0]
    assert greedy.completion_tokens == 3 * greedy.completions[0].completion_tokens


async def test_choice_constraint_yields_only_the_choices(tiny_backend, messages) -> None:
    choices = ["click [12]", "go_back", "scroll [down]"]
    generation = await tiny_backend.generate(
        messages, n=6, max_tokens=16, seed=4, constraint=Constraint(choice=choices)
    )
    assert all(text in choices for text in generation.texts), generation.texts
    assert all(c.finish_reason == "stop" for c in generation.completions)


async def test_regex_constraint_yields_whole_matches(tiny_backend, messages) -> None:
    pattern = r"(click|hover) \[\d{1,3}\]"
    generation = await tiny_backend.generate(
        messages, n=5, max_tokens=20, seed=8, constraint=Constraint(regex=pattern)
    )
    assert all(regex.fullmatch(pattern, text) for text in generation.texts), generation.texts


async def test_free_text_then_an_action_matches_the_whole_pattern(tiny_backend, messages) -> None:
    """A loose stretch (drawn token by token) followed by a tight one (the allowed set walked)."""
    pattern = r"[a-z ]{0,12}ACTION: (?:go_back|click \[(?:12|7)\])"
    generation = await tiny_backend.generate(
        messages, n=4, max_tokens=48, seed=2, constraint=Constraint(regex=pattern)
    )
    assert all(regex.fullmatch(pattern, text) for text in generation.texts), generation.texts


async def test_greedy_decoding_honours_the_constraint(tiny_backend, messages) -> None:
    choices = ["click [12]", "go_back"]
    generation = await tiny_backend.generate(
        messages, n=2, max_tokens=16, temperature=0.0, constraint=Constraint(choice=choices)
    )
    assert generation.texts[0] in choices and generation.texts[0] == generation.texts[1]


async def test_unsupported_and_invalid_constraints_are_refused(tiny_backend, messages) -> None:
    with pytest.raises(LLMRequestError, match="not json_schema"):
        await tiny_backend.generate(messages, constraint=Constraint(json_schema={"type": "object"}))
    with pytest.raises(LLMRequestError, match="invalid constraint regex"):
        await tiny_backend.generate(messages, constraint=Constraint(regex="click [("))


async def test_prompt_longer_than_the_context_is_refused(tiny_checkpoint, messages) -> None:
    backend = TransformersBackend(tiny_checkpoint, device="cpu", max_model_len=40)
    with pytest.raises(LLMRequestError, match="exceeds the model's context of 40"):
        await backend.generate(messages, max_tokens=16)


async def test_generation_does_not_block_the_event_loop(tiny_backend, messages) -> None:
    ticks = 0
    task = asyncio.create_task(tiny_backend.generate(messages, n=2, max_tokens=64, seed=0))
    while not task.done():
        ticks += 1
        await asyncio.sleep(0.001)
    await task
    assert ticks > 1


async def test_peft_adapter_changes_the_output(tiny_checkpoint, tiny_backend, messages, tmp_path) -> None:
    from peft import LoraConfig, PeftModel, get_peft_model
    from transformers import AutoModelForCausalLM

    base = AutoModelForCausalLM.from_pretrained(tiny_checkpoint)
    config = LoraConfig(r=4, lora_alpha=16, target_modules=["q_proj", "v_proj"], init_lora_weights=False)
    get_peft_model(base, config).save_pretrained(tmp_path / "adapter")

    adapted = build_backend(
        BackendSettings(
            backend="transformers",
            model="tiny-lora",
            model_path=str(tiny_checkpoint),
            adapter_path=str(tmp_path / "adapter"),
            device="cpu",
        )
    )
    assert isinstance(adapted.network, PeftModel)
    plain = await tiny_backend.generate(messages, max_tokens=12, temperature=0.0)
    with_adapter = await adapted.generate(messages, max_tokens=12, temperature=0.0)
    assert with_adapter.texts != plain.texts
    sampled = await adapted.generate(messages, n=2, max_tokens=6, seed=1)  # the shared-prefill path
    assert len(sampled.completions) == 2 and sampled.completion_tokens >= 2


def test_missing_checkpoint_gguf_or_adapter_fail_clearly(tiny_checkpoint, tmp_path) -> None:
    with pytest.raises(LLMError, match="is not a directory"):
        TransformersBackend(tmp_path / "nope")
    with pytest.raises(LLMError, match="GGUF file"):
        TransformersBackend(tiny_checkpoint, gguf_file="model.Q4_1.gguf")
    with pytest.raises(LLMError, match="cannot load adapter"):
        TransformersBackend(tiny_checkpoint, adapter_path=tmp_path)
    with pytest.raises(LLMError, match="cannot load a checkpoint"):
        TransformersBackend(tmp_path)


async def test_engine_failures_become_llm_errors(tiny_backend, messages, monkeypatch) -> None:
    def out_of_memory(**kwargs):
        raise RuntimeError("DefaultCPUAllocator: not enough memory")

    monkeypatch.setattr(tiny_backend.network, "generate", out_of_memory)
    with pytest.raises(LLMError, match="transformers generation failed: RuntimeError: DefaultCPUAllocator"):
        await tiny_backend.generate(messages, max_tokens=4)


def one_shot_and_prefix(backend, messages, generation, k: int) -> tuple[str, str]:
    """The text of the first ``k`` generated tokens, and the rest of the one-shot text."""
    tokenizer = backend.tokenizer
    prompt = tokenizer.apply_chat_template(messages, tokenize=False, add_generation_prompt=True)
    ids = tokenizer(prompt + generation.texts[0], add_special_tokens=False)["input_ids"]
    generated = ids[generation.prompt_tokens :]
    prefix = tokenizer.decode(generated[:k])
    assert generation.texts[0].startswith(prefix)
    return prefix, generation.texts[0][len(prefix) :]


async def test_a_continued_message_yields_the_tail_of_the_one_shot_generation(tiny_backend, messages) -> None:
    one_shot = await tiny_backend.generate(messages, max_tokens=12, temperature=0, seed=4)
    prefix, tail = one_shot_and_prefix(tiny_backend, messages, one_shot, k=5)
    continued = await tiny_backend.generate(
        [*messages, {"role": "assistant", "content": prefix}],
        max_tokens=7,
        temperature=0,
        seed=4,
        continue_final_message=True,
    )
    # the continued prompt is the one-shot prompt plus the five tokens, so greedy goes on alike
    assert continued.prompt_tokens == one_shot.prompt_tokens + 5
    assert continued.texts == [tail]  # the continuation only, not the prefix again
    assert continued.completion_tokens == 7


async def test_continuing_needs_an_assistant_message_last(tiny_backend, messages) -> None:
    with pytest.raises(LLMRequestError, match="needs an assistant message last"):
        await tiny_backend.generate(messages, max_tokens=4, continue_final_message=True)


async def test_a_cancelled_call_stops_within_one_step_and_frees_the_model(tiny_backend, messages) -> None:
    before = tiny_backend.stats.cancelled
    task = asyncio.create_task(tiny_backend.generate(messages, max_tokens=1900, temperature=0))
    while tiny_backend.running is None or tiny_backend.running.steps < 3:
        await asyncio.sleep(0.001)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    run = tiny_backend.stats.last_cancelled
    assert tiny_backend.stats.cancelled == before + 1
    assert run.steps_after_cancel <= 1 and run.steps < 1900
    assert tiny_backend.running is None
    # a call cancelled while it waits for the model never runs
    first = asyncio.create_task(tiny_backend.generate(messages, max_tokens=1900, temperature=0))
    while tiny_backend.running is None:
        await asyncio.sleep(0.001)
    waiting = asyncio.create_task(tiny_backend.generate(messages, max_tokens=1900, temperature=0))
    await asyncio.sleep(0.05)
    waiting.cancel()
    with pytest.raises(asyncio.CancelledError):
        await waiting
    assert tiny_backend.stats.last_cancelled.steps == 0
    first.cancel()
    with pytest.raises(asyncio.CancelledError):
        await first
    assert tiny_backend.stats.cancelled == before + 3
