"""The MiniWoB++ suite: the tasks whose accessibility tree is enough to act on, with fixed seed splits.

A task is in the suite when everything needed to solve it is in WebArena's text observation plus
the utterance, within WebArena's action space, and the scripted oracle
(``evaluation.oracles.miniwob``) solves it from those alone. Every other task of the ``miniwob``
package is listed in ``EXCLUDED`` under the reason it is left out.

Seeds: ``heldout`` is seeds 10000-10049 and ``train`` seeds 0-199, for every task. The closed
loop trains on ``train`` problems and reports on ``heldout``; the two never share a seed, though a
task with few distinct instances (click-test has one) necessarily repeats instances across them.
Success is the task's own raw reward == 1 (``WOB_RAW_REWARD_GLOBAL``).
"""

from __future__ import annotations

from browser_env import BrowserEnv, EnvConfig, StaticServer, StepResult
from browser_env.miniwob import MiniWoBTask, list_tasks, serve_miniwob
from common.settings import Settings
from evaluation.task import Episode, Problem, TaskStart, Verdict

SUITE = "miniwob"
TASKS: tuple[str, ...] = (
    "click-button",
    "click-button-sequence",
    "click-checkboxes",
    "click-checkboxes-large",
    "click-checkboxes-transfer",
    "click-dialog",
    "click-dialog-2",
    "click-option",
    "click-tab",
    "click-test",
    "click-test-2",
    "click-test-transfer",
    "copy-paste",
    "copy-paste-2",
    "enter-password",
    "enter-text",
    "enter-text-2",
    "enter-text-dynamic",
    "find-word",
    "focus-text",
    "focus-text-2",
    "login-user",
    "login-user-popup",
    "multi-orderings",
    "read-table",
    "read-table-2",
    "simple-algebra",
    "simple-arithmetic",
    "unicode-test",
)
# Why each other task of the package is not in the suite.
EXCLUDED: dict[str, tuple[str, ...]] = {
    # the answer is in pixels the tree does not carry (colours, shapes, positions, drawings)
    "visual": (
        "bisect-angle",
        "circle-center",
        "click-color",
        "click-pie",
        "click-pie-nodelay",
        "click-shades",
        "click-shape",
        "count-shape",
        "count-sides",
        "find-midpoint",
        "grid-coordinate",
        "hover-shape",
        "identify-shape",
        "right-angle",
        "tic-tac-toe",
        "use-colorwheel",
        "use-colorwheel-2",
        "visual-addition",
    ),
    # needs dragging, holding, sliders or text selection, which WebArena's actions cannot do
    "gesture": (
        "drag-box",
        "drag-circle",
        "drag-cube",
        "drag-items",
        "drag-items-grid",
        "drag-shapes",
        "drag-shapes-2",
        "drag-single-shape",
        "drag-sort-numbers",
        "draw-circle",
        "draw-line",
        "highlight-text",
        "highlight-text-2",
        "resize-textarea",
        "scroll-text",
        "scroll-text-2",
        "use-slider",
        "use-slider-2",
        "use-spinner",
        "sign-agreement",
    ),
    # timing: things move or appear on a clock that a step of several seconds cannot follow
    "timing": ("button-delay", "chase-circle", "moving-items", "simon-says"),
    # WebArena's StaticText de-duplication (a text that occurs in one of the three lines before it
    # is dropped) removes what the task asks for: the link word repeats the instruction (click-link:
    # 24 of the 50 held-out seeds), single captcha letters occur in the instruction (text-transform),
    # a repeated number vanishes (odd-or-even)
    "hidden by the tree": ("click-link", "text-transform", "odd-or-even"),
    # the tree does not tie a label to its box or tell two widgets apart: labels sit before their
    # box in some layouts and after it in others (multi-layouts); a text input and a textarea are
    # both `textbox` (click-widget)
    "ambiguous tree": ("multi-layouts", "click-widget"),
    # <select> popups, date and time pickers and autocomplete lists that headless Chromium draws
    # outside the page, or that need keys WebArena's type action does not send
    "native widgets": (
        "book-flight",
        "book-flight-nodelay",
        "choose-date",
        "choose-date-easy",
        "choose-date-medium",
        "choose-date-nodelay",
        "choose-list",
        "enter-date",
        "enter-time",
        "use-autocomplete",
        "use-autocomplete-nodelay",
    ),
    # semantic or open-ended: synonyms, arithmetic over the page, feedback loops, many pages of state
    "open-ended": (
        "ascending-numbers",
        "buy-ticket",
        "click-checkboxes-soft",
        "daily-calendar",
        "email-inbox",
        "email-inbox-delete",
        "email-inbox-forward",
        "email-inbox-forward-nl",
        "email-inbox-forward-nl-turk",
        "email-inbox-important",
        "email-inbox-nl-turk",
        "email-inbox-noscroll",
        "email-inbox-reply",
        "email-inbox-star-reply",
        "find-greatest",
        "generate-number",
        "guess-number",
        "hot-cold",
        "number-checkboxes",
        "order-food",
        "phone-book",
        "search-engine",
        "social-media",
        "social-media-all",
        "social-media-some",
        "stock-market",
        "terminal",
        "text-editor",
    ),
    # exploration the oracle does not script yet (expand, switch, hover to reveal): candidates to add
    "exploration": (
        "click-collapsible",
        "click-collapsible-2",
        "click-collapsible-2-nodelay",
        "click-collapsible-nodelay",
        "click-menu",
        "click-menu-2",
        "click-scroll-list",
        "click-tab-2",
        "click-tab-2-easy",
        "click-tab-2-hard",
        "click-tab-2-medium",
        "form-sequence",
        "form-sequence-2",
        "form-sequence-3",
        "navigate-tree",
    ),
}
TRAIN_SEEDS: tuple[int, ...] = tuple(range(0, 200))
HELDOUT_SEEDS: tuple[int, ...] = tuple(range(10_000, 10_050))
SPLITS: dict[str, tuple[int, ...]] = {"heldout": HELDOUT_SEEDS, "train": TRAIN_SEEDS}
DEFAULT_MAX_STEPS = 15  # click-checkboxes-large needs up to 13 actions


class MiniWoBEvalTask:
    """One MiniWoB++ task; success is the task's own raw reward == 1."""

    suite = SUITE

    def __init__(self, task_id: str, server: StaticServer) -> None:
        self.task_id = task_id
        self.server = server
        self._episode: MiniWoBTask | None = None

    def _current(self, env: BrowserEnv) -> MiniWoBTask:
        if self._episode is None or self._episode.env is not env:
            raise RuntimeError(f"{self.task_id}: start() was not called in this environment")
        return self._episode

    def start(self, env: BrowserEnv, seed: int) -> TaskStart:
        if self._episode is None or self._episode.env is not env:
            self._episode = MiniWoBTask(env, self.server, self.task_id)
        snapshot = self._episode.reset(seed)
        return TaskStart(objective=self._episode.utterance, snapshot=snapshot)

    def _left(self, env: BrowserEnv) -> str | None:
        """Where the page went if it is no longer the task's (``go_back``, a link off the task)."""
        episode = self._current(env)
        url = env.page.url
        if url.split("#")[0].split("?")[0] != episode.url:
            return url
        if not env.page.evaluate("() => typeof WOB_DONE_GLOBAL !== 'undefined'"):
            return url
        return None

    def ended(self, env: BrowserEnv, step: StepResult) -> bool:
        """Done when the task says so, and when the agent left the task's page (no way back in)."""
        return self._left(env) is not None or self._current(env).reward().done

    def evaluate(self, env: BrowserEnv, episode: Episode) -> Verdict:
        left = self._left(env)
        if left is not None:
            return Verdict(score=0.0, success=False, reason=f"the agent left the task page (to {left})")
        reward = self._current(env).reward()
        success = reward.done and reward.raw_reward == 1.0
        if success:
            reason = "the task's raw reward is 1"
        elif reward.done:
            reason = f"the task ended with raw reward {reward.raw_reward:g}"
        else:
            reason = "the task did not end (no reward)"
        return Verdict(
            score=min(max(reward.raw_reward, 0.0), 1.0),
            success=success,
            reason=reason + (f": {reward.reason}" if reward.reason else ""),
            details={"raw_reward": reward.raw_reward, "reward": reward.reward, "done": reward.done},
        )


class MiniWoBSuite:
    name = SUITE
    default_max_steps = DEFAULT_MAX_STEPS

    def __init__(self, tasks: tuple[str, ...] = TASKS) -> None:
        unknown = sorted(set(tasks) - set(list_tasks()))
        if unknown:
            raise ValueError(f"the miniwob package has no tasks {', '.join(unknown)}")
        self.tasks = tasks
        self._server: StaticServer | None = None
        self._tasks: dict[str, MiniWoBEvalTask] = {}

    def splits(self) -> tuple[str, ...]:
        return tuple(SPLITS)

    def problems(self, split: str) -> list[Problem]:
        if split not in SPLITS:
            raise ValueError(f"the {SUITE} suite has no split {split!r}; its splits: {', '.join(SPLITS)}")
        return [Problem(task, seed) for task in self.tasks for seed in SPLITS[split]]

    def env_config(self) -> EnvConfig:
        return EnvConfig(allowed_hosts=("127.0.0.1",))

    def task(self, task_id: str) -> MiniWoBEvalTask:
        if task_id not in self.tasks:
            raise KeyError(f"the {SUITE} suite has no task {task_id!r}; its tasks: {', '.join(self.tasks)}")
        if self._server is None:
            self._server = serve_miniwob()
        if task_id not in self._tasks:
            self._tasks[task_id] = MiniWoBEvalTask(task_id, self._server)
        return self._tasks[task_id]

    def close(self) -> None:
        if self._server is not None:
            self._server.stop()
            self._server = None
        self._tasks = {}


def miniwob_suite(settings: Settings) -> MiniWoBSuite:
    return MiniWoBSuite()
