"""The run folder's record of finished stages: ``<run>/stages/<stage>.json``, written last.

A stage's file holds what it made (ids of rows, paths of files, counts, costs); the pipeline skips
a stage whose file exists and hands its contents to later stages, so a killed run resumes at the
first unfinished stage. The file is written atomically, after every artifact of the stage.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


class RunState:
    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self.stages_dir = run_dir / "stages"
        self.stages_dir.mkdir(parents=True, exist_ok=True)

    def path(self, stage: str) -> Path:
        return self.stages_dir / f"{stage}.json"

    def done(self, stage: str) -> dict[str, Any] | None:
        path = self.path(stage)
        if not path.is_file():
            return None
        return json.loads(path.read_text(encoding="utf-8"))

    def finish(self, stage: str, result: dict[str, Any]) -> dict[str, Any]:
        path = self.path(stage)
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(result, indent=1, default=str) + "\n", encoding="utf-8")
        os.replace(tmp, path)
        return result

    def scratch(self, stage: str) -> dict[str, Any]:
        """What a stage noted before it finished (e.g. the id of an evaluation run to resume)."""
        path = self.stages_dir / f"{stage}.partial.json"
        return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}

    def note(self, stage: str, values: dict[str, Any]) -> None:
        path = self.stages_dir / f"{stage}.partial.json"
        merged = {**self.scratch(stage), **values}
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(merged, indent=1, default=str) + "\n", encoding="utf-8")
        os.replace(tmp, path)
