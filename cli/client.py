"""``websynth submit | status | show | cancel | retry | export``: talk to a running search API.

Every mistake a user can make here ends in one readable message and a non-zero exit code, never a
traceback: the API is down (which URL, how to start it), the token is wrong, the task file is
missing or malformed (which file, which config, what is wrong), the job does not exist.
Exit codes: 1 the API refused or the job failed, 2 bad input on our side, 3 the API is unreachable.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NoReturn

import httpx
import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from common.settings import Settings
from services.search.inspector.best import best_line, best_valuable
from services.search.schemas import SearchOptions
from services.search.tasks_io import ConfigRejection, TaskFileError, config_jobs, parse_task_file

FINISHED = {"succeeded", "failed", "cancelled"}
FULL_ID_LENGTH = 36  # a job id is a UUID
EXIT_REFUSED, EXIT_INPUT, EXIT_UNREACHABLE = 1, 2, 3

out = Console()
err = Console(stderr=True)


class CliError(Exception):
    """A message for the user and the exit code that goes with it."""

    def __init__(self, message: str, code: int = EXIT_REFUSED) -> None:
        super().__init__(message)
        self.code = code


def fail(error: CliError) -> NoReturn:
    err.print(f"[bold red]error:[/] {error}", highlight=False)
    raise typer.Exit(error.code)


@contextmanager
def user_errors() -> Iterator[None]:
    """Turn a ``CliError`` raised inside into its message and exit code."""
    try:
        yield
    except CliError as exc:
        fail(exc)


def default_api_url() -> str:
    """Where the search API listens according to the settings (a wildcard bind means this host)."""
    search = Settings().search
    host = "127.0.0.1" if search.host in ("0.0.0.0", "::", "") else search.host
    return f"http://{host}:{search.port}"


def how_to_start(url: str) -> str:
    return (
        f"Start it with `websynth serve search` (and a worker: `websynth worker`), or the whole stack "
        f"with `docker compose up -d`; if it runs somewhere else than {url}, pass --api URL "
        "(or set WEBSYNTH_API_URL)."
    )


class SearchApi:
    """A small synchronous client of the search REST API that speaks in ``CliError``s."""

    def __init__(self, url: str, token: str | None, timeout: float = 30.0) -> None:
        self.url = url.rstrip("/")
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout)

    def close(self) -> None:
        self.http.close()

    def _check(self, response: httpx.Response, what: str) -> httpx.Response:
        if response.is_success:
            return response
        try:
            detail = response.json().get("detail", response.text)
        except (ValueError, AttributeError):
            detail = response.text
        if isinstance(detail, list):  # FastAPI's validation errors
            detail = "; ".join(f"{'.'.join(map(str, d.get('loc', [])))}: {d.get('msg')}" for d in detail)
        status = response.status_code
        if status == 401:
            raise CliError(
                f"the search API at {self.url} refused the token ({detail}): pass --token "
                "or set WEBSYNTH_SEARCH__AUTH_TOKEN to the API's token"
            )
        if status == 404:
            hint = ""
            if str(detail).startswith("no job with id"):
                hint = " (nor does any job's id start with it; `websynth submit` printed the ids)"
            raise CliError(f"{what}: {detail}{hint}")
        raise CliError(f"{what}: the search API answered {status}: {detail}")

    def request(self, method: str, path: str, what: str, **kwargs: Any) -> httpx.Response:
        try:
            response = self.http.request(method, path, **kwargs)
        except httpx.TransportError as exc:
            raise CliError(
                f"cannot reach the search API at {self.url} ({type(exc).__name__}: {exc}). "
                + how_to_start(self.url),
                EXIT_UNREACHABLE,
            ) from exc
        return self._check(response, what)

    def json(self, method: str, path: str, what: str, **kwargs: Any) -> Any:
        return self.request(method, path, what, **kwargs).json()

    @contextmanager
    def stream(
        self, path: str, what: str, params: dict[str, Any], timeout: float | None = None
    ) -> Iterator[httpx.Response]:
        extra = {"timeout": timeout} if timeout is not None else {}
        try:
            with self.http.stream("GET", path, params=params, **extra) as response:
                if not response.is_success:
                    response.read()
                yield self._check(response, what)
        except httpx.TransportError as exc:
            raise CliError(
                f"cannot reach the search API at {self.url} ({type(exc).__name__}: {exc}). "
                + how_to_start(self.url),
                EXIT_UNREACHABLE,
            ) from exc


@contextmanager
def api_session(url: str | None, token: str | None) -> Iterator[SearchApi]:
    api = SearchApi(url or default_api_url(), token if token is not None else Settings().search.auth_token)
    try:
        with user_errors():
            yield api
    finally:
        api.close()


def resolve_job_id(api: SearchApi, given: str) -> str:
    """The whole id of the job ``given`` names: the id itself, or a unique start of one.

    The progress bars print the first 8 characters of each id; those are looked up in the job
    list (every page of it). More than one match is an error naming them; none leaves ``given``
    as it is, so the API's 404 says there is no such job.
    """
    if len(given) >= FULL_ID_LENGTH:
        return given
    matches: list[str] = []
    offset: int | None = 0
    while offset is not None:
        page = api.json("GET", "/v1/jobs", "list jobs", params={"limit": 500, "offset": offset})
        matches += [j["id"] for j in page["items"] if j["id"].startswith(given)]
        offset = page.get("next_offset")
    if given in matches or not matches:
        return given
    if len(matches) == 1:
        return matches[0]
    shown = ", ".join(matches[:5]) + (f" and {len(matches) - 5} more" if len(matches) > 5 else "")
    raise CliError(f"{given} is the start of {len(matches)} job ids ({shown}): give more of it", EXIT_INPUT)


# --- task files ----------------------------------------------------------------------------------


def read_task_file(path: Path) -> bytes:
    """The file's bytes after checking, as the API will, that it holds at least one usable config."""
    if not path.exists():
        raise CliError(f"task file {path} does not exist", EXIT_INPUT)
    if not path.is_file():
        raise CliError(f"task file {path} is not a file", EXIT_INPUT)
    body = path.read_bytes()
    try:
        configs = parse_task_file(body)
    except (TaskFileError, UnicodeDecodeError) as exc:
        raise CliError(f"task file {path}: {exc}", EXIT_INPUT) from exc
    jobs, rejected = config_jobs(configs, SearchOptions())
    if not jobs:  # a file with some usable configs goes on: the API lists the others it skips
        message = f"task file {path} has no usable task config: {_grouped_reasons(rejected)}"
        if any(r.reason.startswith("no start page") for r in rejected):
            message += ". " + NO_START_PAGE_HINT
        raise CliError(message, EXIT_INPUT)
    return body


NO_START_PAGE_HINT = (
    "WebArena's own configs name only the start_url: record each start page's accessibility-tree "
    "text into 'state' (as the records of initial_states.jsonl have it), or submit one task with "
    "--objective, --start-page FILE and --start-url URL."
)


def _grouped_reasons(rejected: list[ConfigRejection]) -> str:
    """One entry per distinct reason with the configs it applies to, so 165 alike read as one line."""
    if not rejected:
        return "it holds no configs"
    groups: dict[str, list[int]] = {}
    for r in rejected:
        groups.setdefault(r.reason, []).append(r.index)
    parts = []
    for reason, indices in groups.items():
        if len(indices) == 1:
            which = f"config {indices[0]}"
        elif len(indices) == len(rejected) > 2:
            which = f"all {len(indices)} configs"
        else:
            shown = ", ".join(map(str, indices[:5]))
            which = f"configs {shown}" + (f" and {len(indices) - 5} more" if len(indices) > 5 else "")
        parts.append(f"{which}: {reason}")
    return "; ".join(parts)


def read_page(path: Path) -> str:
    if not path.is_file():
        raise CliError(f"start page file {path} does not exist", EXIT_INPUT)
    text = path.read_text(encoding="utf-8")
    if not text.strip():
        raise CliError(f"start page file {path} is empty", EXIT_INPUT)
    return text


# --- following a job -----------------------------------------------------------------------------


def _progress_text(job: dict[str, Any]) -> str:
    p, cost = job["progress"], job["cost"]
    text = (
        f"{job['status']:<9} nodes {p['nodes']:>4}  best {p['best_value']:.2f}  "
        f"cache hits {p['cache_hits']}  tokens {cost['total_tokens']:,}"
    )
    if job["status"] == "running" and (phase := phase_text(p)):
        text += f"  | {escape(phase)}"
    return text


def phase_text(progress: dict[str, Any]) -> str:
    """What the job is doing now and for how long, with its last model call (the REST job's phase)."""
    from services.search.phases import describe_phase

    phase = progress.get("phase")
    return describe_phase(phase, phase.get("for_s")) if phase else ""


BARS_UP_TO = 10  # more jobs than this share one bar
POLLS_PER_TICK = 20  # a big bulk submission is polled in turns, not all at once


def follow(api: SearchApi, job_ids: list[str], interval: float = 1.0) -> list[dict[str, Any]]:
    """Poll the jobs until each has finished, with a progress bar per job (one bar for many jobs).

    Returns each job's last state, in the order given.
    """
    last: dict[str, dict[str, Any]] = {}
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
    )
    per_job = len(job_ids) <= BARS_UP_TO
    with Progress(*columns, console=out, transient=False) as bars:
        if per_job:
            tasks = {jid: bars.add_task(f"job {jid[:8]}", total=None, info="queued") for jid in job_ids}
        else:
            overall = bars.add_task(f"{len(job_ids)} jobs", total=len(job_ids), info="queued")
        turn = 0
        while True:
            waiting = [j for j in job_ids if last.get(j, {}).get("status") not in FINISHED]
            if not waiting:
                return [last[j] for j in job_ids]
            batch = (
                waiting if per_job else [waiting[(turn + k) % len(waiting)] for k in range(POLLS_PER_TICK)]
            )
            turn += POLLS_PER_TICK
            for jid in dict.fromkeys(batch):
                job = last[jid] = api.json("GET", f"/v1/jobs/{jid}", f"job {jid}")
                if per_job:
                    total, done = job["settings"].get("iterations"), job["progress"]["iterations"]
                    if job["status"] in FINISHED:  # a search may end early (goal, exhausted tree)
                        total = done = max(done, 1)
                    bars.update(tasks[jid], total=total, completed=done, info=_progress_text(job))
            if not per_job:
                states = [last[j]["status"] if j in last else "queued" for j in job_ids]
                counts = {name: states.count(name) for name in ("succeeded", "failed", "running", "queued")}
                info = "  ".join(f"{n} {name}" for name, n in counts.items() if n)
                bars.update(overall, completed=sum(s in FINISHED for s in states), info=info)
            if any(last.get(j, {}).get("status") not in FINISHED for j in job_ids):
                time.sleep(interval)


def _report_finished(jobs: list[dict[str, Any]]) -> None:
    for job in jobs:
        line = f"job {job['id']}: {job['status']}"
        if job.get("stop_reason"):
            line += f" ({job['stop_reason']})"
        if job.get("error"):
            line += f": {job['error']}"
        elif job["status"] == "succeeded" and job["nodes"] <= 1:
            line += " but the search did not get past the start page; `websynth show JOB` says why"
        (err if job["status"] == "failed" else out).print(line, highlight=False)
    if any(j["status"] == "failed" for j in jobs):
        raise CliError("a job failed; `websynth show JOB` has its details")


# --- best trajectory -----------------------------------------------------------------------------


def choose_best(
    valuable: list[dict[str, Any]], nodes: Callable[[], list[dict[str, Any]]]
) -> tuple[str, list[str], float | None]:
    """``(what it is, actions, value)`` by the rule of ``services.search.inspector.best`` (the page
    highlights the same one); ``nodes`` is only fetched when no valuable trajectory exists."""
    best = best_valuable(valuable)
    if best is not None:
        return "best valuable trajectory", [s["action"] for s in best["steps"]], best["value"]
    path = best_line(nodes())
    value = path[-1]["value"] if len(path) > 1 else None
    return "best line of the tree, no valuable trajectory", [n["action"] for n in path[1:]], value


def best_trajectory(api: SearchApi, job_id: str) -> tuple[str, list[str], float | None]:
    listing = api.json("GET", f"/v1/jobs/{job_id}/trajectories", f"job {job_id}", params={"kind": "valuable"})
    return choose_best(
        listing.get("items", []), lambda: api.json("GET", f"/v1/jobs/{job_id}/tree", f"job {job_id}")["nodes"]
    )


def stuck_reason(tree: dict[str, Any]) -> str | None:
    """Why the root was not expanded (a policy that failed, or every child failed), if it was not.

    A job whose models are misconfigured still ends "succeeded" with an exhausted one-node tree;
    the reason is in the root, so ``show`` prints it instead of leaving the user to guess.
    """
    root = next((n for n in tree.get("nodes", []) if n.get("parent_id") is None), None)
    return root.get("unexpandable_reason") if root else None


def print_actions(title: str, actions: list[str], value: float | None) -> None:
    suffix = f" (value {value:.2f})" if value is not None else ""
    out.print(f"[bold]{title}[/]{suffix}:", highlight=False)
    if not actions:
        out.print("  (none: the search did not get past the start page)")
    for i, action in enumerate(actions, start=1):
        out.print(f"  {i}. {action}", highlight=False, markup=False)


# --- commands ------------------------------------------------------------------------------------

ApiOption = typer.Option(
    None, "--api", envvar="WEBSYNTH_API_URL", help="search API URL (default: from settings)"
)
TokenOption = typer.Option(
    None, "--token", envvar="WEBSYNTH_SEARCH__AUTH_TOKEN", help="bearer token of the API"
)


def submit(
    task_file: Path | None = typer.Argument(
        None, help="a WebArena task-config file (JSON list, object or JSON Lines)"
    ),
    objective: str | None = typer.Option(None, help="submit one job with this objective instead of a file"),
    start_page: Path | None = typer.Option(
        None, help="with --objective: the start page (accessibility-tree text)"
    ),
    start_url: str = typer.Option("", help="with --objective: the start page's URL"),
    example: bool = typer.Option(False, "--example", help="submit the example site's task (the demo's)"),
    iterations: int | None = typer.Option(None, min=1, help="iteration budget of each job"),
    max_depth: int | None = typer.Option(None, min=1, help="depth limit of each job"),
    seed: int | None = typer.Option(None, help="seed of each job"),
    parallel: int | None = typer.Option(
        None,
        min=1,
        max=32,
        help="leaves each job expands together per batch (W; default: the API's WEBSYNTH_SEARCH__PARALLEL)",
    ),
    follow_: bool = typer.Option(False, "--follow", "-f", help="show progress until the jobs finish"),
    interval: float = typer.Option(1.0, min=0.05, help="seconds between progress polls"),
    capture: bool = typer.Option(
        True, help="task file: capture the start page of each config without one, where its site answers"
    ),
    auth_dir: Path = typer.Option(
        Path(".auth"), help="task file: the configs' stored logins (WebArena's ./.auth)"
    ),
    api_url: str | None = ApiOption,
    token: str | None = TokenOption,
) -> None:
    """Submit search jobs: a task-config file, one --objective with its --start-page, or --example."""
    budgets = {"iterations": iterations, "max_depth": max_depth, "seed": seed, "parallel": parallel}
    options = {k: v for k, v in budgets.items() if v is not None}
    with user_errors():
        if sum([task_file is not None, objective is not None, example]) != 1:
            raise CliError(
                "give exactly one of: a task file, --objective (with --start-page), --example", EXIT_INPUT
            )
        payload: dict[str, Any] | None = None
        body = b""
        if objective is not None:
            if start_page is None:
                raise CliError(
                    "--objective needs --start-page FILE: the page the search starts from", EXIT_INPUT
                )
            payload = {"objective": objective, "start_url": start_url, "observation": read_page(start_page)}
        elif example:
            from example_site import load_site

            body = json.dumps([load_site().task_config()]).encode()
        else:
            assert task_file is not None
            body = read_task_file(task_file)
            if capture:
                from cli.capture import fill_start_pages

                body = fill_start_pages(body, auth_dir, None)
    with api_session(api_url, token) as api:
        if payload is not None:
            job_ids = [api.json("POST", "/v1/jobs", "submit", json=payload | options)["id"]]
        else:
            result = api.json(
                "POST",
                "/v1/jobs/bulk",
                "submit",
                params=options,
                content=body,
                headers={"Content-Type": "application/json"},
            )
            for r in result.get("rejected", []):
                name = f"config {r['index']}" + (f" (task_id {r['task_id']})" if r.get("task_id") else "")
                err.print(f"[yellow]warning:[/] {name} is skipped: {r['reason']}", highlight=False)
            job_ids = [j["id"] for j in result["accepted"]]
        for jid in job_ids:
            out.print(f"submitted job {jid}", highlight=False)
        if follow_:
            _report_finished(follow(api, job_ids, interval))


def status(
    job_id: str = typer.Argument(..., help="the job's id, or its start (the 8 characters progress prints)"),
    api_url: str | None = ApiOption,
    token: str | None = TokenOption,
) -> None:
    """One line: the job's status and progress."""
    with api_session(api_url, token) as api:
        job_id = resolve_job_id(api, job_id)
        job = api.json("GET", f"/v1/jobs/{job_id}", f"job {job_id}")
        p = job["progress"]
        total = job["settings"].get("iterations")
        out.print(
            f"{job['id']}  {job['status']}  iterations {p['iterations']}/{total}  nodes {p['nodes']}  "
            f"best value {p['best_value']:.2f}  cache hits {p['cache_hits']}  "
            f"tokens {job['cost']['total_tokens']:,}"
            + (f"  stop: {job['stop_reason']}" if job["stop_reason"] else ""),
            highlight=False,
        )
        if phase := phase_text(p):
            label = "now" if job["status"] == "running" else "last phase"
            out.print(f"{label}: {phase}", highlight=False, markup=False)


def lost_spend(cost: dict) -> str:
    """The spend outside the committed batches, when there is any: a killed worker's batch, and
    the batch in flight (``services.search.spend``)."""
    lost, pending = cost.get("lost_tokens", 0), cost.get("pending_tokens", 0)
    if not lost and not pending:
        return ""
    parts = [f"{lost:,} lost in {cost.get('lost_calls', 0)} uncommitted calls"] if lost else []
    parts += [f"{pending:,} in flight"] if pending else []
    return f"; spent {cost.get('spent_tokens', 0):,} ({', '.join(parts)})"


def show(
    job_id: str = typer.Argument(..., help="the job's id, or its start (the 8 characters progress prints)"),
    html: Path | None = typer.Option(
        None, "--html", help="also write the job's tree inspector page to this file (opens with no server)"
    ),
    api_url: str | None = ApiOption,
    token: str | None = TokenOption,
) -> None:
    """The job in full: status, progress, cost by model role, and its best trajectory as actions."""
    with user_errors():
        if html is not None:
            check_output_file(html, "--html")
    with api_session(api_url, token) as api:
        job_id = resolve_job_id(api, job_id)
        job = api.json("GET", f"/v1/jobs/{job_id}", f"job {job_id}")
        p, cost = job["progress"], job["cost"]
        out.print(f"[bold]job {job['id']}[/]  {job['status']}", highlight=False)
        out.print(f"objective: {job['objective']}", highlight=False, markup=False)
        if job["start_url"]:
            out.print(f"start url: {job['start_url']}", highlight=False, markup=False)
        if job["stop_reason"]:
            out.print(f"stopped:   {job['stop_reason']}", highlight=False)
        if job["error"]:
            out.print(f"[red]error:[/] {job['error']}", highlight=False)
        out.print(
            f"progress:  {p['iterations']} iterations, {p['nodes']} nodes, best value {p['best_value']:.2f}, "
            f"cache hits {p['cache_hits']} / misses {p['cache_misses']} ({p['cache_saved']} calls saved), "
            f"{p['trajectories']} trajectories, {p['search_time_s']:.1f} s searching",
            highlight=False,
        )
        if phase := phase_text(p):
            label = "now:      " if job["status"] == "running" else "ended in: "
            out.print(f"{label}{phase}", highlight=False, markup=False)
        for note in job.get("notes") or []:
            out.print(f"note:      {note}", highlight=False, markup=False)
        table = Table(
            "role",
            "calls",
            "failures",
            "prompt tokens",
            "completion tokens",
            "latency s",
            title=f"cost: {cost['total_tokens']:,} tokens in {cost['model_calls']} model calls"
            + lost_spend(cost),
        )
        for role, c in sorted(cost["by_role"].items()):
            table.add_row(
                role,
                str(c["calls"]),
                str(c["failures"]),
                f"{c['prompt_tokens']:,}",
                f"{c['completion_tokens']:,}",
                f"{c['latency_s']:.2f}",
            )
        out.print(table)
        title, actions, value = best_trajectory(api, job_id)
        print_actions(title, actions, value)
        if not actions and (why := stuck_reason(api.json("GET", f"/v1/jobs/{job_id}/tree", f"job {job_id}"))):
            out.print(f"  why: {why}", highlight=False, markup=False)
        if html is not None:
            page = api.request("GET", f"/v1/jobs/{job_id}/inspector.html", f"job {job_id}", timeout=600.0)
            write_whole(html, page.text)
            out.print(f"tree inspector page: {html} (open it in a browser)", highlight=False, markup=False)


def check_output_file(path: Path, option: str) -> None:
    if path.is_dir():
        raise CliError(f"{option} {path} is a directory; name a file", EXIT_INPUT)
    if not path.parent.exists():
        raise CliError(f"{option} {path}: folder {path.parent} does not exist", EXIT_INPUT)


def write_whole(path: Path, text: str) -> None:
    """Write ``path`` all at once: a reader never sees half a file, a failure leaves none."""
    partial = path.with_name(path.name + ".part")
    try:
        partial.write_text(text, encoding="utf-8")
        partial.replace(path)
    finally:
        partial.unlink(missing_ok=True)


def cancel(
    job_id: str = typer.Argument(..., help="the job's id, or its start (the 8 characters progress prints)"),
    api_url: str | None = ApiOption,
    token: str | None = TokenOption,
) -> None:
    """Ask a job to stop (a running job stops after its current iteration)."""
    with api_session(api_url, token) as api:
        job_id = resolve_job_id(api, job_id)
        job = api.json("POST", f"/v1/jobs/{job_id}/cancel", f"job {job_id}")
        out.print(
            f"job {job['id']}: {job['status']}" + (" (cancel requested)" if job["cancel_requested"] else ""),
            highlight=False,
        )


def retry(
    job_id: str = typer.Argument(..., help="the job's id, or its start (the 8 characters progress prints)"),
    api_url: str | None = ApiOption,
    token: str | None = TokenOption,
) -> None:
    """Re-queue a failed or stranded job; it resumes from the tree it has (POST /v1/jobs/{id}/retry)."""
    with api_session(api_url, token) as api:
        job_id = resolve_job_id(api, job_id)
        job = api.json("POST", f"/v1/jobs/{job_id}/retry", f"job {job_id}")
        last = (job.get("history") or [{}])[-1].get("reason", "")
        out.print(f"job {job['id']}: {job['status']} ({last})", highlight=False)


def export(
    job_id: str | None = typer.Argument(None, help="one job's samples (default: every job's)"),
    output: Path = typer.Option(..., "--output", "-o", help="the JSONL file to write"),
    kind: str | None = typer.Option(None, help="valuable or rollback (default: both)"),
    min_value: float | None = typer.Option(
        None, min=0.0, max=1.0, help="only trajectories at least this valuable (values are in [0, 1])"
    ),
    max_tokens: int | None = typer.Option(
        None,
        min=16,
        help="fit every record into this many tokens (page text is cut, never the system prompt or "
        "the answer; a record that cannot fit is dropped and counted); needs --tokenizer",
    ),
    tokenizer: Path | None = typer.Option(
        None, help="tokenizer folder to count tokens with (the base model you will train)"
    ),
    unfinished: bool = typer.Option(
        False, "--unfinished", help="also export trajectories that do not end in stop (left out by default)"
    ),
    api_url: str | None = ApiOption,
    token: str | None = TokenOption,
) -> None:
    """Write SFT samples (chat JSONL: system, user, assistant) of one job or all jobs to a file,
    with a dataset card (README.md, dataset_info.json for LLaMA-Factory) beside it."""
    with user_errors():
        if kind not in (None, "valuable", "rollback"):
            raise CliError(f"--kind must be valuable or rollback, not {kind!r}", EXIT_INPUT)
        check_output_file(output, "--output")
        count = export_counter(max_tokens, tokenizer)
        from training.card import card_conflict, export_card

        if conflict := card_conflict(output.parent):
            raise CliError(conflict, EXIT_INPUT)
    from services.search.trajectories import ExportStats, fit_records, jsonl_line

    chosen = {"kind": kind, "min_value": min_value, "unfinished": unfinished or None}
    params = {k: v for k, v in chosen.items() if v is not None}
    path = f"/v1/jobs/{job_id}/export.jsonl" if job_id else "/v1/export.jsonl"
    what = f"job {job_id}" if job_id else "export"
    partial = output.with_name(output.name + ".part")
    stats = ExportStats()
    try:
        with api_session(api_url, token) as api:
            with api.stream(path, what, params, timeout=600.0) as response:
                stats.unfinished = int(response.headers.get("X-Websynth-Unfinished", 0))
                with partial.open("w", encoding="utf-8") as f:
                    try:
                        records = _export_records(response.iter_lines(), output)
                        for record in fit_records(records, stats, max_tokens=max_tokens, count=count):
                            f.write(jsonl_line(record))
                    except httpx.RemoteProtocolError as exc:  # the server dropped the stream midway
                        raise CliError(
                            f"the search API at {api.url} stopped the export after {stats.total} "
                            f"samples ({exc}); {output} not written: its log says why (often its database)",
                            EXIT_REFUSED,
                        ) from exc
            settings = {j: api.json("GET", f"/v1/jobs/{j}", f"job {j}")["settings"] for j in stats.jobs}
            partial.replace(output)
    finally:
        partial.unlink(missing_ok=True)
    card = export_card(
        output,
        stats,
        job_settings=settings,
        tokenizer=str(tokenizer) if tokenizer else None,
        max_tokens=max_tokens,
    )
    print_export_summary(output, stats, card, max_tokens, params)


def export_counter(max_tokens: int | None, tokenizer: Path | None) -> Callable[[list[dict]], int] | None:
    """The token counter of ``--tokenizer`` (``CliError`` when it cannot be loaded)."""
    if max_tokens is not None and tokenizer is None:
        raise CliError("--max-tokens needs --tokenizer (the base model's tokenizer folder)", EXIT_INPUT)
    if tokenizer is None:
        return None
    if not tokenizer.is_dir():
        raise CliError(f"--tokenizer {tokenizer} is not a folder", EXIT_INPUT)
    from common.prompts.fit import FitError, load_token_counter

    try:
        return load_token_counter(tokenizer)
    except ImportError as exc:
        raise CliError(
            f"--tokenizer needs transformers ({exc.name} is missing): run `./websynth setup full`", EXIT_INPUT
        ) from None
    except FitError as exc:
        raise CliError(str(exc), EXIT_INPUT) from None


def print_export_summary(
    output: Path, stats: Any, card: Path, max_tokens: int | None, params: dict[str, Any]
) -> None:
    kinds = ", ".join(f"{n} {k}" for k, n in sorted(stats.counts.items()))
    wrote = f"wrote {stats.total} SFT samples to {output}" + (f" ({kinds})" if kinds else "")
    out.print(wrote, highlight=False)
    if max_tokens is not None:
        dropped = sum(stats.dropped.values())
        out.print(
            f"fitted to {max_tokens} tokens: {stats.fitted} cut, {dropped} dropped (cannot fit)",
            highlight=False,
        )
    elif stats.longest_tokens is not None:
        out.print(
            f"longest record: {stats.longest_tokens} tokens; set the trainer's max_length at least this "
            "high, or export with --max-tokens N to fit every record",
            highlight=False,
        )
    elif stats.total:
        out.print(
            f"longest record: {stats.longest_chars} characters; pass --tokenizer to count its tokens "
            "(a trainer's max_length shorter than a record cuts its answer off)",
            highlight=False,
        )
    if stats.unfinished:
        out.print(
            f"left out {stats.unfinished} unfinished trajectories (no stop at the end; "
            "--unfinished keeps them)",
            highlight=False,
        )
    out.print(f"dataset card: {card} (and {card.with_name('dataset_info.json')})", highlight=False)
    if stats.total == 0:
        filters = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in params.items())
        reason = f"no trajectory passes {filters}" if filters else "the jobs have no trajectories (yet)"
        err.print(f"[yellow]warning:[/] no samples: {reason}", highlight=False)


def _export_records(lines: Iterator[str], output: Path) -> Iterator[dict]:
    """The records of an export stream; the server's ``export_cut`` marker is an error, so a file
    the database cut short is never written as if whole."""
    for line in lines:
        if not line.strip():
            continue
        if line.startswith('{"error"') and (cut := export_cut(line)):
            raise CliError(f"{cut}; {output} not written, run the export again", EXIT_REFUSED)
        yield json.loads(line)


def export_cut(line: str) -> str | None:
    """The server's reason when ``line`` is the marker of an export the database cut short."""
    try:
        record = json.loads(line)
    except ValueError:
        return None
    if isinstance(record, dict) and record.get("kind") == "export_cut" and "messages" not in record:
        return str(record.get("error", "the export was cut short"))
    return None


def register(app: typer.Typer, *_: typer.Typer) -> None:
    """Add ``submit``, ``status``, ``show``, ``cancel``, ``retry`` and ``export`` to ``websynth``."""
    for command in (submit, status, show, cancel, retry, export):
        app.command(command.__name__)(command)
