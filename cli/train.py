"""``websynth train CONFIG``: the LoRA curriculum of a YAML config (``training.trainer.train``).

Shows one progress bar per stage (step, loss, held-out loss) and ends with a summary per stage.
Rerun the same command after a kill to resume. On several GPUs: ``accelerate launch -m cli.main
train CONFIG`` (the bar is drawn by the main process only).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

console = Console(stderr=True, soft_wrap=True)  # messages stay one line


class _StageBars:
    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("loss {task.fields[loss]} · held-out {task.fields[eval_loss]}"),
            TimeElapsedColumn(),
            console=console,
        )
        self.tasks: dict[str, Any] = {}

    def __enter__(self) -> _StageBars:
        if self.enabled:
            self.progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            self.progress.stop()

    def __call__(self, event: Any) -> None:
        if not self.enabled:
            return
        fields = {k: f"{event.metrics[k]:.4f}" if k in event.metrics else "-" for k in ("loss", "eval_loss")}
        if event.phase not in self.tasks:
            self.tasks[event.phase] = self.progress.add_task(event.phase, total=event.total, **fields)
        self.progress.update(self.tasks[event.phase], completed=event.done, total=event.total, **fields)


def train_command(
    config: Path = typer.Argument(..., help="the training config (YAML; see training/configs/)"),
    output_dir: Path | None = typer.Option(None, help="override the config's output_dir"),
) -> None:
    """Train LoRA adapters stage by stage; resumes from the last checkpoint when rerun."""
    try:
        from training.adapter import AdapterError
        from training.config import TrainConfigError, load_config
        from training.trainer import train
    except ImportError as exc:
        console.print(
            f"[red]error:[/red] the train extra is not installed ({exc.name} is missing): "
            "run `./websynth setup full`"
        )
        raise typer.Exit(2) from None
    try:
        loaded = load_config(config, output_dir=str(output_dir.resolve()) if output_dir else None)
        with _StageBars(os.environ.get("RANK", "0") == "0") as bars:
            result = train(loaded, on_progress=bars)
    except TrainConfigError as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    except AdapterError as exc:
        console.print(f"[red]error:[/red] the saved adapter would not load: {exc}")
        raise typer.Exit(1) from None
    for stage in result.stages:
        how = "done before, skipped" if stage.skipped else f"{stage.steps} steps"
        resumed = f", resumed from {Path(stage.resumed_from).name}" if stage.resumed_from else ""
        console.print(
            f"stage {stage.index} {stage.name}: {stage.train_records} train / {stage.eval_records} held-out, "
            f"{how}{resumed}; held-out loss {stage.eval_loss_before:.4f} -> {stage.eval_loss_after:.4f}; "
            f"adapter {stage.adapter_dir}"
        )
    typer.echo(result.adapter_dir)


def register(app: typer.Typer) -> None:
    """Add ``websynth train``."""
    app.command("train")(train_command)
