"""An episode as a JSONL trace (``websynth.eval_episode.v1``): one file per episode, written atomically.

The first line is the episode (``"record": "episode"``: task, seed, trial, policy, verdict, totals,
final page), then one line per step (``"record": "step"``: the page the policy saw, its URL,
reasoning, raw reply, action, whether it ran, latencies, tokens). Files live at
``<trace_dir>/<run id>/<task>__seed<seed>__trial<trial>.jsonl``; a redelivered episode rewrites
the same file through a temporary file and a rename, so a reader never sees half an episode.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from dataclasses import asdict
from pathlib import Path
from typing import Any

from evaluation.task import Episode

SCHEMA = "websynth.eval_episode.v1"
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def trace_path(trace_dir: str | Path, run_id: str, task_id: str, seed: int, trial: int) -> Path:
    name = f"{_UNSAFE.sub('_', task_id)}__seed{seed}__trial{trial}.jsonl"
    return Path(trace_dir) / run_id / name


def trace_records(episode: Episode, meta: dict[str, Any]) -> list[dict[str, Any]]:
    verdict = episode.verdict
    head = {
        "schema": SCHEMA,
        "record": "episode",
        **meta,
        "suite": episode.suite,
        "task_id": episode.task_id,
        "seed": episode.seed,
        "trial": episode.trial,
        "objective": episode.objective,
        "start_url": episode.start_url,
        "success": episode.success,
        "score": verdict.score if verdict else 0.0,
        "verdict_reason": verdict.reason if verdict else "",
        "verdict_details": verdict.details if verdict else {},
        "stop_reason": str(episode.stop_reason) if episode.stop_reason else None,
        "stop_detail": episode.stop_detail,
        "answer": episode.answer,
        "final_url": episode.final_url,
        "final_observation": episode.final_observation,
        "steps": len(episode.steps),
        "prompt_tokens": sum(s.prompt_tokens for s in episode.steps),
        "completion_tokens": sum(s.completion_tokens for s in episode.steps),
        "duration_s": episode.duration_s,
        "error": episode.error,
    }
    return [head, *({"schema": SCHEMA, "record": "step", **asdict(s)} for s in episode.steps)]


def write_trace(path: Path, episode: Episode, meta: dict[str, Any]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as out:
            for record in trace_records(episode, meta):
                out.write(json.dumps(record, ensure_ascii=False) + "\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_trace(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
