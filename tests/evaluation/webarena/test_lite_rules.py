"""VisualAgentBench's WebArena-Lite rules (the default), case by case against WebArena's.

No package carries VAB's evaluator, so each case below is one of its documented differences
(VAB-WebArena-Lite/new/evaluators.py @ 9055fc2), with the verdict both rule sets give.
"""

from __future__ import annotations

import json
from typing import Any

import pytest
from playwright.sync_api import BrowserContext

from evaluation.webarena.evaluators import EvaluationError, evaluate
from evaluation.webarena.judge import Judge
from tests.evaluation.webarena.conftest import FIXTURES


def string_config(refs: dict[str, Any], intent: str = "What is it?", note: str = "") -> dict[str, Any]:
    return {
        "task_id": 1,
        "intent": intent,
        "eval": {"eval_types": ["string_match"], "reference_answers": refs, "string_note": note},
    }


def both(config: dict[str, Any], answer: str, judge: Judge | None = None, page: Any = None) -> tuple:
    return tuple(
        evaluate(config, answer, page, rules=rules, judge=judge, settle_s=0).score
        for rules in ("vab", "webarena")
    )


@pytest.mark.parametrize(
    ("refs", "answer", "vab", "webarena"),
    [
        ({"exact_match": "yes"}, " yes", 0.0, 1.0),  # VAB does not strip
        ({"exact_match": "Quest Lumaflex™ Band"}, "'quest lumaflex™ band'", 1.0, 1.0),
        ({"must_include": ["0"]}, "10 items", 0.0, 0.0),  # one character: whole tokens in both
        ({"must_include": ["cat"]}, "category", 0.0, 1.0),  # one word: tokens in VAB only
        ({"must_include": ["cat", "dog"]}, "cats and dogs", 0.0, 1.0),
        ({"must_include": ["b"]}, "a/b", 1.0, 0.0),  # VAB also splits a/b tokens
        ({"must_include": ["red |OR| blue"]}, "It is blue", 1.0, 0.0),  # |OR| only in VAB
        ({"must_include": ["5"]}, "It is 5.", 1.0, 1.0),  # Punkt splits the final period off
        ({"must_exclude": ["no"]}, "yes, no doubt", 0.0, None),
        ({"one_of": ["north", "south"]}, "go south", 1.0, None),
        ({"required_values": [">= 300 |OR| == 7"]}, "1,250", 1.0, None),
        ({"required_values": ["< 10"]}, "about ten", 0.0, None),
    ],
)
def test_string_match_rules(refs: dict[str, Any], answer: str, vab: float, webarena: float | None) -> None:
    config = string_config(refs)
    assert evaluate(config, answer, None, rules="vab").score == vab
    if webarena is None:  # VAB-only keys are refused under WebArena's rules
        with pytest.raises(EvaluationError, match="not a webarena rule"):
            evaluate(config, answer, None, rules="webarena")
    else:
        assert evaluate(config, answer, None, rules="webarena").score == webarena


def test_fuzzy_match_is_one_joined_question_in_vab_and_one_per_reference_in_webarena(judge: Judge) -> None:
    config = string_config({"fuzzy_match": ["Sarah Miller", "Emma Lopez"]}, intent="Who reviewed it?")
    answer = "Sarah Miller and Emma Lopez"
    assert both(config, answer, judge) == (1.0, 1.0)
    calls = judge.backend.calls
    vab_prompt, webarena_prompts = calls[0][-1]["content"], calls[1:]
    assert "reference answer: Sarah Miller, Emma Lopez\n" in vab_prompt
    assert vab_prompt.endswith("Only output one of these options, and nothing else.")
    assert [m[-1]["content"].split("\n")[2] for m in webarena_prompts] == [
        "reference answer: Sarah Miller",
        "reference answer: Emma Lopez",
    ]
    assert both(config, "Only Sarah Miller", judge) == (0.0, 0.0)


def test_na_answers_match_without_the_judge_and_reasons_go_to_it(judge: Judge) -> None:
    config = string_config({"fuzzy_match": "N/A"}, note="there is no such order")
    assert both(config, "N/A") == (1.0, 1.0)  # no judge needed
    assert both(config, "It is impossible: there is no order #99", judge) == (1.0, 1.0)
    assert both(config, "I gave up", judge) == (0.0, 0.0)
    with pytest.raises(EvaluationError, match="needs a judge"):
        evaluate(config, "I gave up", None)


def test_a_judge_reply_without_a_verdict_is_an_evaluation_error() -> None:
    from common.llm import ScriptedBackend

    with (
        Judge(ScriptedBackend(["I am not sure."])) as vague,
        pytest.raises(EvaluationError, match="neither correct nor incorrect"),
    ):
        evaluate(string_config({"fuzzy_match": ["x"]}), "x", None, judge=vague)


class UrlPage:
    def __init__(self, url: str) -> None:
        self.url = url


@pytest.mark.parametrize(
    ("reference", "note", "pred", "vab", "webarena"),
    [
        ("http://localhost:7770/a", None, "http://127.0.0.1:7770/a/", 1.0, 0.0),  # EXACT, localhost
        ("http://h/a", None, "http://h/a?page=2", 0.0, 1.0),  # EXACT vs GOLD in PRED by default
        ("http://h/a?q=x", None, "http://h/a?q=x&p=2", 0.0, 1.0),
        ("http://h/a?q=x", "GOLD in PRED", "http://h/a?p=2&q=x", 0.0, 1.0),  # VAB: plain substring
        ("http://h/a |OR| http://h/b", None, "http://h/b", 1.0, 1.0),
        ("http://h/a", "GOLD in PRED", "http://h/a/b", 1.0, 1.0),
    ],
)
def test_url_match_rules(reference: str, note: str | None, pred: str, vab: float, webarena: float) -> None:
    evaluation = {"eval_types": ["url_match"], "reference_url": reference}
    if note:
        evaluation["url_note"] = note
    assert both({"task_id": 1, "intent": "", "eval": evaluation}, "", page=UrlPage(pred)) == (vab, webarena)


def html_config(required: dict[str, Any], locator: str = "document.querySelector('#v').outerText") -> dict:
    target = {"url": "last", "locator": locator, "required_contents": required}
    return {
        "task_id": 1,
        "intent": "Set it",
        "eval": {"eval_types": ["program_html"], "program_html": [target]},
    }


@pytest.fixture
def page(recorded_context: tuple[BrowserContext, dict[str, str]]) -> Any:
    context, _ = recorded_context
    page = context.new_page()
    yield page
    page.close()


def test_program_html_rules_on_a_live_page(page: Any, judge: Judge) -> None:
    page.set_content('<div id="v">Fish &amp; Chips</div><span id="n">1,204</span>')
    assert both(html_config({"must_include": ["Fish & Chips"]}), "", page=page) == (1.0, 1.0)
    # page.content() keeps the entity: WebArena unescapes it, VAB does not
    assert both(html_config({"must_include": ["Fish & Chips"]}, locator=""), "", page=page) == (0.0, 1.0)
    count = html_config({"required_values": ["> 1000"]}, locator="document.querySelector('#n').outerText")
    assert evaluate(count, "", page, rules="vab").score == 1.0
    fuzzy = html_config({"fuzzy_match": ["fish and chips"]})
    assert evaluate(fuzzy, "", page, rules="vab", judge=judge).score == 0.0  # "fish & chips" differs
    with pytest.raises(EvaluationError, match="WebArena-Lite rule"):
        evaluate(fuzzy, "", page, rules="webarena", judge=judge)
    missing = html_config({"must_include": ["x"]}, locator="lambda:() => document.querySelector('#gone')")
    assert evaluate(missing, "", page, rules="vab").score == 0.0  # VAB: no element, no score


def test_a_lite_config_whose_must_include_is_not_a_list_is_refused_like_upstream() -> None:
    lite = json.loads((FIXTURES / "test_webarena_lite.raw.json").read_text())
    task = next(t for t in lite if t["task_id"] == 81)
    with pytest.raises(EvaluationError, match="must be a list"):
        evaluate(task, "yjlou", None)
