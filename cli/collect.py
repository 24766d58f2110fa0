"""``websynth collect``: explore sites at random in headless Chromium and store the transitions.

``websynth collect --example-site --episodes 5 --steps 8`` serves the demo's example site on
loopback and explores it; ``websynth collect http://127.0.0.1:8080/ --allow-host 127.0.0.1``
explores a running site. Transitions go to ``WEBSYNTH_DATABASE_URL`` (migrated to head first) and,
with ``--export``, to a JSONL file in the schema of docs/architecture.md ("Transition JSONL").
The browser may only reach the start URLs' hosts and the ``--allow-host`` ones.
"""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from cli.ops import upgrade_or_exit
from common.db import make_engine, session_factory
from common.settings import Settings

if TYPE_CHECKING:  # the browser extra is imported by the command itself: the core install lacks it
    from browser_env import StaticServer

EXAMPLE_SITE_HTML = Path(__file__).resolve().parents[1] / "example_site" / "html"


def _start_urls(urls: list[str], server: StaticServer | None) -> tuple[str, ...]:
    resolved = []
    for url in urls:
        if "://" in url:
            resolved.append(url)
        elif server is not None:
            resolved.append(server.url(url))
        else:
            raise typer.BadParameter(
                f"{url!r} is not a URL (relative paths need --serve)", param_hint="START_URLS"
            )
    return tuple(resolved)


def _words(path: Path | None) -> tuple[str, ...]:
    if path is None:
        return ()
    if not path.is_file():
        raise typer.BadParameter(f"no such file: {path}", param_hint="--words")
    words = tuple(w for w in (line.strip() for line in path.read_text(encoding="utf-8").splitlines()) if w)
    if not words:
        raise typer.BadParameter(f"{path} holds no words", param_hint="--words")
    return words


def collect_command(
    start_urls: list[str] = typer.Argument(
        None, help="where episodes start; paths such as index.html are resolved against --serve"
    ),
    serve: Path | None = typer.Option(None, help="serve this directory on loopback and explore it"),
    example_site: bool = typer.Option(
        False, "--example-site", help="serve the example site (start: index.html)"
    ),
    episodes: int = typer.Option(10, min=1, help="number of episodes"),
    steps: int = typer.Option(10, min=1, help="actions per episode"),
    seed: int = typer.Option(0, help="random seed (episode i uses random.Random(f'{seed}:{i}'))"),
    allow_host: list[str] = typer.Option([], help="another host (or host:port) the browser may load"),
    words: Path | None = typer.Option(None, help="file of text to type, one entry per line"),
    screenshots: bool = typer.Option(False, help="store a PNG of every page"),
    database_url: str | None = typer.Option(None, help="default: WEBSYNTH_DATABASE_URL"),
    export: Path | None = typer.Option(None, help="write the transitions this run stored as JSONL"),
    chromium: str | None = typer.Option(None, help="Chromium executable (default: /usr/bin/chromium)"),
) -> None:
    """Collect (page, action, next page) transitions by random exploration."""
    console = Console(stderr=True)
    try:
        from playwright.sync_api import Error as PlaywrightError

        from browser_env import BrowserEnv, EnvConfig, StaticServer, hosts_of
        from browser_env.launch import ChromiumNotFoundError, launch_chromium
        from collection import CollectConfig, StepEvent, TransitionStore, collect
    except ImportError as exc:
        console.print(
            f"[red]error:[/red] the browser extra is not installed ({exc.name} is missing): "
            "run `pip install -e '.[browser]'` or `./websynth setup full`"
        )
        raise typer.Exit(2) from None
    if example_site and serve is not None:
        raise typer.BadParameter("use either --example-site or --serve", param_hint="--serve")
    root = EXAMPLE_SITE_HTML if example_site else serve
    if root is not None and not root.is_dir():
        raise typer.BadParameter(f"not a directory: {root}", param_hint="--serve")
    urls = list(start_urls or []) or (["index.html"] if root is not None else [])
    if not urls:
        raise typer.BadParameter(
            "give at least one start URL, or --serve / --example-site", param_hint="START_URLS"
        )
    typed = _words(words)
    db_url = database_url or Settings().database_url

    with ExitStack() as stack:
        server = stack.enter_context(StaticServer(root)) if root is not None else None
        config = CollectConfig(
            start_urls=_start_urls(urls, server),
            episodes=episodes,
            steps_per_episode=steps,
            seed=seed,
            words=typed,
        )
        upgrade_or_exit(db_url)
        engine = make_engine(db_url)
        stack.callback(engine.dispose)
        store = TransitionStore(session_factory(engine))
        try:
            running = stack.enter_context(launch_chromium(chromium))
        except ChromiumNotFoundError as exc:
            console.print(f"[red]error:[/red] {exc}")
            raise typer.Exit(1) from None
        try:
            env = BrowserEnv(
                running.browser,
                EnvConfig(allowed_hosts=(*hosts_of(config.start_urls), *allow_host), screenshots=screenshots),
            )
        except ValueError as exc:
            raise typer.BadParameter(str(exc), param_hint="--allow-host") from None
        stack.callback(env.close)
        progress = stack.enter_context(
            Progress(
                TextColumn("[bold]collect[/bold] episode {task.fields[episode]}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("stored {task.fields[stored]} · seen again {task.fields[dup]}"),
                TextColumn("· failed {task.fields[failed]} · refused {task.fields[refused]}"),
                TimeElapsedColumn(),
                console=console,
            )
        )
        bar = progress.add_task(
            "collect", total=episodes * steps, episode=1, stored=0, dup=0, failed=0, refused=0
        )

        def on_step(event: StepEvent) -> None:
            s = event.stats
            progress.update(
                bar,
                advance=1,
                episode=event.episode + 1,
                stored=s.stored,
                dup=s.duplicates,
                failed=s.failed,
                refused=s.refused,
            )

        try:
            run_id, stats = collect(env, store, config, on_step=on_step)
        except PlaywrightError as exc:  # the run is recorded as failed, with this message
            progress.stop()
            reason = str(exc).strip().splitlines()[0]
            hint = " (is the site up, and reachable from this machine?)" if "net::ERR_" in reason else ""
            console.print(f"[red]error:[/red] collection failed: {reason}{hint}")
            raise typer.Exit(1) from None
        except ValueError as exc:  # a start URL that redirects off the allowlist
            progress.stop()
            console.print(f"[red]error:[/red] collection failed: {exc} (allow the host with --allow-host)")
            raise typer.Exit(1) from None
        progress.stop()
        console.print(
            f"run {run_id}: {stats.steps} steps, {stats.stored} new transitions, "
            f"{stats.duplicates} seen again, {stats.failed} failed actions, {stats.refused} refused requests"
        )
        if stats.refused_hosts:
            hosts = ", ".join(f"{host} ({n})" for host, n in sorted(stats.refused_hosts.items()))
            console.print(f"refused (not in the allowlist; --allow-host admits one): {hosts}")
        if export is not None:
            count = store.export_jsonl(export, run_id)
            console.print(f"wrote {count} transitions to {export}")
        typer.echo(run_id)


def register(app: typer.Typer) -> None:
    """Add ``websynth collect``."""
    app.command("collect")(collect_command)
