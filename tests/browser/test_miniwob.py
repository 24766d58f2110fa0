"""MiniWoB++ tasks from the ``miniwob`` package, served on loopback and played with WebArena actions.

For each task a scripted solver reads the instruction and the observation, picks the elements by
their names and roles, and must earn the task's own reward 1; a wrong plan built the same way
(the wrong button, wrong text, a missing checkbox) must not.
"""

from __future__ import annotations

import re
from collections.abc import Callable

import pytest

from browser_env import Snapshot, StaticServer
from browser_env.miniwob import EPISODE_MAX_TIME_MS, MiniWoBTask, list_tasks
from common.observation import Element, Observation
from tests.browser.conftest import CheckedEnv

pytestmark = pytest.mark.browser

Plan = Callable[[str, Observation], list[str]]
SEEDS = (1, 2)


def quoted(utterance: str) -> list[str]:
    return re.findall(r'"([^"]*)"', utterance)


def named(obs: Observation, role: str, text: str) -> Element:
    found = [e for e in obs.elements if e.role == role and e.text == text]
    assert found, f"no {role} {text!r} in the observation"
    return found[0]


def area_texts(obs: Observation, utterance: str) -> list[Element]:
    """StaticText of the task area (the instruction itself is the first, skipped)."""
    return [e for e in obs.elements if e.role == "StaticText" and e.text.strip() and e.text != utterance]


def after_label(obs: Observation, label: str) -> Element:
    """The first textbox after the StaticText ``label`` in page order (login forms: nameless boxes)."""
    elements = obs.elements
    start = elements.index(named(obs, "StaticText", label))
    return next(e for e in elements[start:] if e.role == "textbox")


def selected_names(utterance: str) -> list[str]:
    m = re.fullmatch(r"Select (.+) and click Submit\.", utterance)
    assert m, utterance
    return [] if m.group(1) == "nothing" else m.group(1).split(", ")


# --- correct plans ---------------------------------------------------------------------------
def click_button(u: str, obs: Observation) -> list[str]:
    return [f"click [{named(obs, 'button', quoted(u)[0]).id}]"]


def click_link(u: str, obs: Observation) -> list[str]:
    return [f"click [{named(obs, 'StaticText', quoted(u)[0]).id}]"]  # MiniWoB's links are spans


def enter_text(u: str, obs: Observation) -> list[str]:
    box = next(e for e in obs.elements if e.role == "textbox")
    return [f"type [{box.id}] [{quoted(u)[0]}] [0]", f"click [{named(obs, 'button', 'Submit').id}]"]


def click_checkboxes(u: str, obs: Observation) -> list[str]:
    clicks = [f"click [{named(obs, 'checkbox', name).id}]" for name in selected_names(u)]
    return [*clicks, f"click [{named(obs, 'button', 'Submit').id}]"]


def click_option(u: str, obs: Observation) -> list[str]:
    (name,) = selected_names(u)
    return [f"click [{named(obs, 'radio', name).id}]", f"click [{named(obs, 'button', 'Submit').id}]"]


def login_user(u: str, obs: Observation) -> list[str]:
    user, password = quoted(u)
    return [
        f"type [{after_label(obs, 'Username').id}] [{user}] [0]",
        f"type [{after_label(obs, 'Password').id}] [{password}] [0]",
        f"click [{named(obs, 'button', 'Login').id}]",
    ]


def click_tab(u: str, obs: Observation) -> list[str]:
    tab = re.search(r"Tab #\d", u)
    assert tab, u
    return [f"click [{named(obs, 'link', tab.group(0)).id}]"]


# --- wrong plans -----------------------------------------------------------------------------
def wrong_button(u: str, obs: Observation) -> list[str]:
    others = [e for e in obs.elements if e.role == "button" and e.text != quoted(u)[0]]
    target = others[0] if others else area_texts(obs, u)[0]  # nothing else to press: click text
    return [f"click [{target.id}]"]


def wrong_link(u: str, obs: Observation) -> list[str]:
    other = next(e for e in area_texts(obs, u) if e.text != quoted(u)[0])
    return [f"click [{other.id}]"]


def wrong_text(u: str, obs: Observation) -> list[str]:
    box = next(e for e in obs.elements if e.role == "textbox")
    return [f"type [{box.id}] [{quoted(u)[0]}zz] [0]", f"click [{named(obs, 'button', 'Submit').id}]"]


def wrong_checkboxes(u: str, obs: Observation) -> list[str]:
    wanted = selected_names(u)
    boxes = [e for e in obs.elements if e.role == "checkbox"]
    # Leave out one wanted box, or (nothing wanted) tick one that is not.
    clicks = [b for b in boxes if b.text in wanted[1:]] if wanted else boxes[:1]
    return [*(f"click [{b.id}]" for b in clicks), f"click [{named(obs, 'button', 'Submit').id}]"]


def wrong_option(u: str, obs: Observation) -> list[str]:
    (name,) = selected_names(u)
    other = next(e for e in obs.elements if e.role == "radio" and e.text != name)
    return [f"click [{other.id}]", f"click [{named(obs, 'button', 'Submit').id}]"]


def wrong_login(u: str, obs: Observation) -> list[str]:
    user, password = quoted(u)
    return [  # username and password swapped
        f"type [{after_label(obs, 'Username').id}] [{password}] [0]",
        f"type [{after_label(obs, 'Password').id}] [{user}] [0]",
        f"click [{named(obs, 'button', 'Login').id}]",
    ]


def wrong_tab(u: str, obs: Observation) -> list[str]:
    tab = re.search(r"Tab #\d", u)
    assert tab, u
    other = next(
        e for e in obs.elements if e.role == "link" and e.text.startswith("Tab #") and e.text != tab.group(0)
    )
    return [f"click [{other.id}]"]


TASKS: dict[str, tuple[Plan, Plan]] = {
    "click-button": (click_button, wrong_button),
    "click-link": (click_link, wrong_link),
    "enter-text": (enter_text, wrong_text),
    "click-checkboxes": (click_checkboxes, wrong_checkboxes),
    "click-option": (click_option, wrong_option),
    "login-user": (login_user, wrong_login),
    "click-tab": (click_tab, wrong_tab),
}


def play(task: MiniWoBTask, seed: int, plan: Plan) -> tuple[float, bool, Snapshot]:
    first = task.reset(seed)
    raw, done = 0.0, False
    for action in plan(task.utterance, first.observation):
        step = task.step(action)
        assert step.result.ok, step.result.error
        raw, done = step.reward.raw_reward, step.reward.done
        if done:
            break
    return raw, done, first


@pytest.mark.parametrize("name", sorted(TASKS))
def test_correct_plan_gets_reward_one_and_wrong_plan_does_not(
    name: str, env: CheckedEnv, miniwob_server: StaticServer
) -> None:
    right, wrong = TASKS[name]
    task = MiniWoBTask(env, miniwob_server, name)
    for seed in SEEDS:
        raw, done, first = play(task, seed, right)
        assert task.utterance and first.observation.title  # the instruction and the page came back
        assert (raw, done) == (1.0, True), (name, seed, task.utterance)
        assert 0.99 < task.reward().reward <= 1.0  # the time-scaled reward, with the timer extended
        raw, done, _ = play(task, seed, wrong)
        assert raw != 1.0, (name, seed, task.utterance)


def test_seed_fixes_the_problem_and_the_timer_is_extended(
    env: CheckedEnv, miniwob_server: StaticServer
) -> None:
    task = MiniWoBTask(env, miniwob_server, "click-checkboxes")
    first = task.reset(7)
    utterance = task.utterance
    assert env.page.evaluate("core.EPISODE_MAX_TIME") == EPISODE_MAX_TIME_MS
    # The harness' own reward display (with its ticking countdown) is not part of the page.
    assert "Time left" not in first.text and "Last reward" not in first.text
    task.reset(8)
    other = task.utterance
    again = task.reset(7)
    assert task.utterance == utterance and utterance != other
    strip = re.compile(r"\[\d+\]")
    assert strip.sub("", again.text) == strip.sub("", first.text)
    assert task.reward().done is False


def test_unknown_task_is_refused_and_the_package_tasks_are_listed(env: CheckedEnv) -> None:
    names = list_tasks()
    assert len(names) > 100 and set(TASKS) <= set(names)
    with pytest.raises(ValueError, match="unknown MiniWoB"):
        MiniWoBTask(env, None, "no-such-task")  # type: ignore[arg-type]
