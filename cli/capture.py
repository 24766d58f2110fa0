"""``websynth capture`` and ``websynth save-login``: start pages from the real sites, for search jobs.

A search job needs its start page (WebArena's text) and URL. ``capture URL`` opens the URL in
headless Chromium, logged in with a stored browser state if given, and writes the page in the
form ``websynth submit --start-page`` takes (or, with ``--objective``, a task config ``websynth
submit FILE`` takes). ``capture --task-file test.raw.json --out tasks_with_pages.json`` fills the
``state`` of every config of a WebArena task file whose site answers. ``save-login`` makes the
stored states, as WebArena's auto-login does. Exit codes: 1 some page could not be taken, 2 bad
input, 3 the site is unreachable.
"""

from __future__ import annotations

import json
import os
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

EXIT_FAILED, EXIT_INPUT, EXIT_UNREACHABLE = 1, 2, 3
LOOPBACK = ("127.0.0.1", "localhost")

err = Console(stderr=True, soft_wrap=True)  # commands in messages stay copyable, never cut


def _fail(message: str, code: int) -> typer.Exit:
    err.print(f"[bold red]error:[/] {message}", highlight=False)
    return typer.Exit(code)


def _write(path: Path, text: str) -> None:
    """Whole or not at all: a temporary file renamed into place."""
    if path.is_dir():
        raise _fail(f"--out {path} is a directory; name a file", EXIT_INPUT)
    if not path.parent.exists():
        raise _fail(f"--out {path}: folder {path.parent} does not exist", EXIT_INPUT)
    partial = path.with_name(path.name + ".part")
    partial.write_text(text, encoding="utf-8")
    os.replace(partial, path)


def _sites(given: list[str]) -> dict[str, str]:
    """WebArena's site variables (SHOPPING=..., from the environment), overridden by --site name=URL."""
    from browser_env.capture import PLACEHOLDERS

    sites = {v: os.environ[v] for v in PLACEHOLDERS.values() if os.environ.get(v)}
    for entry in given:
        name, sep, url = entry.partition("=")
        variable = name.strip().upper()
        if not sep or not url.strip() or variable not in PLACEHOLDERS.values():
            known = ", ".join(v.lower() for v in PLACEHOLDERS.values())
            raise _fail(f"--site {entry!r}: write NAME=URL with NAME one of {known}", EXIT_INPUT)
        sites[variable] = url.strip()
    return sites


@contextmanager
def _browser(chromium: str | None) -> Iterator[Any]:
    try:
        from browser_env.launch import ChromiumNotFoundError, launch_chromium
    except ImportError as exc:
        raise _fail(
            f"the browser extra is not installed ({exc.name} is missing): run `./websynth setup full`",
            EXIT_INPUT,
        ) from None
    try:
        running = launch_chromium(chromium)
    except ChromiumNotFoundError as exc:
        raise _fail(str(exc), EXIT_INPUT) from None
    with running:
        yield running.browser


def _unreachable_advice(origins: list[str]) -> str:
    return (
        f"{', '.join(origins)} did not answer. "
        "To capture their start pages: start the sites (WebArena's are Docker containers: see its "
        "environment_docker/README.md), check that this machine reaches them (`curl URL`), and that "
        "SHOPPING, SHOPPING_ADMIN, REDDIT, GITLAB, WIKIPEDIA, MAP (or --site name=URL) point at them."
    )


def capture(
    url: str | None = typer.Argument(None, help="the start URL (several tabs: joined by ' |AND| ')"),
    task_file: Path | None = typer.Option(
        None, "--task-file", help="a WebArena task-config file: capture each config's start page"
    ),
    out: Path | None = typer.Option(
        None, "--out", "-o", help="file to write (URL: the page; --task-file: the configs, required)"
    ),
    objective: str | None = typer.Option(
        None, help="with URL: write a task config (intent, start_url, state) for `websynth submit FILE`"
    ),
    storage_state: Path | None = typer.Option(
        None, help="with URL: a stored login (Playwright storage_state JSON) to open it with"
    ),
    auth_dir: Path = typer.Option(
        Path(".auth"), help="with --task-file: the folder of the configs' stored logins (WebArena's ./.auth)"
    ),
    site: list[str] = typer.Option(
        [], help="a WebArena site's URL as name=URL (default: $SHOPPING, $GITLAB, ...); repeatable"
    ),
    allow_host: list[str] = typer.Option([], help="another host (or host:port) the page may load from"),
    refresh: bool = typer.Option(False, help="with --task-file: capture configs that have a page again"),
    chromium: str | None = typer.Option(None, help="Chromium executable (default: /usr/bin/chromium)"),
) -> None:
    """Open a start URL in headless Chromium and take its page (WebArena text) for a search job."""
    if (url is None) == (task_file is None):
        raise _fail("give a start URL or --task-file FILE (one of them)", EXIT_INPUT)
    if task_file is not None:
        _capture_task_file(task_file, out, auth_dir, _sites(site), allow_host, refresh, chromium)
    else:
        assert url is not None
        _capture_url(url, out, objective, storage_state, allow_host, chromium)


def _capture_url(
    url: str,
    out: Path | None,
    objective: str | None,
    storage_state: Path | None,
    allow_host: list[str],
    chromium: str | None,
) -> None:
    from browser_env import BrowserEnv, EnvConfig, hosts_of
    from browser_env.capture import TAB_SEPARATOR, CaptureError, capture_start_page

    if storage_state is not None and not storage_state.is_file():
        raise _fail(
            f"--storage-state {storage_state} does not exist (make one with `websynth save-login`)", 2
        )
    if objective is not None and out is None:
        raise _fail("--objective writes a task config: give --out FILE.json", EXIT_INPUT)
    hosts = (*hosts_of(u.strip() for u in url.split(TAB_SEPARATOR)), *allow_host, *LOOPBACK)
    with _browser(chromium) as browser:
        env = BrowserEnv(browser, EnvConfig(allowed_hosts=hosts))
        try:
            page = capture_start_page(env, url, storage_state=storage_state)
        except CaptureError as exc:
            if exc.unreachable:
                raise _fail(
                    f"{exc}. The site does not answer: start it, or check the URL and port", 3
                ) from None
            raise _fail(str(exc), EXIT_FAILED) from None
        finally:
            env.close()
    if page.redirected:
        err.print(
            f"[yellow]warning:[/] {page.requested_url} redirected to {page.url}"
            + (
                " (a login page? give --storage-state)"
                if storage_state is None
                else " (has the login expired?)"
            ),
            highlight=False,
        )
    if out is None:
        typer.echo(page.text)
        err.print(f"URL: {page.url}", highlight=False, markup=False)
        return
    if objective is not None:
        _write(out, json.dumps([{"intent": objective, "start_url": page.url, "state": page.text}], indent=2))
        err.print(
            f"wrote a task config for {page.url} to {out}; submit it: websynth submit {out}", highlight=False
        )
        return
    _write(out, page.text)
    err.print(
        f"wrote the start page of {page.url} to {out}; submit it: "
        f"websynth submit --objective '...' --start-page {out} --start-url {page.url}",
        highlight=False,
        markup=False,
    )


def _capture_task_file(
    task_file: Path,
    out: Path | None,
    auth_dir: Path,
    sites: dict[str, str],
    allow_host: list[str],
    refresh: bool,
    chromium: str | None,
) -> None:
    from browser_env import BrowserEnv, EnvConfig, hosts_of
    from browser_env.capture import capture_task_configs
    from services.search.tasks_io import TaskFileError, parse_task_file

    if out is None:
        raise _fail("--task-file needs --out FILE: where the configs with their start pages go", EXIT_INPUT)
    if not task_file.is_file():
        raise _fail(f"task file {task_file} does not exist", EXIT_INPUT)
    try:
        configs = parse_task_file(task_file.read_bytes())
    except (TaskFileError, ValueError) as exc:
        raise _fail(f"{task_file}: {exc}", EXIT_INPUT) from None
    bad = [i for i, c in enumerate(configs) if not isinstance(c, dict)]
    if bad:
        raise _fail(f"{task_file}: config {bad[0]} is not a JSON object", EXIT_INPUT)
    hosts = (*hosts_of(sites.values()), *allow_host, *LOOPBACK)
    with (
        _browser(chromium) as browser,
        Progress(
            TextColumn("[bold]capture[/bold] start pages"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=err,
        ) as progress,
    ):
        bar = progress.add_task("capture", total=None)
        env = BrowserEnv(browser, EnvConfig(allowed_hosts=hosts))
        filled, outcomes = capture_task_configs(
            configs,
            env,
            sites=sites,
            auth_dir=auth_dir,
            refresh=refresh,
            on_page=lambda done, total: progress.update(bar, completed=done, total=total),
        )
    _write(out, json.dumps(filled, indent=2, ensure_ascii=False))
    _report(outcomes, out)


def fill_start_pages(body: bytes, auth_dir: Path, chromium: str | None) -> bytes:
    """The task file ``websynth submit FILE`` sends: each config without a ``state`` gets its start
    page captured first where its site answers (issue 12), the others go as they are (the API
    skips them with the reason). Without the browser extra or Chromium, or with every config
    already holding its page, ``body`` is returned unchanged (nothing is launched)."""
    from services.search.tasks_io import TaskFileError, parse_task_file

    try:
        configs = parse_task_file(body)
    except (TaskFileError, ValueError):
        return body  # the API names the problem
    missing = [c for c in configs if isinstance(c, dict) and not c.get("state") and c.get("start_url")]
    if not missing:
        return body
    try:
        from browser_env import BrowserEnv, EnvConfig, hosts_of
        from browser_env.capture import capture_task_configs
        from browser_env.launch import ChromiumNotFoundError, launch_chromium
    except ImportError as exc:
        err.print(
            f"[yellow]warning:[/] {len(missing)} config(s) have no start page and the browser extra "
            f"is not installed ({exc.name}) to capture them: `./websynth setup full`, or "
            "`websynth capture --task-file`",
            highlight=False,
        )
        return body
    sites = _sites([])
    hosts = (*hosts_of(sites.values()), *LOOPBACK)
    try:
        running = launch_chromium(chromium)
    except ChromiumNotFoundError as exc:
        err.print(f"[yellow]warning:[/] cannot capture the missing start pages: {exc}", highlight=False)
        return body
    with running:
        env = BrowserEnv(running.browser, EnvConfig(allowed_hosts=hosts))
        dicts = [c for c in configs if isinstance(c, dict)]
        filled, outcomes = capture_task_configs(dicts, env, sites=sites, auth_dir=auth_dir)
    captured = sum(o.status == "captured" for o in outcomes)
    err.print(f"captured {captured} of {len(missing)} missing start page(s) before submitting",
              highlight=False)  # fmt: skip
    down = list(dict.fromkeys(o.unreachable_site for o in outcomes if o.unreachable_site))
    if down:
        err.print(_unreachable_advice(down), highlight=False, markup=False)
    taken = iter(filled)  # in the file's order, so the API's reasons name the same indexes
    out = [next(taken) if isinstance(c, dict) else c for c in configs]
    return json.dumps(out, ensure_ascii=False).encode()


def _report(outcomes: list[Any], out: Path) -> None:
    captured = [o for o in outcomes if o.status == "captured"]
    kept = [o for o in outcomes if o.status == "kept"]
    failed = [o for o in outcomes if o.status == "failed"]
    pages = len({o.start_url for o in captured})
    err.print(
        f"{len(captured)} of {len(outcomes)} configs captured ({pages} distinct start page(s))"
        + (f", {len(kept)} kept their page (--refresh takes them again)" if kept else "")
        + f"; wrote {out}",
        highlight=False,
    )
    for o in outcomes:
        if o.redirected_to:
            err.print(
                f"[yellow]warning:[/] config {o.index}: {o.start_url} redirected to {o.redirected_to} "
                "(a login page? has its stored login expired?)",
                highlight=False,
            )
    if not failed:
        return
    by_reason: dict[str, list[str]] = defaultdict(list)
    for o in failed:
        by_reason[o.reason or "?"].append(str(o.task_id if o.task_id is not None else f"#{o.index}"))
    for reason, ids in by_reason.items():
        shown = ", ".join(ids[:10]) + (f" and {len(ids) - 10} more" if len(ids) > 10 else "")
        err.print(f"[yellow]no start page[/] for {len(ids)} config(s) ({shown}): {reason}", highlight=False)
    unreachable = list(dict.fromkeys(o.unreachable_site for o in failed if o.unreachable_site))
    if unreachable:
        err.print(_unreachable_advice(unreachable), highlight=False, markup=False)
    err.print(
        f"Then rerun `websynth capture --task-file {out} --out {out}` (with the same --site and "
        f"--auth-dir options): it fills only the configs still without a page. "
        f"Meanwhile `websynth submit {out}` submits the captured ones and skips the rest "
        "with the reason.",
        highlight=False,
        markup=False,
    )
    all_down = not captured and not kept and all(o.unreachable_site for o in failed)
    raise typer.Exit(EXIT_UNREACHABLE if all_down else EXIT_FAILED)


def save_login(
    out: Path = typer.Argument(..., help="the state file to write, e.g. .auth/shopping_state.json"),
    script: str | None = typer.Option(
        None, help="a login script: module:function or file.py:function, called with the Playwright page"
    ),
    url: str | None = typer.Option(None, help="open this URL before the script runs"),
    cookies: Path | None = typer.Option(
        None, help="a cookie file exported from a browser (cookies.txt, JSON list, or a Playwright state)"
    ),
    webarena: str | None = typer.Option(
        None, help="log into WebArena's site(s) with its accounts: shopping, reddit, gitlab.reddit, ..."
    ),
    site: list[str] = typer.Option(
        [], help="with --webarena: a site's URL as name=URL (default: $SHOPPING...)"
    ),
    check_url: str | None = typer.Option(None, help="then open this URL with the state: is it logged in?"),
    expect: str | None = typer.Option(None, help="with --check-url: text the logged-in page shows"),
    chromium: str | None = typer.Option(None, help="Chromium executable (default: /usr/bin/chromium)"),
) -> None:
    """Make a stored login (Playwright storage_state) for `capture`, from a script or a cookie file."""
    from browser_env.login import (
        LoginError,
        check_login,
        load_login_script,
        state_from_cookie_file,
        webarena_login,
    )
    from browser_env.login import save_login as save

    if sum(x is not None for x in (script, cookies, webarena)) != 1:
        raise _fail("give one of --script, --cookies, --webarena", EXIT_INPUT)
    try:
        state = state_from_cookie_file(cookies) if cookies is not None else None
        login = (
            load_login_script(script)
            if script is not None
            else webarena_login(webarena, _sites(site))
            if webarena is not None
            else None
        )
    except LoginError as exc:
        raise _fail(str(exc), EXIT_INPUT) from None
    with _browser(chromium) as browser:
        try:
            save(browser, out, script=login, state=state, start_url=url)
        except LoginError as exc:
            raise _fail(str(exc), EXIT_FAILED) from None
        problem = check_login(browser, out, check_url, expect) if check_url else None
    err.print(f"wrote the stored login {out}", highlight=False)
    if problem:
        raise _fail(f"the login does not hold: {problem}", EXIT_FAILED)
    if check_url:
        err.print(f"checked: {check_url} is logged in with it", highlight=False)


def register(app: typer.Typer, *_: typer.Typer) -> None:
    """Add ``websynth capture`` and ``websynth save-login``."""
    app.command("capture")(capture)
    app.command("save-login")(save_login)
