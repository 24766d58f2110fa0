"""WebArena's three evaluators under two rule sets: VisualAgentBench's Lite rules and WebArena's.

``evaluate(config, answer, page, ...)`` scores a finished episode as upstream's
``evaluator_router(config)(trajectory, config, page)`` does: the listed ``eval_types`` each give
a score and the task's score is their product (0 or 1, but for ``required_values`` edge cases).
``answer`` is the agent's last ``stop`` answer ("" when it never stopped: ``run.py`` appends
``stop [""]``); ``page`` is the live Playwright page the episode ended on.

Rules (:data:`RULES`), from the two upstream evaluator files:

==================  ====================================  ======================================
                    ``webarena`` (web-arena-x/webarena)   ``vab`` (VisualAgentBench Lite, default)
==================  ====================================  ======================================
clean_answer        strip, one pair of quotes, lower      one pair of quotes, lower (no strip)
must_include        substring; word tokens only when the  word tokens whenever the reference is
                    list has one item of one character    one word (``a/b`` tokens also split);
                                                          ``" |OR| "`` alternatives
fuzzy_match         each reference judged alone           references joined by ", ", judged once
extra keys          (none)                                must_exclude, one_of, required_values
url_match           ``GOLD in PRED``: ref netloc+path a   ``EXACT`` (default): pred in refs
                    substring of pred's, and every ref    (``localhost`` -> ``127.0.0.1``, one
                    query key's value among pred's        trailing ``/`` dropped); ``GOLD in
                                                          PRED``: ref a substring of pred
program_html        html.unescape; exact_match,           no unescape; + fuzzy_match,
                    must_include                          must_exclude, required_values,
                                                          ``lambda:`` locators (None -> 0)
==================  ====================================  ======================================

Departures, none of which changes a verdict upstream gives: a ``program_html`` target on another
URL is opened in a new tab of the episode's context and closed after (libwebarena's idempotent
form; VAB navigates the episode's own tab away); ``func:`` helpers are parsed, not ``eval``'d
(:mod:`evaluation.webarena.helpers`); an unknown rule, locator or content key raises
:class:`EvaluationError` where upstream raises ValueError or AssertionError.
"""

from __future__ import annotations

import collections
import html
import time
import urllib.parse
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from evaluation.webarena.helpers import HelperError, SiteAccess, call_helper
from evaluation.webarena.judge import Judge, JudgeError
from evaluation.webarena.tokenize import word_tokenize

if TYPE_CHECKING:
    from playwright.sync_api import Page

RULES = ("vab", "webarena")
OR = " |OR| "


class EvaluationError(RuntimeError):
    """A config the evaluators cannot score, or a check that failed to run (judge, helper)."""


@dataclass
class Part:
    """One evaluator's score and what it compared, for a reader auditing the verdict."""

    evaluator: str
    score: float
    checks: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class Evaluation:
    score: float
    parts: list[Part]

    @property
    def success(self) -> bool:
        return self.score == 1.0

    def details(self) -> dict[str, Any]:
        return {p.evaluator: {"score": p.score, "checks": p.checks} for p in self.parts}


# --- string comparisons -------------------------------------------------------------------------


def clean_answer(answer: str, rules: str) -> str:
    if rules == "webarena":
        answer = answer.strip()
    quote = answer[:1]
    if quote in ("'", '"') and answer.endswith(quote):
        answer = answer[1:-1]
    return answer.lower()


def exact_match(ref: str, pred: str, rules: str) -> float:
    return float(clean_answer(pred, rules) == clean_answer(ref, rules))


def must_include(ref: str, pred: str, rules: str, tokenize: bool = False) -> float:
    """``ref`` in ``pred``; as whole tokens under the rules' tokenising condition (see the table)."""
    clean_ref, clean_pred = clean_answer(ref, rules), clean_answer(pred, rules)
    if rules == "webarena":
        if tokenize and len(clean_ref) == 1 and len(word_tokenize(clean_ref)) == 1:
            return float(clean_ref in word_tokenize(clean_pred))
        return float(clean_ref in clean_pred)
    if len(word_tokenize(clean_ref)) == 1:
        tokens = word_tokenize(clean_pred)
        tokens += [sub for token in tokens if "/" in token for sub in token.split("/")]
        return float(clean_ref in tokens)
    return float(clean_ref in clean_pred)


def must_exclude(ref: str, pred: str, rules: str) -> float:
    clean_ref, clean_pred = clean_answer(ref, rules), clean_answer(pred, rules)
    if len(word_tokenize(clean_ref)) == 1:
        return float(clean_ref not in word_tokenize(clean_pred))
    return float(clean_ref not in clean_pred)


def _to_int(text: str) -> int | None:
    try:
        return int(text.strip().replace(",", ""))
    except ValueError:
        return None


def compare_inequality(value: float, inequality: str, tol: float = 1e-8) -> bool:
    """VAB's ``"< 700"`` / ``">= 300"`` / ``"== 5"`` test (operators tried in VAB's order)."""
    ops = {
        "<=": lambda x, y: x <= y + tol,
        ">=": lambda x, y: x >= y - tol,
        "==": lambda x, y: abs(x - y) <= tol,
        "<": lambda x, y: x < y + tol,
        ">": lambda x, y: x > y - tol,
    }
    for op, test in ops.items():
        if op in inequality:
            _, number = inequality.split(op)
            return test(value, float(number.strip()))
    raise EvaluationError(f"required_values: {inequality!r} is not an inequality such as '>= 300'")


def _required_values(pred: int | None, values: list[str]) -> float:
    if pred is None:
        return 0.0
    score = 1.0
    for value in values:
        score *= any(compare_inequality(pred, v) for v in value.split(OR))
    return score


def _fuzzy(judge: Judge | None, pred: str, reference: str, intent: str, rules: str) -> float:
    if judge is None:
        raise EvaluationError("this task's fuzzy_match needs a judge model (settings.webarena.judge)")
    try:
        return judge.fuzzy_match(pred, reference, intent, rules)
    except JudgeError as exc:
        raise EvaluationError(str(exc)) from exc


# --- the three evaluators -----------------------------------------------------------------------


def string_match(config: dict[str, Any], answer: str, rules: str, judge: Judge | None) -> Part:
    """StringEvaluator: the answer against ``eval.reference_answers``."""
    evaluation = config["eval"]
    pred = clean_answer(answer, rules)  # upstream cleans once here, and again in each comparison
    part = Part("string_match", 1.0)
    score = 1.0
    for approach, value in (evaluation.get("reference_answers") or {}).items():
        if approach in ("must_include", "must_exclude", "one_of", "required_values") and not isinstance(
            value, list
        ):
            # upstream asserts a list (Lite task 81 gives a string): both rule sets refuse it
            raise EvaluationError(f"string_match: reference_answers.{approach} must be a list, not {value!r}")
        if approach == "exact_match":
            got = exact_match(value, pred, rules)
        elif approach == "must_include":
            if rules == "webarena":
                got = 1.0
                for ref in value:
                    got *= must_include(ref, pred, rules, tokenize=len(value) == 1)
            else:
                got = 1.0
                for ref in value:
                    got *= any(must_include(alt, pred, rules) for alt in ref.split(OR))
        elif approach == "fuzzy_match" and value == "N/A":
            got = exact_match(value, pred, rules)
            score *= got
            if score != 1:  # upstream replaces the running score with the N/A judge's verdict
                if judge is None:
                    raise EvaluationError("this N/A task needs a judge model (settings.webarena.judge)")
                try:
                    score = judge.ua_match(pred, evaluation.get("string_note", ""), config["intent"])
                except JudgeError as exc:
                    raise EvaluationError(str(exc)) from exc
            part.checks.append({"approach": "fuzzy_match", "reference": "N/A", "score": score})
            continue
        elif approach == "fuzzy_match":
            if rules == "webarena":
                got = 1.0
                for ref in value:
                    got *= _fuzzy(judge, pred, ref, config["intent"], rules)
            else:
                got = _fuzzy(judge, pred, ", ".join(value), config["intent"], rules)
        elif rules == "vab" and approach == "must_exclude":
            got = 1.0
            for ref in value:
                got *= must_exclude(ref, pred, rules)
        elif rules == "vab" and approach == "one_of":
            got = float(any(clean_answer(v, rules) in pred for v in value))
        elif rules == "vab" and approach == "required_values":
            got = _required_values(_to_int(pred), value)
        else:
            raise EvaluationError(f"string_match: reference_answers.{approach} is not a {rules} rule")
        score *= got
        part.checks.append({"approach": approach, "reference": value, "answer": pred, "score": got})
    part.score = score
    return part


def _clean_url(url: str, rules: str) -> str:
    if rules == "webarena":
        return str(url).rstrip("/")
    url = str(url).replace("localhost", "127.0.0.1")
    return url[:-1] if url.endswith("/") else url


def url_match(config: dict[str, Any], page_url: str, rules: str) -> Part:
    """URLEvaluator (webarena) / URLExactEvaluator (vab): the final URL against ``reference_url``."""
    evaluation = config["eval"]
    pred = _clean_url(page_url, rules)
    refs = [_clean_url(u, rules) for u in evaluation["reference_url"].split(OR)]
    rule = evaluation.get("url_note", "GOLD in PRED" if rules == "webarena" else "EXACT")
    if rules == "vab" and rule == "EXACT":
        score = float(pred in refs)
    elif rules == "vab" and rule == "GOLD in PRED":
        score = float(any(ref in pred for ref in refs))
    elif rules == "webarena" and rule == "GOLD in PRED":
        pred_parts = urllib.parse.urlparse(pred)
        pred_base, pred_query = pred_parts.netloc + pred_parts.path, urllib.parse.parse_qs(pred_parts.query)
        ref_bases, ref_queries = [], collections.defaultdict(set)
        for ref in refs:
            parts = urllib.parse.urlparse(ref)
            ref_bases.append(parts.netloc + parts.path)
            for key, values in urllib.parse.parse_qs(parts.query).items():
                ref_queries[key].update(values)
        score = float(any(base in pred_base for base in ref_bases))
        for key, allowed in ref_queries.items():
            score *= float(any(v in pred_query.get(key, []) for v in allowed))
    else:
        raise EvaluationError(f"url_match: unknown url_note {rule!r} under the {rules} rules")
    return Part("url_match", score, [{"url": pred, "reference": refs, "rule": rule}])


def _select(target: dict[str, Any], page: Page, rules: str, access: SiteAccess) -> Any:
    """What a program_html target's locator reads from the page (None: VAB's "wrong page")."""
    locator: str = target.get("locator", "")
    if not locator.strip():
        return page.content()
    if locator.startswith(("document.", "[...document.")):
        for prep in target.get("prep_actions", []):
            try:
                page.evaluate(f"() => {prep}")
            except Exception:  # upstream ignores a failing preparation
                break
        try:
            return str(page.evaluate(f"() => {locator}")) or ""
        except Exception:  # upstream: "the page is wrong, return empty"
            return ""
    if rules == "vab" and locator.startswith("lambda:"):
        try:
            # VAB writes lstrip("lambda:"), which also eats a leading "d" of "document": the prefix
            # is meant (no config in the Lite file uses lambda:)
            return page.evaluate(locator.removeprefix("lambda:")) or None
        except Exception:
            return None
    if locator.startswith("func:"):
        try:
            return call_helper(locator.split("func:", 1)[1].replace("__page__", "page"), page, access)
        except HelperError as exc:
            raise EvaluationError(str(exc)) from exc
    raise EvaluationError(f"program_html: unknown locator {locator!r}")


def _target_url(target: dict[str, Any], page: Page, access: SiteAccess) -> str:
    url: str = target["url"]
    if url.startswith("func"):
        try:
            return call_helper(url.split("func:", 1)[1], page, access)
        except HelperError as exc:
            raise EvaluationError(str(exc)) from exc
    return url


def _score_contents(
    required: dict[str, Any], selected: Any, config: dict[str, Any], rules: str, judge: Judge | None
) -> float:
    if "exact_match" in required:
        return exact_match(required["exact_match"], str(selected), rules)
    if "must_include" in required:
        score = 1.0
        for content in required["must_include"]:
            if rules == "webarena":
                score *= float(any(must_include(alt, selected, rules) for alt in content.split(OR)))
            else:
                score *= any(must_include(alt, str(selected), rules) for alt in content.split(OR))
        return score
    if rules == "vab" and "must_exclude" in required:
        score = 1.0
        for content in required["must_exclude"]:
            score *= must_exclude(content, str(selected), rules)
        return score
    if rules == "vab" and "required_values" in required:
        value = _to_int(selected) if isinstance(selected, str) else selected
        return _required_values(value, required["required_values"])
    if rules == "vab" and "fuzzy_match" in required:
        return _fuzzy(judge, str(selected), ", ".join(required["fuzzy_match"]), config["intent"], rules)
    raise EvaluationError(
        f"program_html: required_contents {sorted(required)} cannot be scored under the {rules} rules"
        + (" (fuzzy_match is a WebArena-Lite rule: use rules='vab')" if "fuzzy_match" in required else "")
    )


def program_html(
    config: dict[str, Any],
    page: Page,
    rules: str,
    judge: Judge | None,
    access: SiteAccess,
    settle_s: float = 3.0,
) -> Part:
    """HTMLContentEvaluator: what each target's locator reads, on its page, against its contents."""
    part = Part("program_html", 1.0)
    score = 1.0
    for target in config["eval"].get("program_html") or []:
        url = _target_url(target, page, access)
        opened = None
        if url != "last":
            opened = page.context.new_page()
            opened.goto(url)
            opened.wait_for_load_state("load")
            if settle_s:
                time.sleep(settle_s)  # upstream waits 3 s for pages that keep loading
        try:
            selected = _select(target, opened or page, rules, access)
        finally:
            if opened is not None:
                opened.close()
        if rules == "vab" and selected is None:
            part.checks.append({"url": url, "locator": target.get("locator"), "selected": None, "score": 0.0})
            score = 0.0
            break
        if rules == "webarena":
            selected = html.unescape(selected)
        got = _score_contents(target.get("required_contents") or {}, selected, config, rules, judge)
        score *= got
        part.checks.append(
            {"url": url, "locator": target.get("locator"), "selected": str(selected)[:500], "score": got}
        )
    part.score = score
    return part


def evaluate(
    config: dict[str, Any],
    answer: str | None,
    page: Page | None,
    *,
    rules: str = "vab",
    judge: Judge | None = None,
    access: SiteAccess | None = None,
    settle_s: float = 3.0,
) -> Evaluation:
    """Score one finished episode (see the module docstring); ``page`` may be None for string_match."""
    if rules not in RULES:
        raise EvaluationError(f"unknown rules {rules!r} (known: {', '.join(RULES)})")
    access = access or SiteAccess()
    parts: list[Part] = []
    for eval_type in config["eval"]["eval_types"]:
        if eval_type == "string_match":
            parts.append(string_match(config, answer or "", rules, judge))
            continue
        if page is None:
            raise EvaluationError(f"{eval_type} reads the final page: pass the episode's page")
        if eval_type == "url_match":
            parts.append(url_match(config, page.url, rules))
        elif eval_type == "program_html":
            parts.append(program_html(config, page, rules, judge, access, settle_s))
        else:
            raise EvaluationError(f"eval_type {eval_type} is not supported")
    score = 1.0
    for part in parts:
        score *= part.score
    return Evaluation(score=score, parts=parts)
