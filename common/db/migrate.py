"""Run the Alembic migrations from code (the ``websynth db upgrade`` command, the demo, tests)."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config

ROOT = Path(__file__).resolve().parents[2]


def alembic_config(url: str | None = None, *, configure_logging: bool = False) -> Config:
    """The project's Alembic config; ``url`` overrides ``WEBSYNTH_DATABASE_URL``.

    Called from code, Alembic leaves the caller's logging alone unless ``configure_logging``.
    """
    cfg = Config(str(ROOT / "alembic.ini"))
    cfg.attributes["configure_logging"] = configure_logging
    cfg.set_main_option("script_location", str(ROOT / "migrations"))
    if url:
        cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def upgrade(url: str | None = None, revision: str = "head", *, configure_logging: bool = False) -> None:
    command.upgrade(alembic_config(url, configure_logging=configure_logging), revision)
