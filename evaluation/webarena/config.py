"""WebArena task configs: read ``test.raw.json`` or the WebArena-Lite file, fill in the sites.

Both files are lists of task configs whose URLs carry placeholders (``__SHOPPING__``,
``__SHOPPING_ADMIN__``, ``__REDDIT__``, ``__GITLAB__``, ``__WIKIPEDIA__``, ``__MAP__``,
``__HOMEPAGE__``). WebArena's ``scripts/generate_test_data.py`` replaces them with a plain
``str.replace`` over the whole file; :func:`fill_sites` does the same per config (every string,
nested ones included) with the base URLs of ``settings.webarena``, and refuses a config that
names a site with no URL set, naming the variable to set. Lite configs keep their original id
in ``old_task_id``; several start tabs are joined by ``" |AND| "``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.settings import WebArenaSettings

# placeholder -> the WebArenaSettings field holding its base URL
PLACEHOLDERS = {
    "__SHOPPING_ADMIN__": "shopping_admin",
    "__SHOPPING__": "shopping",
    "__REDDIT__": "reddit",
    "__GITLAB__": "gitlab",
    "__WIKIPEDIA__": "wikipedia",
    "__MAP__": "map",
    "__HOMEPAGE__": "homepage",
}
TAB_SEPARATOR = " |AND| "
EVAL_TYPES = ("string_match", "url_match", "program_html")


class ConfigError(ValueError):
    """A task file or config that cannot be used; the message names the file, task and problem."""


@dataclass(frozen=True)
class TaskConfig:
    """One task, sites filled in. ``raw`` is the whole config as the evaluators read it."""

    task_id: int
    intent: str
    sites: tuple[str, ...]
    start_urls: tuple[str, ...]
    eval_types: tuple[str, ...]
    storage_state: str | None
    raw: dict[str, Any] = field(repr=False, compare=False)
    old_task_id: int | None = None  # WebArena-Lite: the task's id in WebArena

    @property
    def key(self) -> str:
        """The id a suite lists the task under: its own ``task_id``, as text."""
        return str(self.task_id)


def site_urls(settings: WebArenaSettings) -> dict[str, str]:
    """Placeholder -> base URL (no trailing slash) for every site that is set."""
    urls = {}
    for placeholder, name in PLACEHOLDERS.items():
        value = getattr(settings, name)
        if value:
            urls[placeholder] = value.rstrip("/")
    return urls


def _placeholders_in(value: Any) -> set[str]:
    if isinstance(value, str):
        return {p for p in PLACEHOLDERS if p in value}
    if isinstance(value, dict):
        return set().union(*(_placeholders_in(v) for v in value.values())) if value else set()
    if isinstance(value, list):
        return set().union(*(_placeholders_in(v) for v in value)) if value else set()
    return set()


def _replace(value: Any, urls: dict[str, str]) -> Any:
    if isinstance(value, str):
        for placeholder, url in urls.items():
            value = value.replace(placeholder, url)
        return value
    if isinstance(value, dict):
        return {k: _replace(v, urls) for k, v in value.items()}
    if isinstance(value, list):
        return [_replace(v, urls) for v in value]
    return value


def fill_sites(raw: dict[str, Any], settings: WebArenaSettings) -> dict[str, Any]:
    """The config with every placeholder replaced; ConfigError names a site that is not set."""
    urls = site_urls(settings)
    missing = sorted(_placeholders_in(raw) - set(urls))
    if missing:
        names = ", ".join(f"WEBSYNTH_WEBARENA__{PLACEHOLDERS[p].upper()} (for {p})" for p in missing)
        raise ConfigError(f"task {raw.get('task_id')} needs sites that are not configured: set {names}")
    return _replace(raw, urls)


def _task(raw: dict[str, Any], where: str) -> TaskConfig:
    try:
        evaluation = raw["eval"]
        eval_types = tuple(evaluation["eval_types"])
        start = raw["start_url"]
        task = TaskConfig(
            task_id=int(raw["task_id"]),
            intent=str(raw["intent"]),
            sites=tuple(raw.get("sites") or ()),
            start_urls=tuple(u.strip() for u in start.split(TAB_SEPARATOR)) if start else (),
            eval_types=eval_types,
            storage_state=raw.get("storage_state"),
            raw=raw,
            old_task_id=int(raw["old_task_id"]) if raw.get("old_task_id") is not None else None,
        )
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ConfigError(f"{where}: not a WebArena task config ({type(exc).__name__}: {exc})") from None
    unknown = [t for t in eval_types if t not in EVAL_TYPES]
    if unknown:
        raise ConfigError(f"{where}: unknown eval_types {unknown} (known: {', '.join(EVAL_TYPES)})")
    return task


def read_raw(path: str | Path) -> list[dict[str, Any]]:
    """A task file as a list of configs: a list (``test.raw.json``) or one config object."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"no such task file: {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path} is not JSON: {exc}") from None
    configs = data if isinstance(data, list) else [data]
    if not all(isinstance(c, dict) for c in configs):
        raise ConfigError(f"{path}: expected a task config or a list of them")
    return configs


def load_tasks(
    path: str | Path,
    settings: WebArenaSettings,
    *,
    task_ids: list[int] | None = None,
    sites: list[str] | None = None,
) -> list[TaskConfig]:
    """The file's tasks (those with ``task_ids`` / only on ``sites``, if given), sites filled in.

    ``sites`` keeps the tasks all of whose sites are listed (a multi-site task needs them all).
    Placeholders are filled only in the tasks selected, so a run over the shopping tasks needs
    only the shopping URL set. An asked-for id the file lacks is a ConfigError.
    """
    raws = read_raw(path)
    chosen = []
    for i, raw in enumerate(raws):
        where = f"{path} (config {i})"
        task = _task(raw, where)
        if task_ids is not None and task.task_id not in task_ids:
            continue
        if sites is not None and not set(task.sites) <= set(sites):
            continue
        chosen.append(task)
    if task_ids is not None:
        missing = sorted(set(task_ids) - {t.task_id for t in chosen})
        if missing:
            raise ConfigError(f"{path} has no task {', '.join(map(str, missing))}")
    return [_task(fill_sites(t.raw, settings), f"{path} (task {t.task_id})") for t in chosen]
