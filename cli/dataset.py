"""``websynth dataset textui|world-model|trajectories``: training data in chat JSONL, with a card.

A thin layer over ``training.textui``, ``training.world_model`` and ``training.trajectories``:
it reads the sources (transition files, or the collector's database), shows a progress bar and
ends with a summary; each build writes ``<out>/<kind>.jsonl``, ``README.md`` (the dataset card),
``dataset_info.json`` and, for dropped teacher answers, ``dropped.jsonl``.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from common.settings import BackendName, Settings

if TYPE_CHECKING:
    from training.card import BuildReport
    from training.transitions import Transition

dataset_app = typer.Typer(help="Build training datasets (chat JSONL + a dataset card) from real data.")
console = Console(stderr=True, soft_wrap=True)  # messages stay one line

OUT = typer.Option(
    ..., "--out", "-o", help="folder to write <kind>.jsonl, README.md and dataset_info.json to"
)
MAX_TOKENS = typer.Option(None, min=16, help="drop (or, for trajectories, fit) rows over this many tokens")
TOKENIZER = typer.Option(None, help="tokenizer folder to count tokens with (the base model you will train)")


def fail(message: str, code: int = 2) -> typer.Exit:
    console.print(f"[red]error:[/red] {message}")
    return typer.Exit(code)


def _imports() -> None:
    try:
        import training.trajectories  # noqa: F401  (the train extra: yaml; transformers for tokens)
    except ImportError as exc:
        raise fail(
            f"the train extra is not installed ({exc.name} is missing): run `./websynth setup full`"
        ) from None


def _counter(max_tokens: int | None, tokenizer: Path | None) -> Callable[[list[dict]], int] | None:
    if max_tokens is not None and tokenizer is None:
        raise typer.BadParameter(
            "--max-tokens needs --tokenizer (the base model's folder)", param_hint="--tokenizer"
        )
    if tokenizer is None:
        return None
    from common.prompts.fit import FitError, load_token_counter

    try:
        return load_token_counter(tokenizer)
    except FitError as exc:
        raise fail(str(exc)) from None


def _transitions(
    files: list[Path], from_db: bool, runs: list[str], database_url: str | None
) -> list[Transition]:
    from training.transitions import SourceError, from_records, load_transitions

    if not files and not from_db:
        raise typer.BadParameter("give transition files (.jsonl or .json) or --from-db", param_hint="SOURCES")
    try:
        found = load_transitions(files)
    except SourceError as exc:
        raise fail(str(exc)) from None
    if from_db:
        found += _from_database(database_url or Settings().database_url, runs, from_records)
    if not found:
        raise fail("the sources hold no transitions (collect some with `websynth collect`)", 1)
    return found


def _from_database(url: str, runs: list[str], from_records: Callable) -> list[Transition]:
    from sqlalchemy.exc import DBAPIError

    from collection import TransitionStore
    from common.db import make_engine, session_factory
    from common.db.errors import database_problem

    engine = make_engine(url)
    try:
        store = TransitionStore(session_factory(engine))
        return [t for run in (runs or [None]) for t in from_records(store.records(run))]
    except DBAPIError as exc:
        problem = database_problem(exc, url)
        if problem is None:
            raise
        raise fail(problem) from None
    finally:
        engine.dispose()


class _Bar:
    """A rich progress bar fed by the builders' ``Progress`` events (one task per phase)."""

    def __init__(self) -> None:
        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=console,
        )
        self.tasks: dict[str, Any] = {}

    def __enter__(self) -> _Bar:
        self.progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.progress.stop()

    def __call__(self, event: Any) -> None:
        if event.phase not in self.tasks:
            self.tasks[event.phase] = self.progress.add_task(event.phase, total=event.total)
        self.progress.update(self.tasks[event.phase], completed=event.done, total=event.total)


def summarise(report: BuildReport) -> None:
    rows = ", ".join(f"{kind} {n}" for kind, n in report.counts.items())
    console.print(f"wrote {report.total} rows to {report.directory} ({rows}); {report.duplicates} duplicates")
    for reason, n in report.dropped.most_common():
        console.print(f"  dropped {n}: {reason}")
    console.print(f"card: {report.directory / 'README.md'}")


@dataset_app.command("textui")
def textui_command(
    sources: list[Path] = typer.Argument(
        None, help="transition files: the collector's .jsonl or a WMA-style .json"
    ),
    out: Path = OUT,
    from_db: bool = typer.Option(
        False, "--from-db", help="read the collector's transitions from the database"
    ),
    run: list[str] = typer.Option([], help="with --from-db: only these collection runs"),
    database_url: str | None = typer.Option(None, help="default: WEBSYNTH_DATABASE_URL"),
    kind: list[str] = typer.Option(
        [], help="dense_caption, element_functionality, state_transition (default: all)"
    ),
    window: int = typer.Option(10, min=1, help="element functionality: elements kept on each side"),
    seed: int = typer.Option(0, help="phrasing choice and teacher seeds"),
    phrasings: bool = typer.Option(True, help="vary the instruction's phrasing (instruction enhancement)"),
    teacher_backend: BackendName | None = typer.Option(None, help="default: WEBSYNTH_TEACHER__BACKEND"),
    teacher_model: str | None = typer.Option(None, help="default: WEBSYNTH_TEACHER__MODEL"),
    teacher_base_url: str | None = typer.Option(None, help="openai: the server's /v1 URL"),
    teacher_api_key: str | None = typer.Option(
        None, help="openai: the key (default: WEBSYNTH_TEACHER__API_KEY)"
    ),
    teacher_model_path: str | None = typer.Option(None, help="transformers/vllm: a checkpoint folder"),
    teacher_script: str | None = typer.Option(None, help="scripted: module:function or a JSON file"),
    teacher_max_tokens: int | None = typer.Option(None, min=1, help="longest answer (default: 1024)"),
    images: bool = typer.Option(False, help="show the teacher the screenshots (it must take images)"),
    concurrency: int = typer.Option(4, min=1, help="teacher requests in flight"),
    max_tokens: int | None = MAX_TOKENS,
    tokenizer: Path | None = TOKENIZER,
) -> None:
    """Dense captions, element functionality and state transitions, answered by a teacher model."""
    _imports()
    from common.llm import LLMError, build_backend
    from training.teacher import Teacher, TeacherConfigError
    from training.textui import KINDS, build_textui

    unknown = sorted(set(kind) - set(KINDS))
    if unknown:
        raise typer.BadParameter(f"unknown kinds {unknown}; choose from {list(KINDS)}", param_hint="--kind")
    count = _counter(max_tokens, tokenizer)
    overrides = {
        "backend": teacher_backend,
        "model": teacher_model,
        "base_url": teacher_base_url,
        "api_key": teacher_api_key,
        "model_path": teacher_model_path,
        "script": teacher_script,
        "max_tokens": teacher_max_tokens,
    }
    settings = Settings().teacher.model_copy(update={k: v for k, v in overrides.items() if v is not None})
    transitions = _transitions(sources or [], from_db, run, database_url)
    try:
        backend = build_backend(settings)
        teacher = Teacher(
            backend,
            images=images,
            max_tokens=settings.max_tokens,
            temperature=settings.temperature,
            concurrency=concurrency,
        )
    except (LLMError, TeacherConfigError) as exc:
        raise fail(f"teacher: {exc}") from None

    async def run_build() -> BuildReport:
        try:
            with _Bar() as bar:
                return await build_textui(
                    transitions,
                    teacher,
                    out,
                    kinds=kind or KINDS,
                    window=window,
                    seed=seed,
                    enhance=phrasings,
                    max_tokens=max_tokens,
                    count=count,
                    tokenizer=str(tokenizer) if tokenizer else None,
                    on_progress=bar,
                )
        finally:
            await backend.aclose()

    report = asyncio.run(run_build())
    summarise(report)
    console.print(f"teacher {teacher.name}; rows whose teacher saw a screenshot: {report.with_image}")
    if report.total == 0:
        raise fail("no row survived: see the reasons above and dropped.jsonl", 1)


@dataset_app.command("world-model")
def world_model_command(
    sources: list[Path] = typer.Argument(
        None, help="transition files: the collector's .jsonl or a WMA-style .json"
    ),
    out: Path = OUT,
    from_db: bool = typer.Option(
        False, "--from-db", help="read the collector's transitions from the database"
    ),
    run: list[str] = typer.Option([], help="with --from-db: only these collection runs"),
    database_url: str | None = typer.Option(None, help="default: WEBSYNTH_DATABASE_URL"),
    max_tokens: int | None = MAX_TOKENS,
    tokenizer: Path | None = TOKENIZER,
) -> None:
    """(page, URL, action) -> (next URL, next page) in the world-model service's exact chat."""
    _imports()
    from training.world_model import build_world_model

    count = _counter(max_tokens, tokenizer)
    transitions = _transitions(sources or [], from_db, run, database_url)
    with _Bar() as bar:
        report = build_world_model(
            transitions,
            out,
            max_tokens=max_tokens,
            count=count,
            tokenizer=str(tokenizer) if tokenizer else None,
            on_progress=bar,
        )
    summarise(report)
    if report.total == 0:
        raise fail("no transition made a row: see the reasons above", 1)


@dataset_app.command("trajectories")
def trajectories_command(
    exports: list[Path] = typer.Argument(..., help="files written by `websynth export`"),
    out: Path = OUT,
    kind: list[str] = typer.Option([], help="valuable and/or rollback (default: both)"),
    min_value: float | None = typer.Option(
        None, min=0.0, max=1.0, help="keep steps of trajectories this valuable"
    ),
    max_tokens: int | None = MAX_TOKENS,
    tokenizer: Path | None = TOKENIZER,
) -> None:
    """Stage-2 behaviour cloning: valuable and rollback steps, fitted into --max-tokens by page text."""
    _imports()
    from training.records import RecordError
    from training.trajectories import KINDS, build_trajectories

    unknown = sorted(set(kind) - set(KINDS))
    if unknown:
        raise typer.BadParameter(f"unknown kinds {unknown}; choose from {list(KINDS)}", param_hint="--kind")
    count = _counter(max_tokens, tokenizer)
    try:
        with _Bar() as bar:
            report = build_trajectories(
                exports,
                out,
                kinds=kind or KINDS,
                min_value=min_value,
                max_tokens=max_tokens,
                count=count,
                tokenizer=str(tokenizer) if tokenizer else None,
                on_progress=bar,
            )
    except RecordError as exc:
        raise fail(str(exc)) from None
    summarise(report)
    if report.total == 0:
        raise fail("no record made a row: see the reasons above", 1)


def register(app: typer.Typer) -> None:
    """Add ``websynth dataset ...``."""
    app.add_typer(dataset_app, name="dataset")
