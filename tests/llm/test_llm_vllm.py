"""The vllm backend's request building, against a fake ``vllm`` package (vLLM needs a GPU).

The fake mirrors the real signatures the backend uses: ``SamplingParams`` and
``StructuredOutputsParams`` take only real keyword names (an old ``guided_*`` key would be a
TypeError here, where real vLLM ignores it silently), and ``StructuredOutputsParams`` insists on
exactly one constraint, as the real one does.
"""

from __future__ import annotations

import enum
import json
import subprocess
import sys
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from common.llm import BackendSettings, Constraint, LLMError, LLMRequestError, build_backend

pytestmark = pytest.mark.anyio


class FakeRequestOutputKind(enum.Enum):
    CUMULATIVE = 0
    DELTA = 1
    FINAL_ONLY = 2


@dataclass
class FakeStructuredOutputsParams:
    json: Any = None
    regex: str | None = None
    choice: list[str] | None = None
    grammar: str | None = None

    def __post_init__(self) -> None:
        if sum(v is not None for v in (self.json, self.regex, self.choice, self.grammar)) != 1:
            raise ValueError("exactly one structured output kind")


@dataclass
class FakeSamplingParams:
    n: int = 1
    temperature: float = 1.0
    top_p: float = 1.0
    top_k: int = 0
    seed: int | None = None
    stop: list[str] | None = None
    max_tokens: int | None = 16
    output_kind: FakeRequestOutputKind = FakeRequestOutputKind.CUMULATIVE
    structured_outputs: FakeStructuredOutputsParams | None = None


@dataclass
class FakeLoRARequest:
    lora_name: str
    lora_int_id: int
    lora_path: str


@dataclass
class FakeCompletionOutput:
    index: int
    text: str
    token_ids: list[int]
    finish_reason: str | None


@dataclass
class FakeRequestOutput:
    request_id: str
    prompt_token_ids: list[int]
    outputs: list[FakeCompletionOutput]
    finished: bool = True


@dataclass
class FakeAsyncLLM:
    """Records every request and answers ``n`` canned completions in reverse index order."""

    engine_args: dict[str, Any] = field(default_factory=dict)
    requests: list[dict[str, Any]] = field(default_factory=list)
    fail_with: Exception | None = None
    shut_down: bool = False

    @classmethod
    def from_engine_args(cls, engine_args: Any) -> FakeAsyncLLM:
        return cls(engine_args=dict(engine_args.kwargs))

    async def generate(self, prompt, sampling_params, request_id, *, lora_request=None):
        self.requests.append(
            {"prompt": prompt, "params": sampling_params, "request_id": request_id, "lora": lora_request}
        )
        if self.fail_with is not None:
            raise self.fail_with
        outputs = [
            FakeCompletionOutput(i, f"click [{i}]", list(range(3 + i)), "stop" if i else "length")
            for i in reversed(range(sampling_params.n))
        ]
        yield FakeRequestOutput(request_id, [1, 2, 3, 4, 5], outputs)

    def shutdown(self) -> None:
        self.shut_down = True


class FakeAsyncEngineArgs:
    def __init__(self, **kwargs: Any) -> None:
        self.kwargs = kwargs


@pytest.fixture
def fake_vllm(monkeypatch):
    """Install a fake ``vllm`` package (with the submodules the backend imports) in sys.modules."""
    modules = {
        "vllm": {"SamplingParams": FakeSamplingParams, "AsyncEngineArgs": FakeAsyncEngineArgs},
        "vllm.sampling_params": {
            "RequestOutputKind": FakeRequestOutputKind,
            "StructuredOutputsParams": FakeStructuredOutputsParams,
        },
        "vllm.lora": {},
        "vllm.lora.request": {"LoRARequest": FakeLoRARequest},
        "vllm.v1": {},
        "vllm.v1.engine": {},
        "vllm.v1.engine.async_llm": {"AsyncLLM": FakeAsyncLLM},
    }
    for name, attrs in modules.items():
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, module)


@pytest.fixture
def adapter_dir(tmp_path: Path) -> Path:
    path = tmp_path / "policy-v7"
    path.mkdir()
    (path / "adapter_config.json").write_text(json.dumps({"r": 12, "lora_alpha": 32}))
    return path


@pytest.fixture
def vllm_backend(fake_vllm, tiny_checkpoint, adapter_dir):
    settings = BackendSettings(
        backend="vllm",
        model="qwen-policy",
        model_path=str(tiny_checkpoint),
        adapter_path=str(adapter_dir),
        max_model_len=4096,
    )
    return build_backend(settings)


def test_engine_args_from_settings(vllm_backend, tiny_checkpoint) -> None:
    args = vllm_backend.engine.engine_args
    assert args["model"] == str(tiny_checkpoint)
    assert args["tokenizer"] == str(tiny_checkpoint)
    assert args["served_model_name"] == "qwen-policy"
    assert args["generation_config"] == "vllm"
    assert args["max_model_len"] == 4096
    assert args["enable_lora"] is True
    assert args["max_lora_rank"] == 16  # the adapter's r=12 rounded up to a rank vLLM accepts


def test_gguf_file_becomes_the_model_path(fake_vllm, tiny_checkpoint) -> None:
    settings = BackendSettings(backend="vllm", model="m", model_path=str(tiny_checkpoint), gguf_file="m.gguf")
    args = build_backend(settings).engine.engine_args
    assert args["model"] == str(tiny_checkpoint / "m.gguf")
    assert args["tokenizer"] == str(tiny_checkpoint)
    assert "enable_lora" not in args


async def test_request_carries_sampling_params_lora_and_chat_prompt(
    vllm_backend, messages, adapter_dir
) -> None:
    generation = await vllm_backend.generate(
        messages,
        n=3,
        temperature=0.7,
        max_tokens=64,
        seed=42,
        stop=["\nObservation"],
        constraint=Constraint(regex=r"click \[\d+\]"),
    )
    (request,) = vllm_backend.engine.requests
    params = request["params"]
    assert (params.n, params.seed, params.max_tokens, params.temperature) == (3, 42, 64, 0.7)
    assert params.stop == ["\nObservation"]
    assert params.output_kind is FakeRequestOutputKind.FINAL_ONLY
    assert params.structured_outputs == FakeStructuredOutputsParams(regex=r"click \[\d+\]")
    assert request["prompt"] == vllm_backend.tokenizer.apply_chat_template(
        messages, tokenize=False, add_generation_prompt=True
    )
    assert request["prompt"].endswith("<|im_start|>assistant\n")
    lora = request["lora"]
    assert lora.lora_path == str(adapter_dir.resolve())
    assert lora.lora_name.startswith("policy-v7-") and len(lora.lora_name) == len("policy-v7-") + 8
    assert lora.lora_int_id == 1

    assert generation.texts == ["click [0]", "click [1]", "click [2]"]  # ordered by index
    assert [c.completion_tokens for c in generation.completions] == [3, 4, 5]
    assert [c.finish_reason for c in generation.completions] == ["length", "stop", "stop"]
    assert generation.prompt_tokens == 5
    assert generation.completion_tokens == 12
    assert generation.model == "qwen-policy"


@pytest.mark.parametrize(
    ("constraint", "expected"),
    [
        (
            Constraint(choice=["go_back", "scroll [down]"]),
            FakeStructuredOutputsParams(choice=["go_back", "scroll [down]"]),
        ),
        (Constraint(json_schema={"type": "object"}), FakeStructuredOutputsParams(json={"type": "object"})),
        (None, None),
    ],
)
async def test_every_constraint_kind_maps_to_structured_outputs(
    vllm_backend, messages, constraint, expected
) -> None:
    await vllm_backend.generate(messages, constraint=constraint)
    assert vllm_backend.engine.requests[-1]["params"].structured_outputs == expected


async def test_unset_seed_and_stop_stay_unset(vllm_backend, messages) -> None:
    await vllm_backend.generate(messages)
    params = vllm_backend.engine.requests[-1]["params"]
    assert params.seed is None and params.stop is None and params.max_tokens == 512


async def test_engine_errors_become_llm_errors(vllm_backend, messages) -> None:
    vllm_backend.engine.fail_with = ValueError("prompt is longer than max_model_len")
    with pytest.raises(LLMRequestError, match="vllm refused the request: prompt is longer"):
        await vllm_backend.generate(messages)
    vllm_backend.engine.fail_with = RuntimeError("CUDA out of memory")
    with pytest.raises(LLMError, match="vllm engine failed: RuntimeError: CUDA out of memory"):
        await vllm_backend.generate(messages)


async def test_aclose_shuts_the_engine_down(vllm_backend) -> None:
    await vllm_backend.aclose()
    assert vllm_backend.engine.shut_down is True


def test_adapter_without_a_readable_rank_is_refused(fake_vllm, tiny_checkpoint, tmp_path) -> None:
    settings = BackendSettings(backend="vllm", model_path=str(tiny_checkpoint), adapter_path=str(tmp_path))
    with pytest.raises(LLMError, match="cannot read the LoRA rank"):
        build_backend(settings)


def test_missing_vllm_is_a_clear_error(monkeypatch, tiny_checkpoint) -> None:
    monkeypatch.setitem(sys.modules, "vllm", None)  # import vllm now raises ImportError
    with pytest.raises(LLMError, match="needs the vllm extra"):
        build_backend(BackendSettings(backend="vllm", model_path=str(tiny_checkpoint)))


def test_importing_common_llm_loads_neither_vllm_nor_torch() -> None:
    code = (
        "import sys, common.llm\n"
        "from common.llm import BackendSettings, build_backend\n"
        "build_backend(BackendSettings(backend='openai'))\n"
        "print(sorted(m for m in ('vllm', 'torch', 'transformers') if m in sys.modules))\n"
    )
    root = Path(__file__).resolve().parents[2]
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True
    )
    assert result.stdout.strip() == "[]"


async def test_continuing_a_reply_leaves_the_last_assistant_message_open(vllm_backend, messages) -> None:
    draft = {
        "role": "assistant",
        "content": "Let's think step-by-step. The link opens the cart.\nURL: http://a/cart\n",
    }
    await vllm_backend.generate([*messages, draft], continue_final_message=True)
    prompt = vllm_backend.engine.requests[-1]["prompt"]
    assert prompt == vllm_backend.tokenizer.apply_chat_template(
        [*messages, draft], tokenize=False, add_generation_prompt=False, continue_final_message=True
    )
    assert prompt.endswith(draft["content"])  # no end of turn, no new assistant turn after it
    with pytest.raises(LLMRequestError, match="assistant message last"):
        await vllm_backend.generate(messages, continue_final_message=True)
