"""WebArena's id-based action grammar: every kind, the canonical string, rejections, extraction."""

from __future__ import annotations

import pytest

from common.actions import (
    Action,
    ActionParseError,
    ActionType,
    NoActionFoundError,
    extract_action,
    parse_action,
    validate,
)
from common.observation import parse_observation

# (written form, expected action, canonical string)
KINDS = [
    ("click [1234]", Action(ActionType.CLICK, element_id="1234"), "click [1234]"),
    ("hover [56]", Action(ActionType.HOVER, element_id="56"), "hover [56]"),
    (
        "type [164] [restaurants near CMU] [1]",
        Action(ActionType.TYPE, element_id="164", text="restaurants near CMU", press_enter=True),
        "type [164] [restaurants near CMU] [1]",
    ),
    (
        "type [164] [abc] [0]",
        Action(ActionType.TYPE, element_id="164", text="abc", press_enter=False),
        "type [164] [abc] [0]",
    ),
    ("press [Ctrl+v]", Action(ActionType.PRESS, text="Ctrl+v"), "press [Ctrl+v]"),
    ("scroll [down]", Action(ActionType.SCROLL, direction="down"), "scroll [down]"),
    ("scroll [up]", Action(ActionType.SCROLL, direction="up"), "scroll [up]"),
    ("new_tab", Action(ActionType.NEW_TAB), "new_tab"),
    ("tab_focus [2]", Action(ActionType.TAB_FOCUS, tab_index=2), "tab_focus [2]"),
    ("close_tab", Action(ActionType.CLOSE_TAB), "close_tab"),
    (
        "goto [http://luma.com/admin/sales/order/]",
        Action(ActionType.GOTO, text="http://luma.com/admin/sales/order/"),
        "goto [http://luma.com/admin/sales/order/]",
    ),
    ("go_back", Action(ActionType.GO_BACK), "go_back"),
    ("go_forward", Action(ActionType.GO_FORWARD), "go_forward"),
    ("stop [$279.49]", Action(ActionType.STOP, text="$279.49"), "stop [$279.49]"),
]


def test_the_table_covers_every_action_kind() -> None:
    assert {a.type for _, a, _ in KINDS} == set(ActionType)


@pytest.mark.parametrize(("written", "expected", "canonical"), KINDS, ids=[k[0] for k in KINDS])
def test_every_kind_parses_and_prints_canonically(written: str, expected: Action, canonical: str) -> None:
    action = parse_action(written)
    assert action == expected
    assert str(action) == canonical
    assert parse_action(str(action)) == action


# WebArena's own behaviour (create_id_based_action), reference/webarena-conventions.md 2.2.
LENIENT = [
    ("click[12]", "click [12]"),  # the space is optional
    ("  click [12]  ", "click [12]"),
    ("click [12] where [12] is link 'x'", "click [12]"),  # trailing text is ignored
    ("type [164] [restaurants near CMU]", "type [164] [restaurants near CMU] [1]"),  # Enter default
    ("type[13][a [b] c][0]", "type [13] [a [b] c] [0]"),  # greedy text keeps inner brackets
    ("type [13] [x] [2]", "type [13] [x] [2] [1]"),  # flag not 0/1: text 'x] [2', [1] appended
    ("scroll down", "scroll [down]"),
    ("scroll [up]", "scroll [up]"),
    ("stop", "stop []"),
    ("stop []", "stop []"),  # (.+) needs a character: an empty answer
    ("stop [N/A]", "stop [N/A]"),
    ("stop [a] and [b]", "stop [a] and [b]"),  # greedy answer
    ("go_back please", "go_back"),
    ("new_tab [x]", "new_tab"),
    ("press [enter]", "press [Enter]"),  # SPECIAL_KEY_MAPPINGS, per "+"-separated key
    ("press [meta+a]", "press [Meta+a]"),
    ("press [Ctrl+arrowdown]", "press [Ctrl+ArrowDown]"),
    ("tab_focus [0]", "tab_focus [0]"),
]


@pytest.mark.parametrize(("written", "canonical"), LENIENT, ids=[w for w, _ in LENIENT])
def test_webarena_leniency(written: str, canonical: str) -> None:
    assert str(parse_action(written)) == canonical


def test_type_without_flag_presses_enter_and_text_keeps_inner_brackets() -> None:
    assert parse_action("type [7] [hello]").press_enter is True
    weird = parse_action("type [13] [x] [2]")
    assert (weird.text, weird.press_enter) == ("x] [2", True)
    assert parse_action("type [13] [a [b] c] [0]").text == "a [b] c"


REJECTED = [
    ("", "empty action"),
    ("   ", "empty action"),
    ("Click [12]", "unknown action 'Click'"),  # case-sensitive
    ("page_focus [1]", "unknown action 'page_focus'"),  # only tab_focus parses
    ("fill [12] [x]", "unknown action 'fill'"),
    ("stop now [x]", "unknown action 'stop now'"),
    ("click", "missing element id"),
    ("click 12", "missing element id"),
    ("click [a12]", "element id must be digits, got 'a12'"),
    ("hover []", "element id must be digits, got ''"),
    ("type [13]", "missing the text to type"),
    ("type [13] [1]", "missing the text to type"),
    ("type [1] [] [1]", "the text to type is empty"),
    ("type [x] [abc] [1]", "element id must be digits, got 'x'"),
    ("type [13] [x]  [0]", "at most one space"),
    ("scroll [direction=down]", "scroll direction must be 'up' or 'down', got 'direction=down'"),
    ("scroll [left]", "got 'left'"),
    ("scroll", "scroll direction must be 'up' or 'down'"),
    ("tab_focus [x]", "tab index must be a non-negative integer, got 'x'"),
    ("tab_focus [-1]", "tab index must be a non-negative integer, got '-1'"),
    ("tab_focus [1.5]", "tab index must be a non-negative integer, got '1.5'"),
    ("tab_focus", "missing tab index"),
    ("press", "missing the key combination"),
    ("press []", "missing the key combination"),
    ("goto", "missing the url"),
    ("goto []", "missing the url"),
]


@pytest.mark.parametrize(("written", "problem"), REJECTED, ids=[w or "<empty>" for w, _ in REJECTED])
def test_rejections_name_the_problem(written: str, problem: str) -> None:
    with pytest.raises(ActionParseError) as err:
        parse_action(written)
    assert problem in str(err.value)
    assert isinstance(err.value, ValueError)


def test_non_string_is_rejected() -> None:
    with pytest.raises(ActionParseError, match="must be a string"):
        parse_action(None)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "problem"),
    [
        ({"type": "jump"}, "unknown action type 'jump'"),
        ({"type": ActionType.CLICK}, "needs a numeric element id"),
        ({"type": ActionType.CLICK, "element_id": "12", "text": "x"}, "click takes no text"),
        ({"type": ActionType.SCROLL, "direction": "left"}, "scroll direction"),
        ({"type": ActionType.TAB_FOCUS, "tab_index": -1}, "tab index >= 0"),
        ({"type": ActionType.TAB_FOCUS, "tab_index": True}, "tab index >= 0"),
        ({"type": ActionType.TYPE, "element_id": "3", "text": ""}, "needs text to type"),
        ({"type": ActionType.TYPE, "element_id": "3", "text": "a\nb"}, "newline"),
        ({"type": ActionType.STOP, "text": "line1\nline2"}, "newline"),
        ({"type": ActionType.GOTO}, "needs a url"),
        ({"type": ActionType.GO_BACK, "tab_index": 1}, "go_back takes no tab_index"),
    ],
)
def test_actions_that_could_not_print_and_parse_back_are_refused(kwargs: dict, problem: str) -> None:
    with pytest.raises(ActionParseError, match=problem):
        Action(**kwargs)


@pytest.mark.parametrize(
    "action",
    [
        Action(ActionType.TYPE, element_id="5", text="x] [0", press_enter=True),
        Action(ActionType.TYPE, element_id="5", text="x] [1", press_enter=False),
        Action(ActionType.TYPE, element_id="5", text=" padded  "),
        Action(ActionType.TYPE, element_id="5", text="[bracketed]", press_enter=False),
        Action(ActionType.STOP, text=""),
        Action(ActionType.STOP, text="]"),
        Action(ActionType.STOP, text="The answer is [A] and [B]"),
        Action(ActionType.STOP, text="N/A"),
        Action(ActionType.PRESS, text="control+shift+tab"),
        Action(ActionType.GOTO, text="http://reddit.com/f/books?sort=top[week]"),
        Action("scroll", direction="up"),
        Action(ActionType.TAB_FOCUS, tab_index=12),
    ],
    ids=str,
)
def test_round_trip_of_awkward_values(action: Action) -> None:
    assert parse_action(str(action)) == action


def test_defaults_are_normalised_so_round_trips_hold() -> None:
    typed = Action(ActionType.TYPE, element_id="9", text="abc")
    assert typed.press_enter is True and str(typed) == "type [9] [abc] [1]"
    assert Action(ActionType.STOP).text == "" and str(Action(ActionType.STOP)) == "stop []"
    assert Action(ActionType.PRESS, text="ctrl+enter").text == "ctrl+Enter"
    assert Action("click", element_id="1").type is ActionType.CLICK


def test_needs_element_and_is_stop() -> None:
    needing = {
        t for t in ActionType if parse_action(next(w for w, a, _ in KINDS if a.type is t)).needs_element
    }
    assert needing == {ActionType.CLICK, ActionType.TYPE, ActionType.HOVER}
    assert [str(a) for _, a, _ in KINDS if a.is_stop] == ["stop [$279.49]"]


# --- extraction ---------------------------------------------------------------------------------

PAPER_REPLY = (
    "Let's think step-by-step. This page list the information of HP Inkjet Fax Machine, which is "
    "the product identified in the objective. Its price is $279.49. I think I have achieved the "
    "objective. I will issue the stop action with the answer. In summary, the next action I will "
    "perform is ```stop [$279.49]```"
)


@pytest.mark.parametrize(
    ("reply", "expected"),
    [
        (PAPER_REPLY, "stop [$279.49]"),
        (
            "Let's think step-by-step. The search box [164] is there. In summary, the next action I "
            'will perform is ```type [164] [restaurants near CMU] [1]```"',
            "type [164] [restaurants near CMU] [1]",
        ),
        # an earlier inline code span (triple and single backticks) does not win
        (
            "Let's think step-by-step. I could use ```stop``` now, or `scroll [down]`, but the "
            "'Orders' link [435] leads to the order grid. In summary, the next action I will perform "
            "is ```click [435]```",
            "click [435]",
        ),
        # a language tag on the fence, and text after it
        (
            "Let's think step-by-step. The menu is closed.\nIn summary, the next action I will "
            "perform is ```text\nclick [12]\n```\nThis opens the SALES menu.",
            "click [12]",
        ),
        ("In summary, the next action I will perform is ```python\ngo_back\n```", "go_back"),
        # a fence whose first line is itself an action is not mistaken for a tag
        ("In summary, the next action I will perform is ```\nstop\n```", "stop []"),
        # several fenced blocks after the phrase: the first one
        (
            "In summary, the next action I will perform is ```scroll [down]``` (not ```go_back```)",
            "scroll [down]",
        ),
        # the phrase quoted earlier in the reply: the last occurrence counts
        (
            'The rule says to write "In summary, the next action I will perform is" first. '
            "In summary, the next action I will perform is ```hover [77]```",
            "hover [77]",
        ),
        # reply cut at the closing fence (``` used as a stop sequence)
        ("Let's think step-by-step. In summary, the next action I will perform is ```click [9]", "click [9]"),
        # single backticks or none after the phrase
        ("In summary, the next action I will perform is `click [10]`.", "click [10]"),
        ("In summary, the next action I will perform is click [11].", "click [11]"),
        ("in summary, the next action i will perform is ```new_tab```", "new_tab"),
        # no phrase: the last fenced block
        ("I first thought ```click [1]``` but the answer is on the page.\n```stop [42]```", "stop [42]"),
        ("```bash\ngoto [http://gitlab.com/byteblaze]\n```", "goto [http://gitlab.com/byteblaze]"),
    ],
)
def test_extract_action_from_replies(reply: str, expected: str) -> None:
    assert str(extract_action(reply)) == expected


@pytest.mark.parametrize(
    "reply",
    [
        "",
        "Let's think step-by-step. I am not sure what to do on this page.",
        "The `Orders` link looks promising but I need to think more.",
        "In summary, the next action I will perform is ``````",
        "In summary, the next action I will perform is",
    ],
)
def test_reply_without_an_action(reply: str) -> None:
    with pytest.raises(NoActionFoundError, match="no action in the reply"):
        extract_action(reply)


def test_malformed_action_in_the_reply_names_the_problem() -> None:
    reply = "Let's think. In summary, the next action I will perform is ```scroll [direction=down]```"
    with pytest.raises(ActionParseError) as err:
        extract_action(reply)
    assert not isinstance(err.value, NoActionFoundError)
    assert "scroll direction must be 'up' or 'down'" in str(err.value)


# --- validation against a page ------------------------------------------------------------------

PAGE = (
    "Tab 0 (current): One Stop Market\n\n"
    "[1] RootWebArea 'One Stop Market' focused: True\n"
    "\t[4] link 'My Account'\n"
    "\t[3] combobox '\\ue615 Search' autocomplete: both hasPopup: listbox required: False expanded: False\n"
    "\t[9] main ''\n"
    "\t\t[11] StaticText '$19.99'"
)


def test_validate_checks_element_ids_against_the_page() -> None:
    obs = parse_observation(PAGE)
    assert validate(parse_action("click [4]"), obs) is True
    assert validate(parse_action("type [3] [shoes]"), obs) is True
    assert validate(parse_action("hover [11]"), obs) is True
    assert validate(parse_action("click [5]"), obs) is False
    assert validate(parse_action("type [44] [shoes] [0]"), obs) is False
    # the id only appears inside a name or in the header, not as an element
    assert validate(parse_action("click [19]"), obs) is False
    for other in (
        "scroll [down]",
        "stop [x]",
        "goto [http://x.org]",
        "tab_focus [3]",
        "go_back",
        "press [Enter]",
    ):
        assert validate(parse_action(other), obs) is True
    assert validate(parse_action("click [4]"), PAGE) is True  # page text works too


def test_validate_on_real_transition(transitions: list[dict]) -> None:
    """The recorded action of every real transition names an element of the page before it; after a
    navigation (the tab title changes: a new document, new CDP ids) the same action is stale."""
    navigations = 0
    for t in transitions:
        action = parse_action(t["current_action"])
        before, after = parse_observation(t["observation"]), parse_observation(t["next_state_acctree"])
        assert validate(action, before), t["current_action"]
        if before.tabs != after.tabs:
            navigations += 1
            assert not validate(action, after), t["current_action"]
    assert navigations == 2
