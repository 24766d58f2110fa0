"""``websynth serve policy|world-model|reward|openai``: start one model service in the foreground.

Each command reads its section of the settings (``WEBSYNTH_POLICY__*`` and so on); ``--host`` and
``--port`` override the section's address for this run. The services run one uvicorn worker:
a model backend holds its model in memory, and a second worker would load a second copy.
"""

from __future__ import annotations

from collections.abc import Callable

import typer
import uvicorn

from common.settings import Settings

# command name -> (settings section, uvicorn factory of the app configured from the environment)
SERVICES = {
    "policy": ("policy", "services.policy.app:app_from_env"),
    "world-model": ("world_model", "services.world_model.app:app_from_env"),
    "reward": ("reward", "services.reward.app:app_from_env"),
}


def _serve(command: str, host: str | None, port: int | None) -> None:
    settings = Settings()
    section_name, factory = SERVICES[command]
    section = getattr(settings, section_name)
    uvicorn.run(
        factory,
        factory=True,
        host=host or section.host,
        port=port if port is not None else section.port,
        log_level=settings.log_level.lower(),
        workers=1,
    )


def _command(command: str) -> Callable[..., None]:
    def run(
        host: str | None = typer.Option(None, help="address to bind (default: the settings' host)"),
        port: int | None = typer.Option(None, help="port to bind (default: the settings' port)"),
    ) -> None:
        _serve(command, host, port)

    run.__doc__ = f"Start the {command} model service (settings: WEBSYNTH_{SERVICES[command][0].upper()}__*)."
    return run


def register(serve_app: typer.Typer, *_: typer.Typer) -> None:
    """Add ``policy``, ``world-model``, ``reward`` and ``openai`` to ``websynth serve``."""
    for command in SERVICES:
        serve_app.command(command)(_command(command))
