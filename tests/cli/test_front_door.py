"""``./websynth``, the bash front door: ``--help`` prints help (its own usage and the CLI's), not shell."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def front_door(*args: str, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["bash", str(ROOT / "websynth"), *args],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, **env},
        check=False,
    )


@pytest.mark.parametrize("flag", ["--help", "-h", "help"])
def test_help_prints_the_usage_and_the_commands_not_the_script(flag: str) -> None:
    done = front_door(flag)
    assert done.returncode == 0, done.stderr
    assert "./websynth demo [options]" in done.stdout and "./websynth setup [full|core]" in done.stdout
    assert "set -euo pipefail" not in done.stdout and "#" not in done.stdout.splitlines()[0]
    assert "Usage: websynth" in done.stdout and "capture" in done.stdout  # the CLI's own help


def test_help_before_setup_says_how_to_list_the_commands_and_installs_nothing(tmp_path: Path) -> None:
    venv = tmp_path / "no-venv-yet"
    done = front_door("--help", WEBSYNTH_VENV=str(venv))
    assert done.returncode == 0
    assert "./websynth demo [options]" in done.stdout
    assert "./websynth setup, then ./websynth --help" in done.stdout
    assert not venv.exists()
