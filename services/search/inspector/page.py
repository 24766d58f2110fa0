"""The inspector's HTML: the served page shells and the standalone file with everything inlined.

Both are the same template and the same script (``static/inspector.js``); the served page links
its assets and reads the API, the standalone one carries d3, the script, the stylesheet and the
job's data (``InspectorView`` plus every ``NodeDetail``) in the file, so it opens from disk with no
server and no network.
"""

from __future__ import annotations

import html
import json
import re
from functools import cache
from pathlib import Path
from typing import Any, Protocol

from services.search.inspector.schemas import InspectorView, NodeDetail

HERE = Path(__file__).resolve().parent
STATIC = HERE / "static"
# what GET /ui/static/{name} serves; nothing else under the package is reachable
ASSETS = {
    "d3.v7.min.js": "text/javascript",
    "api.js": "text/javascript",
    "inspector.js": "text/javascript",
    "jobs.js": "text/javascript",
    "inspector.css": "text/css",
    "d3.LICENSE.txt": "text/plain",
}
D3_NOTICE = "d3 v7 (https://d3js.org), ISC licence, Copyright 2010-2026 Mike Bostock"
_SLOT = re.compile(r"\{\{(\w+)\}\}")


@cache
def _text(path: Path) -> str:
    return path.read_text(encoding="utf-8")


def asset(name: str) -> str:
    return _text(STATIC / name)


def _fill(template: str, values: dict[str, str]) -> str:
    """One pass over the template: inserted text is never scanned for slots again."""
    return _SLOT.sub(lambda m: values[m.group(1)], template)


def _inline_script(source: str) -> str:
    if "</script" in source.lower():
        raise ValueError("an inlined script must not contain '</script'")
    return f"<script>\n{source}\n</script>"


def script_json(data: Any) -> str:
    """JSON safe inside a <script type=application/json>: no '<', '>' or '&' can end or open a tag."""
    text = json.dumps(data, ensure_ascii=False, separators=(",", ":"))
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def _served_head(static: str) -> str:
    return f'<link rel="stylesheet" href="{static}inspector.css">'


def _served_scripts(static: str, *names: str) -> str:
    return "\n".join(f'<script src="{static}{name}"></script>' for name in ("d3.v7.min.js", "api.js", *names))


def job_page(job_id: str) -> str:
    """The page shell at ``/ui/jobs/{job_id}``; its data comes from the API with the user's token."""
    return _fill(
        _text(HERE / "templates" / "inspector.html"),
        {
            "HEAD": _served_head("../static/"),
            "MODE": "served",
            "JOB_ID": html.escape(job_id, quote=True),
            "API_ROOT": "../../",
            "NAV": '<a class="brand" href="../">WebSynthesis</a>',
            "SCRIPTS": _served_scripts("../static/", "inspector.js"),
        },
    )


def jobs_page() -> str:
    """The job list at ``/ui/``."""
    return _fill(
        _text(HERE / "templates" / "jobs.html"),
        {
            "HEAD": _served_head("static/"),
            "API_ROOT": "../",
            "SCRIPTS": _served_scripts("static/", "jobs.js"),
        },
    )


def standalone_page(view: InspectorView, details: dict[int, NodeDetail]) -> str:
    """One HTML file that shows the job as of ``view`` with no server (``websynth show --html``)."""
    data = {
        "view": view.model_dump(mode="json"),
        "details": {str(k): v.model_dump(mode="json") for k, v in details.items()},
    }
    scripts = "\n".join(
        [
            f"<!-- {D3_NOTICE}; licence text: d3.LICENSE.txt in services/search/inspector/static -->",
            _inline_script(asset("d3.v7.min.js")),
            f'<script type="application/json" id="ws-data">{script_json(data)}</script>',
            _inline_script(asset("api.js")),
            _inline_script(asset("inspector.js")),
        ]
    )
    return _fill(
        _text(HERE / "templates" / "inspector.html"),
        {
            "HEAD": f"<style>\n{asset('inspector.css')}\n</style>",
            "MODE": "standalone",
            "JOB_ID": html.escape(view.job.id, quote=True),
            "API_ROOT": "",
            "NAV": '<span class="brand">WebSynthesis</span>',
            "SCRIPTS": scripts,
        },
    )


class Reads(Protocol):
    def view(self, job_id: str) -> InspectorView: ...
    def details(self, job_id: str) -> dict[int, NodeDetail]: ...


def standalone_html(queries: Reads, job_id: str) -> str:
    """The standalone page of one job (the API route, the demo and ``show --html`` build it so)."""
    return standalone_page(queries.view(job_id), queries.details(job_id))
