"""Stage 2b (with a teacher): UI-understanding (TextUI) data from the train episodes' transitions.

The configured teacher (an OpenAI-compatible endpoint in real use) answers the paper's three
TextUI questions, dense captioning, element functionality and state transition, on every real
transition of the train seeds (``training.textui.build_textui``: deduplicated, bad answers
dropped with their reason, a dataset card beside the files). Each policy adapter then trains on
these files first (stage 1 of the curriculum, in the paper's order) and on its trajectories
second. Held-out seeds are never shown to the teacher.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path
from typing import Any

from pipeline.config import PipelineConfig
from pipeline.training import base_model_path
from pipeline.world_model import episode_transitions, split_episodes
from training.progress import ProgressCallback, no_progress


def run_textui(
    config: PipelineConfig,
    collected: dict[str, Any],
    run_dir: Path,
    on_progress: ProgressCallback = no_progress,
) -> dict[str, Any]:
    from common.llm import build_backend
    from common.prompts.fit import load_token_counter
    from training.teacher import Teacher
    from training.textui import KINDS, build_textui

    assert config.teacher is not None, "the textui stage runs only with a teacher"
    started = time.perf_counter()
    train, _ = split_episodes(config, collected["episodes_file"])
    out = run_dir / "data" / "textui"
    base = base_model_path(config)
    count = load_token_counter(base)
    backend = build_backend(config.teacher)
    teacher = Teacher(backend, max_tokens=config.teacher.max_tokens, temperature=config.teacher.temperature)

    async def build() -> Any:
        try:
            return await build_textui(
                episode_transitions(train),
                teacher,
                out,
                seed=config.seed,
                max_tokens=config.train.max_length,
                count=count,
                tokenizer=str(base),
                on_progress=on_progress,
            )
        finally:
            await backend.aclose()

    report = asyncio.run(build())
    return {
        "teacher": teacher.name,
        "dir": str(out),
        # stage 1's files in the paper's order; none when every answer was dropped (then the
        # policy adapters train stage 2 alone and the report says why)
        "files": [str(report.file(k)) for k in KINDS if report.counts.get(k)],
        "counts": dict(report.counts),
        "dropped": dict(report.dropped),
        "rows": report.total,
        "wall_s": time.perf_counter() - started,
    }
