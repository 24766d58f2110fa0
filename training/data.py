"""A stage's records: read, split into train and held-out eval, mixed, ordered, and checked to fit.

- **Held-out split**: a record is in the eval split when the first 8 hex digits of its chat's
  digest fall below ``eval_fraction`` (at least one record per file when the fraction is above 0
  and the file has two or more). The split is a property of the record, not of the order or the
  other files, so adding data never moves a record from eval into train.
- **Mix and order**: each file contributes ``weight`` passes per epoch (a seeded subset for the
  fraction); ``sequential`` keeps the files in the listed order, each shuffled within itself,
  ``shuffled`` mixes them. Epochs are laid out one after another with a fresh shuffle each; the
  trainer then reads the list in order (a sequential sampler), so a resumed run sees exactly the
  batches an uninterrupted one would.
- **Loss on the answer only**: a record becomes TRL's conversational prompt-completion form
  (``prompt`` = every turn before the last, ``completion`` = the last, assistant turn), for which
  ``SFTTrainer`` masks the prompt (``completion_only_loss``); this works with any chat template,
  with or without ``{% generation %}`` markers. Earlier assistant turns are context, not targets.
- **Nothing is cut**: a record whose whole chat is over ``max_length`` tokens would lose its answer
  to the trainer's truncation; ``check_lengths`` refuses to start instead, naming the records.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.prompts.fit import TokenCounter
from training.config import StageSpec, TrainConfigError
from training.records import RecordError, messages_key, read_chat_jsonl


@dataclass
class Record:
    messages: list[dict[str, Any]]
    origin: str  # "<file>:<line>"
    key: str


@dataclass
class StageData:
    train: list[Record] = field(default_factory=list)  # in training order, epochs laid out
    eval: list[Record] = field(default_factory=list)
    files: dict[str, tuple[int, int]] = field(default_factory=dict)  # file -> (train, eval) records


def read_records(path: Path) -> list[Record]:
    if not path.is_file():
        raise TrainConfigError(f"dataset {path} does not exist (build it with `websynth dataset ...`)")
    try:
        return [
            Record(r["messages"], f"{path}:{n}", messages_key(r["messages"]))
            for n, r in read_chat_jsonl(path)
        ]
    except RecordError as exc:
        raise TrainConfigError(str(exc)) from None


def held_out(records: list[Record], fraction: float) -> set[str]:
    """Keys of the eval records (see the module docstring)."""
    if fraction <= 0 or len(records) < 2:
        return set()
    chosen = {r.key for r in records if int(r.key[:8], 16) / 16**8 < fraction}
    if not chosen:
        chosen = {min(records, key=lambda r: r.key).key}
    if len(chosen) == len({r.key for r in records}):
        chosen.discard(max(records, key=lambda r: r.key).key)
    return chosen


def stage_data(stage: StageSpec, epochs: int, seed: int) -> StageData:
    data = StageData()
    per_file: list[list[Record]] = []
    for spec in stage.datasets:
        records = read_records(spec.path)
        if not records:
            raise TrainConfigError(f"dataset {spec.path} of stage {stage.name!r} has no records")
        evaluation = held_out(records, stage.eval_fraction)
        train = [r for r in records if r.key not in evaluation]
        data.eval += [r for r in records if r.key in evaluation]
        data.files[str(spec.path)] = (len(train), len(records) - len(train))
        per_file.append(train)
    for epoch in range(epochs):
        rng = random.Random(f"{seed}:{stage.name}:{epoch}")
        passes = [
            _passes(train, spec.weight, rng) for train, spec in zip(per_file, stage.datasets, strict=True)
        ]
        if stage.order == "shuffled":
            mixed = [r for p in passes for r in p]
            rng.shuffle(mixed)
            data.train += mixed
        else:
            for p in passes:
                rng.shuffle(p)
                data.train += p
    if not data.train:
        raise TrainConfigError(f"stage {stage.name!r} has no training records after the held-out split")
    return data


def _passes(records: list[Record], weight: float, rng: random.Random) -> list[Record]:
    whole, part = divmod(weight, 1)
    return records * int(whole) + rng.sample(records, round(part * len(records)))


def check_lengths(stage: StageSpec, data: StageData, max_length: int, count: TokenCounter) -> int:
    """The longest record's token count; ``TrainConfigError`` when any record is over ``max_length``."""
    over: dict[str, int] = {}
    longest = 0
    for record in {r.key: r for r in [*data.train, *data.eval]}.values():
        n = count(record.messages)
        longest = max(longest, n)
        if n > max_length:
            over[record.origin] = n
    if over:
        worst = sorted(over.items(), key=lambda kv: -kv[1])[:3]
        named = ", ".join(f"{origin} ({n} tokens)" for origin, n in worst)
        raise TrainConfigError(
            f"stage {stage.name!r}: {len(over)} record(s) are longer than max_length {max_length} and would "
            f"lose their answer to truncation, e.g. {named}. Fit the data (websynth dataset ... --max-tokens "
            f"{max_length} --tokenizer BASE_MODEL) or raise max_length."
        )
    return longest


def to_prompt_completion(records: list[Record]) -> list[dict[str, Any]]:
    return [{"prompt": r.messages[:-1], "completion": r.messages[-1:]} for r in records]
