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


def parse_task_file(body: bytes | str) -> list[Any]:
    """The configs of a task-config file, in order (not yet validated)."""
    text = body.decode("utf-8-sig") if isinstance(body, bytes) else body
    if not text.strip():
        raise TaskFileError("the task-config file is empty")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as whole_error:
        data = []
        for number, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            try:
                data.append(json.loads(line))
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


def config_jobs(configs: list[Any], options: SearchOptions) -> tuple[list[ConfigJob], list[ConfigRejection]]:
    """Job requests for the usable configs and a reason for each other one."""
    jobs: list[ConfigJob] = []
    rejected: list[ConfigRejection] = []
    for index, config in enumerate(configs):
        try:
            requests = _jobs_of(config, options)
            kept = {k: v for k, v in config.items() if k != "state"}
            jobs.extend(ConfigJob(index, request, kept) for request in requests)
        except _Rejected as exc:
            rejected.append(ConfigRejection(index, _task_id(config), str(exc)))
    return jobs, rejected


class _Rejected(ValueError):
    pass


def _task_id(config: Any) -> str | None:
    if isinstance(config, dict) and config.get("task_id") is not None:
        return str(config["task_id"])
    return None


def _jobs_of(config: Any, options: SearchOptions) -> list[JobCreate]:
    if not isinstance(config, dict):
        raise _Rejected(f"a task config must be a JSON object, got {type(config).__name__}")
    state = config.get("state")
    if not isinstance(state, str) or not state.strip():
        raise _Rejected("no start page: the config needs the start page's accessibility tree in 'state'")
    if isinstance(config.get("intent"), str):
        intents = [(config["intent"], _task_id(config))]
    elif isinstance(config.get("intents"), list) and config["intents"]:
        ids = config.get("task_ids") or []
        intents = [
            (intent, str(ids[i]) if i < len(ids) else None) for i, intent in enumerate(config["intents"])
        ]
    else:
        raise _Rejected("no objective: the config needs an 'intent' string (or an 'intents' list)")
    start_url = config.get("start_url", "")
    if not isinstance(start_url, str):
        raise _Rejected("'start_url' must be a string")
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
