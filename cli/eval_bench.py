"""``websynth eval fidelity`` and ``websynth eval baselines``: world-model fidelity, equal-budget synthesis.

``fidelity`` predicts the next page of held-out real transitions (the shared fixtures' ten, the
example site's task path walked in Chromium, collector JSONL files) with a world model and scores
them against the real pages (``evaluation.fidelity``); ``--compare-floor`` runs the copy-the-page
floor on the same transitions in the same run. ``baselines`` runs greedy, best-of-N and WebMCTS
on the same task at the same number of model calls (``evaluation.baselines``).

Models: ``--model-path DIR`` serves a local checkpoint through the transformers backend for the
roles the command uses (``--smollm2`` for SmolLM2-135M-Instruct); without it each role uses its
settings section (``WEBSYNTH_WORLD_MODEL__LLM__*``, ...); ``--world-model-url`` / ``--reward-url``
call deployed services instead. Exit codes: 2 bad input, 1 a failed run, 3 a service unreachable.
"""

from __future__ import annotations

import asyncio
import json
from contextlib import AsyncExitStack
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from common.settings import Settings

FIXTURE_TRANSITIONS = (
    Path(__file__).resolve().parents[1].parent
    / "shared"
    / "fixtures"
    / "webarena"
    / "transitions_shopping_admin.json"
)


def _fail(console: Console, message: str, code: int) -> typer.Exit:
    console.print(f"[red]error:[/red] {message}")
    return typer.Exit(code)


def _model_failure(console: Console, what: str, exc: Exception) -> typer.Exit:
    """One line for a run that could not use its models: 2 misconfigured, 3 unreachable, 1 otherwise."""
    from common.llm import LLMError
    from services.client import ServiceUnavailableError

    if isinstance(exc, ServiceUnavailableError):
        return _fail(console, f"{what}: a model service is unreachable: {exc}", 3)
    if isinstance(exc, LLMError):
        return _fail(
            console,
            f"{what}: a model backend cannot be built ({exc}); set the role's WEBSYNTH_<ROLE>__LLM__* "
            "settings, or use --model-path / --smollm2 (fidelity: also --world-model copy, --reward none; "
            "baselines: --scripted)",
            2,
        )
    return _fail(console, f"{what} failed: {type(exc).__name__}: {exc}", 1)


def _local_model(
    settings: Settings,
    sections: tuple[str, ...],
    model_path: str,
    caps: dict[str, int | None],
    retries: int | None,
) -> Settings:
    """Settings whose ``sections`` use the transformers backend on ``model_path``."""
    updates: dict[str, Any] = {}
    for name in sections:
        section = getattr(settings, name)
        llm = section.llm.model_copy(
            update={"backend": "transformers", "model": Path(model_path).name, "model_path": model_path}
        )
        if caps.get(name):
            llm = llm.model_copy(update={"max_tokens": caps[name]})
        changes: dict[str, Any] = {"llm": llm}
        if retries is not None:
            changes["retries"] = retries
        updates[name] = section.model_copy(update=changes)
    return settings.model_copy(update=updates)


def _transitions(
    console: Console,
    fixtures: bool,
    example_site: bool,
    files: list[Path],
    objective: str,
    chromium: str | None,
) -> list[Any]:
    from evaluation.fidelity import (
        load_collected_transitions,
        load_fixture_transitions,
        record_example_site_path,
    )

    out: list[Any] = []
    if fixtures:
        if not FIXTURE_TRANSITIONS.is_file():
            raise _fail(
                console,
                f"the fixture transitions are missing at {FIXTURE_TRANSITIONS} (use --no-fixtures)",
                2,
            )
        out += load_fixture_transitions(FIXTURE_TRANSITIONS)
    for file in files:
        if not file.is_file():
            raise _fail(console, f"no such transitions file: {file}", 2)
        try:
            out += load_collected_transitions(file, objective=objective)
        except ValueError as exc:
            raise _fail(console, str(exc), 2) from None
    if example_site:
        try:
            from browser_env import BrowserEnv, EnvConfig, StaticServer
            from browser_env.launch import ChromiumNotFoundError, launch_chromium
        except ImportError as exc:
            raise _fail(
                console, f"--example-site needs the browser extra ({exc.name} is missing)", 2
            ) from None
        from example_site import HTML_DIR

        try:
            with StaticServer(HTML_DIR) as server, launch_chromium(chromium) as running:
                env = BrowserEnv(running.browser, EnvConfig(allowed_hosts=("127.0.0.1",)))
                try:
                    out += record_example_site_path(env, server)
                finally:
                    env.close()
        except ChromiumNotFoundError as exc:
            raise _fail(console, str(exc), 1) from None
    if not out:
        raise _fail(console, "no transitions: keep --fixtures, add --example-site or --transitions FILE", 2)
    return out


def _summary_table(rows: list[dict[str, Any]]) -> Table:
    table = Table(title="world-model fidelity")
    columns = [
        ("world model", "world_model"), ("n", "transitions"), ("failed", "failed"),
        ("page P", "page_precision"), ("page R", "page_recall"), ("page F1", "page_f1"),
        ("change F1", "change_f1"), ("URL exact", "url_exact"),
        ("rank pairwise", "ranking_pairwise"), ("rank state", "ranking_state"),
    ]  # fmt: skip
    for title, _ in columns:
        table.add_column(title, justify="left" if title == "world model" else "right")
    for row in rows:
        table.add_row(*(
            f"{row[key]:.3f}" if isinstance(row[key], float) else "-" if row[key] is None else str(row[key])
            for _, key in columns
        ))  # fmt: skip
    return table


def _advance(console: Console, progress: Progress, bar: Any, name: str, result: Any) -> None:
    progress.advance(bar)
    if not console.is_terminal:  # a log file gets one line per transition instead of a bar
        outcome = f"page F1 {result.page.f1:.3f}" if result.ok else f"failed ({(result.error or '')[:80]})"
        console.print(f"{name}: {result.source} {result.action}: {outcome}")


async def _run_fidelity(
    console: Console,
    transitions: list[Any],
    settings: Settings,
    world_model: str,
    reward: str,
    compare_floor: bool,
    alternatives: int,
    seed: int,
    rank_only: str | None,
) -> list[Any]:
    from evaluation.fidelity import CopyPageWorldModel, evaluate_fidelity
    from evaluation.models import (
        Meter,
        MeteredPredictor,
        MeteredScorer,
        RolePredictor,
        RoleScorer,
        roles_from_settings,
    )

    meter = Meter()
    reports = []
    async with AsyncExitStack() as stack:
        roles = tuple(
            r
            for r, use in (("world_model", world_model == "settings"), ("reward", reward == "settings"))
            if use
        )
        role_set = roles_from_settings(settings, roles, meter) if roles else None
        if role_set is not None:
            stack.push_async_callback(role_set.aclose)
        scorer, reward_name = None, None
        if reward == "settings":
            scorer, reward_name = (
                MeteredScorer(RoleScorer(role_set.reward.score), meter),
                settings.reward.llm.model,
            )
        elif reward != "none":
            from services.client import RewardClient

            client = await stack.enter_async_context(RewardClient(reward, token=settings.reward.auth_token))
            scorer, reward_name = MeteredScorer(RoleScorer(client.score), meter), reward
        runs: list[tuple[str, Any]] = []
        if world_model == "copy" or compare_floor:
            runs.append((CopyPageWorldModel.name, CopyPageWorldModel()))
        if world_model == "settings":
            runs.append(
                (
                    settings.world_model.llm.model,
                    MeteredPredictor(RolePredictor(role_set.world_model.predict), meter),
                )
            )
        elif world_model != "copy":
            from services.client import WorldModelClient

            client = await stack.enter_async_context(
                WorldModelClient(world_model, token=settings.world_model.auth_token)
            )
            runs.append((world_model, MeteredPredictor(RolePredictor(client.predict), meter)))
        with Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=console,
        ) as progress:
            for name, predictor in runs:
                bar = progress.add_task(f"{name}", total=len(transitions))
                meter.reset()  # each run's own calls (the scorer is shared)
                report = await evaluate_fidelity(
                    transitions,
                    predictor,
                    scorer,
                    world_model=name,
                    reward_model=reward_name,
                    alternatives=alternatives,
                    seed=seed,
                    rank=(lambda t: t.source.startswith(rank_only)) if rank_only else None,
                    on_result=lambda r, bar=bar, name=name: _advance(console, progress, bar, name, r),
                )
                report.calls = meter.to_dict()
                reports.append(report)
    return reports


def fidelity_command(
    fixtures: bool = typer.Option(True, help="the shared fixtures' ten real Magento-admin transitions"),
    example_site: bool = typer.Option(False, "--example-site", help="walk the example task in Chromium"),
    transitions: list[Path] = typer.Option([], "--transitions", help="a collector JSONL export (repeatable)"),
    objective: str = typer.Option("", help="objective for --transitions records (they carry none)"),
    world_model: str = typer.Option(
        "settings", help="'settings' (the world_model section), 'copy', or a URL"
    ),
    reward: str = typer.Option(
        "settings", help="ranking scorer: 'settings', 'none', or a reward service URL"
    ),
    compare_floor: bool = typer.Option(True, help="also run the copy-the-page floor"),
    model_path: Path | None = typer.Option(None, help="a local checkpoint for the world model and reward"),
    smollm2: bool = typer.Option(False, "--smollm2", help="SmolLM2-135M-Instruct as --model-path"),
    max_tokens: int | None = typer.Option(None, min=1, help="cap of the world model's reply"),
    reward_max_tokens: int | None = typer.Option(None, min=1, help="cap of the reward model's reply"),
    retries: int | None = typer.Option(None, min=0, help="extra attempts on a malformed reply"),
    alternatives: int = typer.Option(2, min=0, help="other actions per transition for the ranking test"),
    rank_only: str | None = typer.Option(
        None, help="rank only transitions whose source starts with this (e.g. 'example:'); it costs the most"
    ),
    limit: int | None = typer.Option(None, min=1, help="only the first N transitions"),
    seed: int = typer.Option(0),
    out: Path = typer.Option(Path("websynth-out/fidelity.json"), help="results file (JSON)"),
    chromium: str | None = typer.Option(None, help="Chromium executable (default: /usr/bin/chromium)"),
) -> None:
    """World-model fidelity on real transitions: page/change P/R/F1, URL match, ranking."""
    console = Console(stderr=True)
    settings = Settings()
    if smollm2:
        from common.llm.smollm2 import ensure_smollm2_checkpoint

        model_path = ensure_smollm2_checkpoint()
    if model_path is not None:
        if not model_path.is_dir():
            raise _fail(console, f"--model-path {model_path} is not a directory", 2)
        sections = tuple(
            s
            for s, use in (("world_model", world_model == "settings"), ("reward", reward == "settings"))
            if use
        )
        settings = _local_model(
            settings,
            sections,
            str(model_path),
            {"world_model": max_tokens, "reward": reward_max_tokens},
            retries,
        )
    items = _transitions(console, fixtures, example_site, transitions, objective, chromium)[: limit or None]
    try:
        reports = asyncio.run(
            _run_fidelity(
                console, items, settings, world_model, reward, compare_floor, alternatives, seed, rank_only
            )
        )
    except Exception as exc:  # a backend that cannot be built or reached: one line, no traceback
        raise _model_failure(console, "fidelity", exc) from None
    out.parent.mkdir(parents=True, exist_ok=True)
    payload = {"transitions": [t.source for t in items], "reports": [r.to_dict() for r in reports]}
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(json.dumps(payload, indent=1), encoding="utf-8")
    tmp.replace(out)
    Console().print(_summary_table([r.summary() for r in reports]))
    console.print(f"results: {out}")


def register(eval_app: typer.Typer) -> None:
    """Add the fidelity and baseline commands to ``websynth eval``."""
    eval_app.command("fidelity")(fidelity_command)
    eval_app.command("baselines")(baselines_command)


def _scripted_example_settings(settings: Settings) -> Settings:
    """The three roles on the example site's scripts (``example_site.scripted``), as the demo runs."""
    from common.settings import BackendSettings

    updates = {}
    for name in ("policy", "world_model", "reward"):
        llm = BackendSettings(
            backend="scripted", model=f"example-site-{name}", script=f"example_site.scripted:{name}"
        )
        updates[name] = getattr(settings, name).model_copy(update={"llm": llm})
    return settings.model_copy(update=updates)


def _task(console: Console, task_file: Path | None) -> Any:
    from evaluation.baselines import Task

    if task_file is None:
        from example_site import load_site

        site = load_site()
        return Task(site.task.intent, site.page(site.task.start_url).text, site.task.start_url)
    try:
        raw = json.loads(task_file.read_text(encoding="utf-8"))
        return Task(str(raw["intent"]), str(raw["state"]), str(raw.get("start_url") or ""))
    except FileNotFoundError:
        raise _fail(console, f"no such task file: {task_file}", 2) from None
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise _fail(
            console,
            f"{task_file}: a task needs 'intent' and 'state' (the start page) ({type(exc).__name__}: {exc})",
            2,
        ) from None


def baselines_command(
    task_file: Path | None = typer.Option(
        None,
        "--task",
        help="a task config with 'intent', 'state' (start page) and 'start_url'; default: the example task",
    ),
    scripted: bool = typer.Option(
        False, "--scripted", help="the example site's scripted models instead of the configured ones"
    ),
    iterations: int = typer.Option(10, min=1, help="WebMCTS iterations; its model calls are the budget"),
    max_depth: int = typer.Option(8, min=1),
    k: int = typer.Option(3, min=1, help="WebMCTS candidates per expansion"),
    seed: int = typer.Option(0),
    out: Path = typer.Option(Path("websynth-out/baselines.json"), help="results file (JSON)"),
) -> None:
    """Greedy and best-of-N against WebMCTS at the same number of model calls, on one task."""
    from dataclasses import asdict

    from evaluation.baselines import compare
    from evaluation.models import roles_from_settings
    from services.search.mcts import MCTSConfig

    console = Console(stderr=True)
    settings = Settings()
    if scripted:
        settings = _scripted_example_settings(settings)
    task = _task(console, task_file)
    config = MCTSConfig.from_settings(
        settings.search, iterations=iterations, max_depth=max_depth, k=k, seed=seed
    )

    async def run() -> list[Any]:
        roles = roles_from_settings(settings)  # built once: each method counts its calls on its own meter
        try:
            return await compare(task, roles.models, config)
        finally:
            await roles.aclose()

    with console.status(f"WebMCTS ({iterations} iterations), then greedy and best-of-N on its budget"):
        try:
            results = asyncio.run(run())
        except Exception as exc:
            raise _model_failure(console, "baselines", exc) from None
    table = Table(title=f"equal budget: {results[0].calls} model calls")
    for column in ("method", "calls", "tokens", "rollouts", "best value", "goal reached", "steps to best"):
        table.add_column(column, justify="left" if column == "method" else "right")
    for r in results:
        table.add_row(
            r.method, str(r.calls), str(r.tokens), str(r.rollouts), f"{r.best_value:.2f}",
            "yes" if r.goal_reached else "no", str(len(r.best_actions)),
        )  # fmt: skip
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps({"objective": task.objective, "results": [asdict(r) for r in results]}, indent=1)
    )
    Console().print(table)
    console.print(f"results: {out}")
