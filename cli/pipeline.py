"""``websynth pipeline CONFIG``: the closed loop in miniature (``pipeline.run.run_pipeline``).

Rerun the same command after a kill: finished stages are skipped and the rest resume. The report
is rewritten at the end of every run, also when a stage failed (the rest shows as pending).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

console = Console(stderr=True, soft_wrap=True)


def pipeline_command(
    config: Path = typer.Argument(..., help="the pipeline config (YAML; see experiments/)"),
    report: Path | None = typer.Option(None, help="also write the report here (e.g. docs/miniature-loop.md)"),
) -> None:
    """Collect, train the world model and the reward, synthesize, train the policy, evaluate, report."""
    try:
        from pipeline.config import PipelineConfigError, load_pipeline_config
        from pipeline.run import run_pipeline
    except ImportError as exc:
        console.print(f"[red]error:[/red] a package is missing ({exc.name}): run `./websynth setup full`")
        raise typer.Exit(2) from None
    try:
        loaded = load_pipeline_config(config, report_path=str(report) if report else None)
    except PipelineConfigError as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    progress = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        console=console,
    )
    bars: dict[str, Any] = {}

    def on_progress(event: Any) -> None:
        info = " · ".join(f"{k} {v:.4f}" for k, v in (event.metrics or {}).items() if isinstance(v, float))
        if event.phase not in bars:
            bars[event.phase] = progress.add_task(event.phase, total=event.total, info=info)
        progress.update(bars[event.phase], completed=event.done, total=event.total, info=info)

    with progress:
        try:
            result = run_pipeline(
                loaded, say=lambda msg: progress.console.print(msg), on_progress=on_progress
            )
        except Exception as exc:
            progress.stop()
            console.print(f"[red]error:[/red] the pipeline stopped: {type(exc).__name__}: {exc}")
            so_far = loaded.run_dir / "report.md"
            console.print(f"rerun `websynth pipeline {config}` to resume; the report so far: {so_far}")
            raise typer.Exit(1) from None
    console.print(f"report: {result.report}")
    typer.echo(str(result.report))


def register(app: typer.Typer) -> None:
    """Add ``websynth pipeline``."""
    app.command("pipeline")(pipeline_command)
