"""Operations: ``websynth serve search`` (REST API), ``websynth worker`` (Celery), ``websynth db upgrade``.

All three read the same settings (``WEBSYNTH_*``), so an API, its workers and the migration agree
on the database, the broker and the queue without further flags.
"""

from __future__ import annotations

import os

import typer

from common.settings import Settings

db_app = typer.Typer(help="The database schema (Alembic migrations).", no_args_is_help=True)


def serve_search(
    host: str | None = typer.Option(None, help="address to bind (default: WEBSYNTH_SEARCH__HOST)"),
    port: int | None = typer.Option(None, help="port to bind (default: WEBSYNTH_SEARCH__PORT)"),
    workers: int = typer.Option(1, min=1, help="uvicorn worker processes (the API keeps no state)"),
    insecure: bool = typer.Option(
        False, "--insecure", help="serve a non-loopback address without WEBSYNTH_SEARCH__AUTH_TOKEN"
    ),
) -> None:
    """Start the search REST API (jobs, trees, trajectories, SFT export; docs at /docs)."""
    import uvicorn

    from cli.serve import ensure_port_free, refuse_open_without_token

    settings = Settings()
    host, port = host or settings.search.host, port if port is not None else settings.search.port
    token = settings.search.auth_token
    refuse_open_without_token("search API", host, token, "WEBSYNTH_SEARCH__AUTH_TOKEN", insecure)
    ensure_port_free("search API", host, port, "WEBSYNTH_SEARCH__PORT")
    uvicorn.run(
        "services.search.api:app_from_env",
        factory=True,
        host=host,
        port=port,
        workers=workers,
        log_level=settings.log_level.lower(),
    )


def worker(
    concurrency: int = typer.Option(1, min=1, help="jobs run at once by this worker"),
    pool: str = typer.Option("prefork", help="prefork (one process per job), solo or threads"),
    queue: str | None = typer.Option(None, help="queue to consume (default: WEBSYNTH_SEARCH__QUEUE)"),
    name: str | None = typer.Option(
        None, help="node name; %h is the host name (default: search-<pid>@%h, unique on this host)"
    ),
) -> None:
    """Start a Celery worker that runs search jobs (scale out by starting more)."""
    from services.search.celery_app import app

    settings = Settings()

    # Two workers with one node name on one host cannot both hold its exclusive control queue
    # (the second dies with RESOURCE_LOCKED), so the default name carries the process id.
    name = name or f"search-{os.getpid()}@%h"

    app.worker_main(
        [
            "worker",
            "--queues", queue or settings.search.queue,
            "--concurrency", str(concurrency),
            "--pool", pool,
            "--hostname", name,
            "--loglevel", settings.log_level,
            "--prefetch-multiplier", "1",
        ]
    )  # fmt: skip


@db_app.command("upgrade")
def db_upgrade(
    revision: str = typer.Argument("head", help="target revision"),
    url: str | None = typer.Option(None, help="database URL (default: WEBSYNTH_DATABASE_URL)"),
) -> None:
    """Migrate the database to ``revision`` (alembic upgrade head)."""
    target = url or Settings().database_url
    upgrade_or_exit(target, revision, configure_logging=True)
    typer.echo(f"database at revision {revision}: {target.rsplit('@', 1)[-1]}")


def upgrade_or_exit(url: str, revision: str = "head", *, configure_logging: bool = False) -> None:
    """Migrate ``url``; a database that cannot be reached is one line and exit code 2, no traceback."""
    from sqlalchemy.exc import DBAPIError

    from common.db.errors import database_problem
    from common.db.migrate import upgrade

    try:
        upgrade(url, revision, configure_logging=configure_logging)
    except DBAPIError as exc:
        problem = database_problem(exc, url)
        if problem is None:
            raise
        typer.echo(f"error: {problem}", err=True)
        raise typer.Exit(2) from None


def register(app: typer.Typer, serve_app: typer.Typer, *_: typer.Typer) -> None:
    """``serve search`` under ``websynth serve``; ``worker`` and ``db`` at the top level."""
    serve_app.command("search")(serve_search)
    app.command("worker")(worker)
    app.add_typer(db_app, name="db")
