"""A scripted oracle for the MiniWoB++ suite: the ceiling a policy is measured against.

It reads only what a policy reads, the utterance (the objective) and the page in WebArena's
text format, and answers with WebArena actions; it never looks at the task's name, its HTML or
its JavaScript. Each solver below recognises its task family by the utterance's wording (and,
where two families share one, by the widgets on the page: ``Select X and click Submit.`` is a
checkbox task when the page has checkboxes and a radio task when it has radios) and returns the
next action from the current page and the steps already taken. Forms are filled reactively: a
popup that swallowed a step (login-user-popup) is dismissed and that step taken again.
"""

from __future__ import annotations

import operator
import re
from collections.abc import Callable

from common.observation import Element, Observation, parse_observation
from common.schemas import HistoryStep
from evaluation.agents import AgentInput, Decision

Solver = Callable[[re.Match[str], Observation], list[str]]
NOTHING_LEFT = ("stop [done]", "the plan is done but the task did not end")
DISMISS = "dismiss the popup that disabled the form"


class OracleError(ValueError):
    """The page does not hold what the utterance asks for (the oracle cannot act)."""


# --- reading the page ---------------------------------------------------------------------------
def _find(obs: Observation, role: str | tuple[str, ...], text: str | None = None) -> list[Element]:
    roles = (role,) if isinstance(role, str) else role
    return [e for e in obs.elements if e.role in roles and (text is None or e.text == text)]


def _one(obs: Observation, role: str | tuple[str, ...], text: str | None = None) -> Element:
    found = _find(obs, role, text)
    if not found:
        raise OracleError(f"no {role} {text!r} on the page")
    return found[0]


def _submit(obs: Observation, *names: str) -> Element:
    """The form's submit control: a button, or a clickable text (MiniWoB draws some as divs)."""
    for name in names or ("Submit",):
        for role in ("button", "StaticText", "link"):
            found = _find(obs, role, name)
            if found:
                return found[-1]
    raise OracleError(f"no submit control named {' or '.join(names or ('Submit',))}")


def _value(obs: Observation, box: Element) -> str:
    """The text a box shows as its StaticText children (a text area's preset text)."""
    return "".join(c.text for c in box.children if c.role == "StaticText")


def _box_after(obs: Observation, label: str) -> Element:
    """The first text box after the label ``label`` in page order (MiniWoB's forms have no names)."""
    elements = obs.elements
    for i, element in enumerate(elements):
        if element.role in ("StaticText", "rowheader") and element.text.strip() == label:
            box = next((e for e in elements[i + 1 :] if e.role == "textbox"), None)
            if box is not None:
                return box
    raise OracleError(f"no text box after the label {label!r}")


def _popup_cancel(obs: Observation) -> Element | None:
    """The Cancel button of a popup that disabled the form ("Exit to home page?"), if one shows."""
    if any(e.role == "StaticText" and "Exit to home page" in e.text for e in obs.elements):
        return _one(obs, "button", "Cancel")
    return None


def _fill(fields: list[tuple[Element, str]], submit: Element) -> list[str]:
    """Type each value into its box, then submit (typing does not clear a box: each box once)."""
    return [*(f"type [{box.id}] [{text}] [0]" for box, text in fields), f"click [{submit.id}]"]


def _progress(history: list[HistoryStep]) -> int:
    """How many plan steps have taken effect: a dismissed popup swallowed the step before it."""
    done = 0
    for step in history:
        done = max(done - 1, 0) if step.reasoning == DISMISS else done + 1
    return done


def _task_area(obs: Observation, utterance: str) -> list[Element]:
    """Elements after the instruction (the first StaticText lines spell the utterance out)."""
    elements = obs.elements
    spelled = ""
    for i, element in enumerate(elements):
        if element.role == "StaticText":
            spelled += element.text
            if spelled.strip() == utterance.strip() or utterance.strip() in spelled:
                return elements[i + 1 :]
    return elements


# --- the solvers, one per task family -----------------------------------------------------------
def click_named_button(m: re.Match[str], obs: Observation) -> list[str]:
    return [f"click [{_one(obs, 'button', m['name']).id}]"]


def click_the_button(m: re.Match[str], obs: Observation) -> list[str]:
    return [f"click [{_one(obs, 'button').id}]"]


def click_button_sequence(m: re.Match[str], obs: Observation) -> list[str]:
    plan = [f"click [{_one(obs, 'button', name).id}]" for name in (m["first"], m["second"])]
    return plan


def select_and_submit(m: re.Match[str], obs: Observation) -> list[str]:
    names = [] if m["items"] == "nothing" else m["items"].split(", ")
    role = "checkbox" if _find(obs, "checkbox") else "radio"
    plan = [f"click [{_one(obs, role, name).id}]" for name in names]
    return [*plan, f"click [{_submit(obs).id}]"]


def click_link(m: re.Match[str], obs: Observation) -> list[str]:
    area = _task_area(obs, m.string)
    target = next((e for e in area if e.role in ("link", "StaticText") and e.text == m["name"]), None)
    if target is None:
        raise OracleError(f"no link {m['name']!r} below the instruction")
    return [f"click [{target.id}]"]


def click_tab(m: re.Match[str], obs: Observation) -> list[str]:
    return [f"click [{_one(obs, 'link', m['tab']).id}]"]


def close_dialog(m: re.Match[str], obs: Observation) -> list[str]:
    return [f"click [{_one(obs, 'button', 'Close').id}]"]


def click_dialog_button(m: re.Match[str], obs: Observation) -> list[str]:
    name = "Close" if m["name"].lower() == "x" else m["name"]
    return [f"click [{_one(obs, 'button', name).id}]"]


def enter_text(m: re.Match[str], obs: Observation) -> list[str]:
    return _fill([(_one(obs, "textbox"), m["text"])], _submit(obs))


def enter_text_case(m: re.Match[str], obs: Observation) -> list[str]:
    text = m["text"].lower() if m["case"] == "lower" else m["text"].upper()
    return _fill([(_one(obs, "textbox"), text)], _submit(obs))


def enter_password(m: re.Match[str], obs: Observation) -> list[str]:
    boxes = [_box_after(obs, "Password"), _box_after(obs, "Verify password")]
    return _fill([(box, m["password"]) for box in boxes], _submit(obs))


def login(m: re.Match[str], obs: Observation) -> list[str]:
    fields = [(_box_after(obs, "Username"), m["user"]), (_box_after(obs, "Password"), m["password"])]
    return _fill(fields, _submit(obs, "Login", "OK"))


def focus_text(m: re.Match[str], obs: Observation) -> list[str]:
    boxes = _find(obs, "textbox")
    index = int(m["n"]) - 1 if m["n"] else 0
    if index >= len(boxes):
        raise OracleError(f"the page has {len(boxes)} text boxes, not {index + 1}")
    return [f"click [{boxes[index].id}]"]


def search_movies(m: re.Match[str], obs: Observation) -> list[str]:
    fields = [
        (_box_after(obs, "Genre"), m["genre"]),
        (_box_after(obs, "Director"), m["director"]),
        (_box_after(obs, "Year"), m["year"]),
    ]
    return _fill(fields, _submit(obs, "Submit", "Search", "Go!"))


def _table(obs: Observation) -> dict[str, str]:
    """A two-column table of the page as {key: value}."""
    pairs = {}
    for row in _find(obs, "row"):
        cells = [c for c in row.children if c.role == "cell"]
        if len(cells) == 2:
            pairs[cells[0].text] = cells[1].text
    return pairs


def read_table(m: re.Match[str], obs: Observation) -> list[str]:
    value = _table(obs).get(m["key"])
    if value is None:
        raise OracleError(f"no table row for {m['key']!r}")
    return _fill([(_one(obs, "textbox"), value)], _submit(obs))


def read_table_form(m: re.Match[str], obs: Observation) -> list[str]:
    table = _table(obs)
    labels = [e.text.strip()[:-1] for e in _find(obs, "StaticText") if e.text.strip().endswith(":")]
    missing = [label for label in labels if label not in table]
    if not labels or missing:
        raise OracleError(f"labels {missing or labels} have no row in the table")
    return _fill([(_box_after(obs, f"{label}:"), table[label]) for label in labels], _submit(obs))


_OPS = {"+": operator.add, "-": operator.sub, "x": operator.mul}
_ARITHMETIC = re.compile(r"^\s*(-?\d+) ([-+x]) (-?\d+) =\s*$")
_ALGEBRA = re.compile(r"^\s*(?:x ([-+]) (\d+)|(\d+) ([-+]) x) = (-?\d+)\s*$")


def arithmetic(m: re.Match[str], obs: Observation) -> list[str]:
    for element in _find(obs, "StaticText"):
        problem = _ARITHMETIC.match(element.text)
        if problem:
            a, op, b = int(problem[1]), problem[2], int(problem[3])
            answer = str(_OPS[op](a, b))
            return _fill([(_one(obs, "textbox"), answer)], _submit(obs))
    raise OracleError("no arithmetic problem on the page")


def algebra(m: re.Match[str], obs: Observation) -> list[str]:
    for element in _find(obs, "StaticText"):
        eq = _ALGEBRA.match(element.text)
        if eq:
            total = int(eq[5])
            if eq[1]:  # x op d = total
                d = int(eq[2])
                x = total - d if eq[1] == "+" else total + d
            else:  # d op x = total
                d = int(eq[3])
                x = total - d if eq[4] == "+" else d - total
            return _fill([(_one(obs, "textbox"), str(x))], _submit(obs))
    raise OracleError("no equation on the page")


def find_word(m: re.Match[str], obs: Observation) -> list[str]:
    index = int(m["n"]) - 1
    paragraph = next(
        (e for e in _task_area(obs, m.string) if e.role == "StaticText" and len(e.text.split()) > 3), None
    )
    if paragraph is None:
        raise OracleError("no paragraph on the page")
    words = [re.sub(r"[^a-zA-Z]", "", w) for w in paragraph.text.split()]
    if index >= len(words):
        raise OracleError(f"the paragraph has {len(words)} words, not {index + 1}")
    return _fill([(_one(obs, "textbox"), words[index])], _submit(obs))


def copy_paste(m: re.Match[str], obs: Observation) -> list[str]:
    boxes = _find(obs, "textbox")
    areas = [b for b in boxes if _value(obs, b)]  # text areas show their text; the input is empty
    targets = [b for b in boxes if not _value(obs, b)]
    index = int(m.groupdict().get("n") or 1) - 1
    if index >= len(areas) or not targets:
        raise OracleError(f"no text area {index + 1} with an empty box beside it")
    return _fill([(targets[-1], _value(obs, areas[index]))], _submit(obs))


SOLVERS: list[tuple[re.Pattern[str], Solver]] = [
    (re.compile(r'^Click on the "(?P<name>.+)" button\.$'), click_named_button),
    (re.compile(r"^Click the button\.$"), click_the_button),
    (
        re.compile(r"^Click button (?P<first>\S+), then click button (?P<second>\S+)\.$"),
        click_button_sequence,
    ),
    (re.compile(r"^Click button (?P<name>\S+)\.$"), click_named_button),
    (re.compile(r"^Select (?P<items>.*) and click Submit\.$"), select_and_submit),
    (re.compile(r'^Click on the link "(?P<name>.+)"\.$'), click_link),
    (re.compile(r"^Click on (?P<tab>Tab #\d+)\.$"), click_tab),
    (re.compile(r'^Close the dialog box by clicking the "x"\.$'), close_dialog),
    (re.compile(r'^Click the button in the dialog box labeled "(?P<name>.+)"\.$'), click_dialog_button),
    (re.compile(r'^Enter "(?P<text>.*)" into the text field and press Submit\.$'), enter_text),
    (
        re.compile(r'^Type "(?P<text>.*)" in all (?P<case>lower|upper) case letters in the text input'),
        enter_text_case,
    ),
    (re.compile(r'^Enter the password "(?P<password>.*)" into both text fields'), enter_password),
    (re.compile(r'^Enter the username "(?P<user>.*)" and the password "(?P<password>.*)" into'), login),
    (re.compile(r"^Focus into the (?:(?P<n>\d+)(?:st|nd|rd|th) input )?textbox\.$"), focus_text),
    (
        re.compile(
            r"^Search for (?P<genre>\S+) movies directed by (?P<director>\S+) from year (?P<year>\d+)\.$"
        ),
        search_movies,
    ),
    (re.compile(r"^Enter the value of (?P<key>.+) into the text field and press Submit\.$"), read_table),
    (re.compile(r"^Solve the math problem and type your answer"), arithmetic),
    (re.compile(r"^Solve for x and type your answer"), algebra),
    (re.compile(r"^Find the (?P<n>\d+)(?:st|nd|rd|th) word in the paragraph"), find_word),
    (re.compile(r"^Copy the text in the textarea below, paste it into the textbox"), copy_paste),
    (re.compile(r"^Copy the text from the (?P<n>\d+)(?:st|nd|rd|th) text area below and paste"), copy_paste),
    (re.compile(r"^Enter the value that corresponds with each label into the form"), read_table_form),
]


def next_action(utterance: str, observation: Observation, history: list[HistoryStep]) -> tuple[str, str]:
    """The oracle's next action and its reason; raises :class:`OracleError` when it cannot act.

    The plan is made from the episode's first page (a MiniWoB task stays on one page and its ids
    stay put, while typed values would change what a later page seems to hold) and the steps
    already taken say how far along it the episode is. The tree cannot say what a box holds
    (WebArena drops a StaticText that repeats one of the three lines before it, and a typed value
    often repeats the instruction), so progress is read from the history, not the page.
    """
    cancel = _popup_cancel(observation)
    if cancel is not None:
        return f"click [{cancel.id}]", DISMISS
    for pattern, solve in SOLVERS:
        m = pattern.search(utterance)
        if m:
            first = parse_observation(history[0].observation) if history else observation
            plan = solve(m, first)
            done = _progress(history)
            return (plan[done], f"step {done + 1} of {len(plan)}") if done < len(plan) else NOTHING_LEFT
    raise OracleError(f"no solver recognises the utterance {utterance!r}")


class ScriptedMiniWoBOracle:
    """The oracle as an evaluation agent (``evaluation.agents.Agent``)."""

    name = "scripted:miniwob-oracle"

    async def act(self, step: AgentInput) -> Decision:
        try:
            action, why = next_action(step.objective, parse_observation(step.observation), step.history)
        except OracleError as exc:
            return Decision(None, error=f"no valid action: the oracle cannot act: {exc}")
        return Decision(action, reasoning=why, raw=action)

    async def aclose(self) -> None:
        pass
