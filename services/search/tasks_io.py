"""Reading WebArena task configs into search jobs.

A WebArena config carries the objective (``intent``) and the ``start_url`` but not the page: the
search starts from a page the world model can read, so a config is usable only with its start page
in ``state`` (as the WebSynthesis reference code's configs have it). A file is a JSON list of
configs (``test.raw.json``), one config object (``config_files/<id>.json``) or JSON Lines
(``initial_states.jsonl``, whose records hold ``intents`` and ``task_ids`` lists sharing one page:
one job per intent).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

from pydantic import ValidationError

from services.search.schemas import JobCreate, SearchOptions


class TaskFileError(ValueError):
    """A body that is neither JSON nor JSON Lines of config objects."""


@dataclass
class ConfigJob:
    """One job from a config: its request and the config it came from (without the page)."""

    index: int
    request: JobCreate
    task_config: dict[str, Any]


@dataclass
class ConfigRejection:
    index: int
    task_id: str | None
    reason: str


def _reject_constant(name: str) -> None:
    raise ValueError(f"{name} is not a JSON number")


def _loads(text: str) -> Any:
    """``json.loads`` that refuses what Python reads but no JSON store keeps (NaN, Infinity).

    Besides ``JSONDecodeError`` it raises ``ValueError`` (a non-standard constant, an integer
    longer than Python converts) and ``RecursionError`` (nesting deeper than the parser goes).
    """
    return json.loads(text, parse_constant=_reject_constant)


def _read(text: str) -> Any:
    try:
        return _loads(text)
    except RecursionError as exc:
        raise TaskFileError("the task-config file is nested too deeply") from exc
    except json.JSONDecodeError:
        raise
    except ValueError as exc:
        raise TaskFileError(f"the task-config file holds an unusable value: {exc}") from exc


def parse_task_file(body: bytes | str) -> list[Any]:
    """The configs of a task-config file, in order (not yet validated)."""
    try:
        text = body.decode("utf-8-sig") if isinstance(body, bytes) else body
    except UnicodeDecodeError as exc:
        raise TaskFileError(f"the task-config file is not UTF-8 text: {exc}") from exc
    if not text.strip():
        raise TaskFileError("the task-config file is empty")
    try:
        data = _read(text)
    except json.JSONDecodeError as whole_error:
        data = []
        for number, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            try:
                data.append(_read(line))
            except json.JSONDecodeError as exc:
                raise TaskFileError(
                    f"not JSON ({whole_error.msg} at line {whole_error.lineno}) "
                    f"nor JSON Lines (line {number}: {exc.msg})"
                ) from exc
    if isinstance(data, dict):
        return [data]
    if isinstance(data, list):
        return data
    raise TaskFileError(f"expected a list of task configs or one config object, got {type(data).__name__}")


def start_url_problem(start_url: str) -> str | None:
    """Why a job cannot start from ``start_url``: the world model is shown each page's URL and the
    page cache keys pages by it, so a job without one would search from a page nowhere."""
    if not start_url.strip():
        return (
            "no start_url: the job needs the URL of its start page (`websynth capture URL` takes the "
            "page and gives both)"
        )
    return None


def config_jobs(configs: list[Any], options: SearchOptions) -> tuple[list[ConfigJob], list[ConfigRejection]]:
    """Job requests for the usable configs and a reason for each other one."""
    jobs: list[ConfigJob] = []
    rejected: list[ConfigRejection] = []
    for index, config in enumerate(configs):
        try:
            requests = _jobs_of(config, options)
            for i, request in enumerate(requests):
                jobs.append(ConfigJob(index, request, _own_config(config, i, request)))
        except _Rejected as exc:
            rejected.append(ConfigRejection(index, _task_id(config), str(exc)))
    return jobs, rejected


def _own_config(config: dict[str, Any], i: int, request: JobCreate) -> dict[str, Any]:
    """The config a job keeps: without the page (the job has it) and, for a config of many
    intents, with its own intent in place of the list. Each job keeping the whole list made a
    bulk submit's storage grow with the square of its intents (20,000 intents: 1.3 GB)."""
    kept = {k: v for k, v in config.items() if k not in ("state", "intents", "task_ids")}
    if "intents" in config and "intent" not in config:
        kept.update(intent=request.objective, intent_index=i)
        if request.task_id is not None:
            kept["task_id"] = request.task_id
    return kept


class _Rejected(ValueError):
    pass


def _task_id(config: Any) -> str | None:
    if isinstance(config, dict) and config.get("task_id") is not None:
        return str(config["task_id"])
    return None


def _text_problem(text: str) -> str | None:
    if "\x00" in text:
        return "a NUL (\\u0000) character"
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return "a lone UTF-16 surrogate (an escape like \\ud800 without its pair)"
    return None


def _unstorable(value: Any, where: str = "config") -> str | None:
    """Why ``value`` cannot be kept in the jobs table's jsonb column, or None when it can."""
    if isinstance(value, str):
        problem = _text_problem(value)
        return f"{where} holds {problem}" if problem else None
    if isinstance(value, float) and not math.isfinite(value):
        return f"{where} holds the number {value}, which JSON cannot store"
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        key_problem = _text_problem(key) if isinstance(key, str) else None
        if key_problem:
            return f"{where} has a key with {key_problem}"
        problem = _unstorable(item, f"{where}.{key}")
        if problem:
            return problem
    return None


def _jobs_of(config: Any, options: SearchOptions) -> list[JobCreate]:
    if not isinstance(config, dict):
        raise _Rejected(f"a task config must be a JSON object, got {type(config).__name__}")
    problem = _unstorable(config)
    if problem:
        raise _Rejected(problem)
    state = config.get("state")
    if not isinstance(state, str) or not state.strip():
        raise _Rejected("no start page: the config needs the start page's accessibility tree in 'state'")
    if isinstance(config.get("intent"), str):
        intents = [(config["intent"], _task_id(config))]
    elif isinstance(config.get("intents"), list) and config["intents"]:
        ids = config.get("task_ids") or []
        if not isinstance(ids, list):
            raise _Rejected("'task_ids' must be a list (one id per intent)")
        intents = [
            (intent, str(ids[i]) if i < len(ids) else None) for i, intent in enumerate(config["intents"])
        ]
    else:
        raise _Rejected("no objective: the config needs an 'intent' string (or an 'intents' list)")
    start_url = config.get("start_url", "")
    if not isinstance(start_url, str):
        raise _Rejected("'start_url' must be a string")
    if problem := start_url_problem(start_url):
        raise _Rejected(problem)
    jobs = []
    for intent, task_id in intents:
        try:
            jobs.append(
                JobCreate(
                    objective=intent,
                    start_url=start_url,
                    observation=state,
                    task_id=task_id,
                    **options.model_dump(exclude_none=True),
                )
            )
        except ValidationError as exc:
            problems = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
            raise _Rejected(problems) from exc
    return jobs
