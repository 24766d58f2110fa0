"""WebArena configs as tasks of the evaluation harness (``evaluation.task``'s EvalTask / EvalSuite).

A task opens its start URL(s) in a fresh browser context with ``browser_env.capture`` (one tab
per ``" |AND| "`` part, the first current, as WebArena's ``envs.py`` does; an HTTP error page is a
start failure), logged in with the site's storage state when the config names one
(``./.auth/<site>_state.json`` is looked up in ``settings.webarena.auth_dir``). The environment
never ends an episode by itself; the verdict is the evaluators' score on the final page, a
success only at 1.0 (WebArena counts a task solved when the product of its evaluators is 1).

Suites ``webarena`` (``settings.webarena.test_file``) and ``webarena-lite`` (``lite_file``) list
every task of their file whose sites are all configured as one problem (seed 0: WebArena tasks
take no seed) in the split ``test``. Their browser may load only the configured sites' hosts.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from common.settings import Settings, WebArenaSettings
from evaluation.task import Episode, Problem, TaskStart, Verdict
from evaluation.webarena.config import ConfigError, TaskConfig, load_tasks, site_urls
from evaluation.webarena.evaluators import evaluate
from evaluation.webarena.helpers import SiteAccess
from evaluation.webarena.judge import Judge

if TYPE_CHECKING:
    from browser_env import BrowserEnv, EnvConfig, StepResult

DEFAULT_MAX_STEPS = 30  # run.py's --max_steps


class WebArenaTask:
    """One config; ``judge`` (shared by a suite) is built on first use, only fuzzy tasks need it."""

    def __init__(self, config: TaskConfig, settings: WebArenaSettings, suite: str, judge: JudgeSlot) -> None:
        self.config = config
        self.settings = settings
        self.suite = suite
        self.task_id = config.key
        self._judge = judge

    def storage_state(self) -> Path | None:
        """The logged-in session file this task starts with, or None when it names none."""
        name = self.config.storage_state
        if not name:
            return None
        if not self.settings.auth_dir:
            raise ConfigError(
                f"task {self.task_id} starts logged in ({name}): set WEBSYNTH_WEBARENA__AUTH_DIR to the "
                "folder of WebArena's .auth/*_state.json files (made by its browser_env/auto_login.py)"
            )
        path = Path(self.settings.auth_dir) / Path(name).name
        if not path.is_file():
            raise ConfigError(f"task {self.task_id}: no storage state {path} (run WebArena's auto_login.py)")
        return path

    def start(self, env: BrowserEnv, seed: int) -> TaskStart:
        """The start page(s) as ``websynth capture`` takes them (one tab per ``|AND|`` URL)."""
        from browser_env.capture import TAB_SEPARATOR, capture_start_page

        del seed  # WebArena tasks have no seed: each starts from the deployment's state
        if not self.config.start_urls:
            raise ConfigError(f"task {self.task_id} has no start_url")
        capture_start_page(
            env, TAB_SEPARATOR.join(self.config.start_urls), storage_state=self.storage_state()
        )
        snapshot = env.last_snapshot
        assert snapshot is not None  # capture_start_page observed the page
        return TaskStart(objective=self.config.intent, snapshot=snapshot)

    def ended(self, env: BrowserEnv, step: StepResult) -> bool:
        return False  # only the agent's stop, the step budget or early stopping end a WebArena episode

    def evaluate(self, env: BrowserEnv, episode: Episode) -> Verdict:
        result = evaluate(
            self.config.raw,
            episode.answer or "",  # run.py scores an episode that never stopped as stop [""]
            env.page,
            rules=self.settings.rules,
            judge=self._judge.get() if _needs_judge(self.config) else None,
            access=SiteAccess(
                shopping=self.settings.shopping,
                admin_user=self.settings.shopping_admin_user,
                admin_password=self.settings.shopping_admin_password,
            ),
            settle_s=self.settings.settle_s,
        )
        failing = [p.evaluator for p in result.parts if p.score < 1]
        return Verdict(
            score=result.score,
            success=result.success,
            reason="all evaluators passed" if not failing else f"failed: {', '.join(failing)}",
            details={"rules": self.settings.rules, **result.details()},
        )


def _needs_judge(config: TaskConfig) -> bool:
    evaluation = config.raw["eval"]
    refs = evaluation.get("reference_answers") or {}
    targets = evaluation.get("program_html") or []
    return "fuzzy_match" in refs or any("fuzzy_match" in (t.get("required_contents") or {}) for t in targets)


class JudgeSlot:
    """A judge built from settings on first use and closed with its suite."""

    def __init__(self, settings: WebArenaSettings) -> None:
        self.settings = settings
        self._judge: Judge | None = None

    def get(self) -> Judge:
        if self._judge is None:
            try:
                self._judge = Judge.from_settings(self.settings.judge)
            except Exception as exc:  # LLMError and friends: a setting to fix, named
                raise ConfigError(
                    "this task's fuzzy_match needs a judge model: set WEBSYNTH_WEBARENA__JUDGE__BACKEND "
                    f"(and __MODEL, __BASE_URL, __API_KEY) ({exc})"
                ) from exc
        return self._judge

    def close(self) -> None:
        if self._judge is not None:
            self._judge.close()
            self._judge = None


class WebArenaSuite:
    """The tasks of one WebArena task file, against the configured deployment."""

    default_max_steps = DEFAULT_MAX_STEPS

    def __init__(self, name: str, tasks: list[TaskConfig], settings: WebArenaSettings) -> None:
        self.name = name
        self.settings = settings
        self._judge = JudgeSlot(settings)
        self._tasks = {t.key: WebArenaTask(t, settings, name, self._judge) for t in tasks}

    def splits(self) -> tuple[str, ...]:
        return ("test",)

    def problems(self, split: str) -> list[Problem]:
        if split != "test":
            raise ValueError(f"suite {self.name} has only the split 'test', not {split!r}")
        return [Problem(task_id) for task_id in self._tasks]

    def env_config(self) -> EnvConfig:
        from browser_env import EnvConfig, hosts_of

        return EnvConfig(allowed_hosts=tuple(hosts_of(list(site_urls(self.settings).values()))))

    def task(self, task_id: str) -> WebArenaTask:
        try:
            return self._tasks[task_id]
        except KeyError:
            raise KeyError(f"suite {self.name} has no task {task_id!r} ({len(self._tasks)} tasks)") from None

    def close(self) -> None:
        self._judge.close()


def _suite(name: str, file: str | None, variable: str, settings: WebArenaSettings) -> WebArenaSuite:
    if not file:
        raise ConfigError(f"suite {name} reads its tasks from a file: set {variable} to its path")
    configured = [name for name, url in vars(settings).items() if url and name in _SITE_FIELDS]
    tasks = [t for t in load_tasks(file, settings, sites=configured) if set(t.sites) <= set(configured)]
    if not tasks:
        raise ConfigError(
            f"suite {name}: no task of {file} runs on the configured sites ({configured or 'none'})"
        )
    return WebArenaSuite(name, tasks, settings)


_SITE_FIELDS = ("shopping", "shopping_admin", "reddit", "gitlab", "wikipedia", "map", "homepage")


def webarena_suite(settings: Settings) -> WebArenaSuite:
    """WebArena's 812 tasks (those whose sites are all configured)."""
    return _suite("webarena", settings.webarena.test_file, "WEBSYNTH_WEBARENA__TEST_FILE", settings.webarena)


def webarena_lite_suite(settings: Settings) -> WebArenaSuite:
    """WebArena-Lite's 165 tasks (those whose sites are all configured)."""
    return _suite(
        "webarena-lite", settings.webarena.lite_file, "WEBSYNTH_WEBARENA__LITE_FILE", settings.webarena
    )
