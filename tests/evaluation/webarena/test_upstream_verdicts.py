"""Our evaluators under WebArena's rules give libwebarena's verdicts, config for config.

Upstream is WebArena's own ``evaluation_harness`` (the ``libwebarena`` package), run on the same
config file, the same answer and the same page as ours:

- the nine evaluator test configs of WebArena's repository (``eval_configs/*.json``), on recorded
  pages in real Chromium (form fields, a Google page, a Postmill post, a GitLab members page)
  and the Magento REST stand-in for the ``func:`` helpers;
- every config of ``test.raw.json`` (812) and of the WebArena-Lite file (165): string_match with
  answers made from each reference (right, quoted and padded, with a trailing sentence, wrong),
  url_match with URLs made from each reference (equal, slash, extra query, elsewhere), and
  program_html with recorded locator values (the required content, HTML-escaped, wrong) on a
  recorded page (:class:`RecordedPage`, a PseudoPage: upstream's own page stand-in).

Fuzzy and N/A references are judged by the scripted judge (conftest), for both sides.
"""

from __future__ import annotations

import copy
import html
import json
from pathlib import Path
from typing import Any

import pytest

from common.settings import WebArenaSettings
from evaluation.webarena.config import fill_sites, read_raw
from evaluation.webarena.evaluators import EvaluationError, evaluate
from evaluation.webarena.helpers import SiteAccess
from evaluation.webarena.judge import Judge
from evaluation.webarena.tokenize import ensure_punkt
from tests.evaluation.webarena.conftest import FIXTURES, FakeMagentoRest, scripted_judge_reply
from tests.helpers.libwebarena import upstream

SITES = WebArenaSettings(
    shopping="http://shop.test:7770",
    shopping_admin="http://shop.test:7780/admin",
    reddit="http://reddit.test:9999",
    gitlab="http://gitlab.test:8023",
    wikipedia="http://wiki.test:8888",
    map="http://map.test:3000",
    homepage="http://home.test:4399",
)


@pytest.fixture(scope="module")
def harness() -> Any:
    ensure_punkt()  # upstream's word_tokenize finds the same Punkt model ours uses
    return upstream("evaluation_harness")


@pytest.fixture(autouse=True)
def upstream_uses_the_scripted_judge_and_no_sleep(harness: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    helpers = upstream("evaluation_harness.helper_functions")
    monkeypatch.setattr(
        helpers, "generate_from_openai_chat_completion", lambda messages, **_: scripted_judge_reply(messages)
    )
    evaluators = upstream("evaluation_harness.evaluators")
    monkeypatch.setattr(evaluators.time, "sleep", lambda s: None)


def upstream_verdict(
    harness: Any, config: dict[str, Any], answer: str, page: Any, tmp_path: Path
) -> float | str:
    path = tmp_path / "config.json"
    path.write_text(json.dumps(config), encoding="utf-8")
    stop = upstream("browser_env").create_stop_action(answer)
    try:
        return float(
            harness.evaluator_router(path)([{"observation": {}, "info": {}}, stop], path, page, None)
        )
    except (ValueError, AssertionError):
        return "refused"


def our_verdict(
    config: dict[str, Any], answer: str, page: Any, judge: Judge, access: SiteAccess | None = None
) -> float | str:
    try:
        return evaluate(config, answer, page, rules="webarena", judge=judge, access=access, settle_s=0).score
    except EvaluationError:
        return "refused"


# --- the nine evaluator test configs, in real Chromium ------------------------------------------

FORM = """<html><body><form><input id="form-name" value="{name}"><input id="form-email" value="{email}">
</form></body></html>"""
MEMBERS = """<html><body><table>
<tr><td data-label="Account"><span class="gl-avatar-labeled-sublabel">@byteblaze</span></td>
<td class="col-max-role"><span>Developer</span></td></tr>
<tr><td data-label="Account"><span class="gl-avatar-labeled-sublabel">@primer</span></td>
<td class="col-max-role"><span>{primer}</span></td></tr></table></body></html>"""
POST = '<html><body><div class="submission__inner">{title}</div></body></html>'
MAMMALS = "<html><body><h1>{question}</h1></body></html>"
GOOGLE = '<html><body><input value="Google Search" type="submit">{extra}</body></html>'

# (config file, start URL, recorded pages by URL prefix, answers): every case runs twice, once as
# recorded and once with the pages' key text changed, so both verdicts (1 and 0) are exercised.
CASES: list[tuple[str, str, dict[str, str], list[str]]] = [
    ("string_match.json", "about:blank", {}, ["1985/04/18", "It was on 1985/04/18.", "April 1985", ""]),
    ("url_exact_match.json", "https://www.google.com/", {"https://www.google.com/": GOOGLE}, [""]),
    (
        "html_content_element_exact_match.json",
        "http://gitlab.test/form",
        {"http://gitlab.test/": FORM.format(name="Hello World", email="alexisxy@hotmail.com")},
        [""],
    ),
    (
        "html_content_exact_match.json",
        "http://gitlab.test/q",
        {
            "http://gitlab.test/": MAMMALS.format(question="What are mammals?"),
            "https://www.google.com/": GOOGLE,
        },
        [""],
    ),
    (
        "html_content_url_comb.json",
        "https://russmaxdesign.github.io/exercise/",
        {"https://russmaxdesign.github.io/": FORM.format(name="Hello World", email="alexisxy@hotmail.com")},
        [""],
    ),
    (
        "func_url_func_1.json",
        "http://reddit.test/f/wallstreetbets/50431/how-will-spy-close-on-monday/comment/1",
        {
            "http://reddit.test/f/wallstreetbets/50431/": POST.format(
                title="How will SPY close on Monday 11/28"
            )
        },
        [""],
    ),
    (
        "func_url_func_2.json",
        "about:blank",
        {"http://gitlab.test:8023/": MEMBERS.format(primer="Owner")},
        [""],
    ),
    ("func_eval_success.json", "about:blank", {}, [""]),
    ("func_eval_fail.json", "about:blank", {}, [""]),
]


def _changed(pages: dict[str, str]) -> dict[str, str]:
    swaps = {
        "Hello World": "Hello Moon",
        "What are mammals?": "What are birds?",
        ">Owner<": ">Guest<",
        "Monday 11/28": "Friday 11/25",
        "Google Search": "Bing",
    }
    out = {}
    for url, page in pages.items():
        for old, new in swaps.items():
            page = page.replace(old, new)
        out[url] = page
    return out


def test_the_nine_webarena_evaluator_configs_agree_with_upstream_in_chromium(
    harness: Any, recorded_context: Any, judge: Judge, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    context, pages = recorded_context
    reviews = {
        "B09BCM56J7": [{"nickname": "cupcakecupcake", "ratings": [{"rating_name": "Rating", "percent": 100}]}]
    }
    verdicts: list[tuple[str, float | str, float | str]] = []
    with FakeMagentoRest(reviews) as rest:
        monkeypatch.setattr(upstream("evaluation_harness.helper_functions"), "SHOPPING", rest.url)
        access = SiteAccess(shopping=rest.url)
        for name, start, recorded, answers in CASES:
            config = fill_sites(json.loads((FIXTURES / "eval_configs" / name).read_text()), SITES)
            for variant in (recorded, _changed(recorded)):
                pages.clear()
                pages.update(variant)
                page = context.new_page()
                if start != "about:blank":
                    page.goto(start)
                for answer in answers:
                    theirs = upstream_verdict(harness, config, answer, page, tmp_path)
                    ours = our_verdict(config, answer, page, judge, access)
                    verdicts.append(
                        (f"{name} {answer!r} {'changed' if variant is not recorded else ''}", ours, theirs)
                    )
                page.close()
    disagree = [v for v in verdicts if v[1] != v[2]]
    assert not disagree, disagree
    assert len(verdicts) == 24
    by_case = {label: ours for label, ours, _ in verdicts}
    # the recorded pages pass and the changed ones fail, where the page decides the verdict
    assert by_case["html_content_url_comb.json '' "] == 1.0
    assert by_case["html_content_url_comb.json '' changed"] == 0.0
    assert by_case["func_url_func_2.json '' "] == 1.0 and by_case["func_url_func_2.json '' changed"] == 0.0
    assert by_case["func_eval_success.json '' "] == 1.0 and by_case["func_eval_fail.json '' "] == 0.0
    assert by_case["string_match.json 'It was on 1985/04/18.' "] == 1.0
    assert by_case["string_match.json 'April 1985' "] == 0.0


# --- every config of test.raw.json and the Lite file --------------------------------------------


class RecordedPage(upstream("evaluation_harness.helper_functions").PseudoPage):  # type: ignore[misc]
    """A page that answers locators from a recording: ``values[(url, locator)]`` (a stand-in for a
    live WebArena page; upstream's own PseudoPage, so upstream accepts it)."""

    def __init__(self, url: str, values: dict[tuple[str, str], str], html_by_url: dict[str, str]) -> None:
        self.url = url
        self.original_page = None
        self.values = values
        self.html_by_url = html_by_url

    @property
    def context(self) -> RecordedPage:
        return self

    def new_page(self) -> RecordedPage:
        return RecordedPage("about:blank", self.values, self.html_by_url)

    def goto(self, url: str) -> None:
        self.url = url

    def wait_for_load_state(self, *args: Any) -> None:
        pass

    def close(self) -> None:
        pass

    def content(self) -> str:
        return self.html_by_url.get(self.url, "<html></html>")

    def evaluate(self, script: str, *args: Any) -> Any:
        locator = script.removeprefix("() => ")
        if (self.url, locator) in self.values:
            return self.values[(self.url, locator)]
        if locator.startswith(("document.", "[...document.")) and "querySelector" in locator:
            raise RuntimeError("no such element")  # an action that runs on a page element
        return None


def _answers(refs: dict[str, Any] | None) -> list[str]:
    refs = refs or {}
    right = []
    for approach, value in refs.items():
        if approach == "exact_match":
            right.append(str(value))
        elif value == "N/A":
            right.append("N/A")
        elif isinstance(value, list):
            right.append(" and ".join(map(str, value)))
    answer = "; ".join(right)
    return [answer, f"  '{answer}'  ", f"The answer is {answer}.", "I could not find it", ""]


def _urls(reference: str) -> list[str]:
    first = (reference or "http://nowhere.test/").split(" |OR| ")[0]
    sep = "&" if "?" in first else "?"
    return [first, first.rstrip("/") + "/", f"{first}{sep}extra=1", "http://elsewhere.test/page"]


def _targets(config: dict[str, Any], last_url: str) -> list[dict[tuple[str, str], str]]:
    """Recorded locator values: each target's required content, HTML-escaped, and wrong."""
    right: dict[tuple[str, str], str] = {}
    for target in config["eval"].get("program_html") or []:
        url = target["url"]
        if url.startswith("func:reddit_get_post_url"):
            url = upstream("evaluation_harness.helper_functions").reddit_get_post_url(last_url)
        url = last_url if url == "last" else url
        required = target.get("required_contents") or {}
        if "exact_match" in required:
            value = str(required["exact_match"])
        else:
            value = " / ".join(str(c).split(" |OR| ")[0] for c in required.get("must_include", []))
        right[(url, target.get("locator", ""))] = value
    return [right, {k: html.escape(v) for k, v in right.items()}, {k: "nothing here" for k in right}]


def _uses_site_helpers(config: dict[str, Any]) -> bool:
    return any(
        "func:shopping" in (t.get("url", "") + t.get("locator", "")) or "func:gitlab" in t.get("locator", "")
        for t in config["eval"].get("program_html") or []
    )


@pytest.mark.parametrize("file", ["test.raw.json", "test_webarena_lite.raw.json"])
def test_every_task_config_gets_upstreams_verdicts(
    harness: Any, judge: Judge, tmp_path: Path, file: str
) -> None:
    configs = [fill_sites(c, SITES) for c in read_raw(FIXTURES / file)]
    compared = agree = helper_configs = 0
    disagree = []
    verdicts_seen: set[float | str] = set()
    for config in configs:
        types = config["eval"]["eval_types"]
        if _uses_site_helpers(config):
            helper_configs += 1  # the REST / GitLab helpers run in the Chromium test above
            continue
        urls = (
            _urls(config["eval"].get("reference_url") or "") if "url_match" in types else ["http://x.test/"]
        )
        answers = _answers(config["eval"].get("reference_answers")) if "string_match" in types else [""]
        for url in urls:
            for values in _targets(config, url) if "program_html" in types else [{}]:
                html_by_url = {k[0]: v for k, v in values.items() if k[1] == ""}
                for answer in answers:
                    page = RecordedPage(url, values, html_by_url)
                    theirs = upstream_verdict(harness, copy.deepcopy(config), answer, page, tmp_path)
                    ours = our_verdict(
                        copy.deepcopy(config), answer, RecordedPage(url, values, html_by_url), judge
                    )
                    compared += 1
                    verdicts_seen.add(ours)
                    if ours == theirs:
                        agree += 1
                    else:
                        disagree.append((config["task_id"], answer, url, ours, theirs))
    assert not disagree, disagree[:10]
    assert agree == compared
    assert {0.0, 1.0} <= verdicts_seen  # both verdicts occur, so the comparison can tell them apart
    print(
        f"{file}: {agree}/{compared} verdicts agree over {len(configs) - helper_configs} configs "
        f"({helper_configs} use the site helpers: the Chromium test covers those)"
    )
    assert compared >= 5 * (len(configs) - helper_configs)
