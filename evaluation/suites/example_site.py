"""The example site as an evaluation suite: the demo's one task in a real browser, end to end.

The shop's static HTML (``example_site/html``) is served on loopback; the task is the example
task of ``site.json`` (list the reviewers who mention warm ear cushions), and the verdict is
WebArena's ``string_match`` with ``must_include``: every reference answer must occur in the
agent's ``stop`` answer (compared lower-cased). It exists so the harness can be tested end to end
on a multi-page site with a known answer: a correct scripted policy passes and a wrong one fails.
"""

from __future__ import annotations

from browser_env import BrowserEnv, EnvConfig, StaticServer, StepResult
from common.settings import Settings
from evaluation.task import Episode, Problem, TaskStart, Verdict
from example_site import HTML_DIR, load_site

SUITE = "example-site"
SPLITS = {"test": (0,)}


class ExampleSiteTask:
    suite = SUITE

    def __init__(self, server: StaticServer) -> None:
        task = load_site().task
        self.task_id = str(task.config["task_id"])
        self.intent = task.intent
        self.must_include = task.must_include
        self.server = server

    def start(self, env: BrowserEnv, seed: int) -> TaskStart:
        return TaskStart(objective=self.intent, snapshot=env.reset(self.server.url("index.html")))

    def ended(self, env: BrowserEnv, step: StepResult) -> bool:
        return False  # a website never ends an episode; the agent stops

    def evaluate(self, env: BrowserEnv, episode: Episode) -> Verdict:
        if episode.answer is None:
            return Verdict(score=0.0, success=False, reason="the agent never stopped with an answer")
        answer = episode.answer.lower()
        missing = [ref for ref in self.must_include if ref.lower() not in answer]
        score = (len(self.must_include) - len(missing)) / len(self.must_include)
        reason = f"missing {', '.join(missing)}" if missing else "the answer names every reviewer"
        return Verdict(
            score=1.0 if not missing else 0.0,
            success=not missing,
            reason=reason,
            details={"must_include": list(self.must_include), "answer": episode.answer, "partial": score},
        )


class ExampleSiteSuite:
    name = SUITE
    default_max_steps = 10

    def __init__(self) -> None:
        self._server: StaticServer | None = None
        self._task: ExampleSiteTask | None = None

    def splits(self) -> tuple[str, ...]:
        return tuple(SPLITS)

    def problems(self, split: str) -> list[Problem]:
        if split not in SPLITS:
            raise ValueError(f"the {SUITE} suite has no split {split!r}; its splits: {', '.join(SPLITS)}")
        task_id = str(load_site().task.config["task_id"])
        return [Problem(task_id, seed) for seed in SPLITS[split]]

    def env_config(self) -> EnvConfig:
        return EnvConfig(allowed_hosts=("127.0.0.1",))

    def task(self, task_id: str) -> ExampleSiteTask:
        if self._server is None:
            self._server = StaticServer(HTML_DIR).start()
        if self._task is None:
            self._task = ExampleSiteTask(self._server)
        if task_id != self._task.task_id:
            raise KeyError(f"the {SUITE} suite has no task {task_id!r}; its task: {self._task.task_id}")
        return self._task

    def close(self) -> None:
        if self._server is not None:
            self._server.stop()
            self._server = None
        self._task = None


def example_site_suite(settings: Settings) -> ExampleSiteSuite:
    return ExampleSiteSuite()
