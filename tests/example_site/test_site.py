"""The example site as data: pages in WebArena's exact format, a consistent graph, matching HTML."""

from __future__ import annotations

import json
import re
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import parse_qs, urlencode, urljoin, urlsplit

import pytest

from common.actions import ActionType, parse_action, validate
from common.observation import parse_observation
from example_site import HTML_DIR, SITE_DIR, load_site
from services.search.schemas import SearchOptions
from services.search.tasks_io import config_jobs

SITE = load_site()
PAGES = list(SITE.pages.values())


def transition_id(t) -> str:
    return f"{t.url.rsplit('/', 1)[1]}:{t.action}"


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_every_page_parses_and_renders_byte_for_byte(page) -> None:
    assert page.file.read_text(encoding="utf-8") == page.text
    observation = parse_observation(page.text)
    assert observation.render() == page.text
    assert page.text.startswith(f"Tab 0 (current): {page.title}\n\n[1] RootWebArea ")
    assert not page.text.endswith("\n"), "WebArena's text has no trailing newline"
    ids = re.findall(r"^\t*\[(\d+)\]", page.text, re.MULTILINE)
    assert len(ids) == len(set(ids)), "element ids repeat on the page"
    assert len(observation.interactive_elements()) >= 10


def _fixture_vocabulary(fixtures_dir: Path) -> tuple[set[str], set[str]]:
    """The roles and property names of every real page in the fixtures."""
    webarena = fixtures_dir / "webarena"
    texts = [json.loads(line)["state"] for line in (webarena / "initial_states.jsonl").open()]
    for record in json.loads((webarena / "transitions_shopping_admin.json").read_text()):
        texts += [record["observation"], record["next_state_acctree"]]
    texts += [f.read_text() for f in (webarena / "observations").glob("*.txt")]
    roles: set[str] = set()
    props: set[str] = set()
    line = re.compile(r"^\s*\[\d+\] (\S+) (?:'(?:[^'\\]|\\.)*'|\"(?:[^\"\\]|\\.)*\")(.*)$")
    for text in texts:
        for row in text.split("\n"):
            if m := line.match(row):
                roles.add(m.group(1))
                props.update(re.findall(r" (\w+): ", m.group(2)))
    return roles, props


def test_pages_use_only_the_roles_and_properties_real_webarena_pages_use(fixtures_dir: Path) -> None:
    roles, props = _fixture_vocabulary(fixtures_dir)
    for page in PAGES:
        for element in parse_observation(page.text).elements:
            assert element.role in roles, f"{page.name}: role {element.role} never appears in WebArena"
            for name, _ in element.properties:
                assert name in props, f"{page.name}: property {name} never appears in WebArena"


def test_statictext_obeys_webarenas_deduplication() -> None:
    """WebArena drops a StaticText repeated within the three lines above it; such a line cannot appear."""
    for page in PAGES:
        lines = page.text.split("\n")[2:]
        for i, text in enumerate(lines):
            if m := re.search(r"\[\d+\] StaticText (.+)", text):
                content = m.group(1)[1:-1]
                assert all(content not in before for before in lines[max(0, i - 3) : i]), (page.name, text)


def test_titles_and_urls_identify_pages() -> None:
    assert len({p.title for p in PAGES}) == len(PAGES)
    assert len({p.url for p in PAGES}) == len(PAGES)
    for page in PAGES:
        assert page.url.startswith(SITE.base_url + "/")
        assert "#" not in page.url, "the page cache drops fragments: every page needs its own URL"
        assert SITE.page_by_title(page.title) is page


@pytest.mark.parametrize("transition", SITE.transitions, ids=transition_id)
def test_every_transition_names_an_element_of_its_page(transition) -> None:
    action = parse_action(transition.action)
    assert str(action) == transition.action, "actions in site.json are written canonically"
    page = SITE.page(transition.url)
    assert validate(action, parse_observation(page.text))
    element = parse_observation(page.text).get(action.element_id)
    assert element is not None and element.interactive
    assert transition.next_url in SITE.pages
    assert transition.reason
    if action.type is ActionType.TYPE:
        assert element.role == "combobox" and action.press_enter


def test_the_goal_is_several_steps_from_the_start_and_every_page_is_reachable() -> None:
    task = SITE.task
    path = SITE.shortest_path(task.start_url, task.goal_url)
    assert path is not None and len(path) >= 3
    assert [t.action.split()[0] for t in path] == ["type", "click", "click"]  # a search is on the way
    assert SITE.steps_to_answer(task.start_url) == len(path) + 1
    for page in PAGES:
        assert SITE.shortest_path(task.start_url, page.url) is not None, f"{page.name} is unreachable"
    goal = SITE.page(task.goal_url).text
    assert all(name in goal for name in task.must_include), "the answer is on the goal page"
    assert not any(name in SITE.page(task.start_url).text for name in task.must_include)


def test_the_task_is_a_webarena_config_the_search_api_accepts() -> None:
    config = SITE.task_config()
    assert {"task_id", "intent", "start_url", "eval", "sites"} <= config.keys()
    assert config["eval"]["reference_answers"]["must_include"] == list(SITE.task.must_include)
    jobs, rejected = config_jobs([config], SearchOptions())
    assert rejected == []
    assert [j.request.objective for j in jobs] == [SITE.task.intent]
    assert jobs[0].request.observation == SITE.page(SITE.task.start_url).text


# --- the HTML twin ----------------------------------------------------------------------------------


class Elements(HTMLParser):
    """Every element with a data-ax-id, with its tag, attributes and the form it sits in."""

    def __init__(self) -> None:
        super().__init__()
        self.by_id: dict[str, tuple[str, dict[str, str], dict[str, str] | None]] = {}
        self.form: dict[str, str] | None = None
        self.title = ""
        self._in_title = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        if tag == "form":
            self.form = a
        if tag == "title":
            self._in_title = True
        if "data-ax-id" in a:
            self.by_id[a["data-ax-id"]] = (tag, a, self.form)

    def handle_endtag(self, tag: str) -> None:
        if tag == "form":
            self.form = None
        if tag == "title":
            self._in_title = False

    def handle_data(self, data: str) -> None:
        if self._in_title:
            self.title += data


def parsed_html(page) -> Elements:
    parser = Elements()
    parser.feed(page.html.read_text(encoding="utf-8"))
    return parser


def served_url(page) -> str:
    """The URL of the page's HTML file under a static file server rooted at html/."""
    return f"http://static.test/{page.html.relative_to(HTML_DIR).as_posix()}"


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_the_html_page_has_every_element_of_the_tree(page) -> None:
    html = parsed_html(page)
    assert html.title == page.title
    tree_ids = {e.id for e in parse_observation(page.text).elements} - {"1"}
    assert tree_ids <= set(html.by_id), f"elements missing from {page.html.name}"


@pytest.mark.parametrize("transition", SITE.transitions, ids=transition_id)
def test_every_transition_works_in_the_html(transition) -> None:
    page, target = SITE.page(transition.url), SITE.page(transition.next_url)
    action = parse_action(transition.action)
    tag, attrs, form = parsed_html(page).by_id[action.element_id]
    if action.type is ActionType.CLICK:
        assert tag == "a"
        assert urljoin(served_url(page), attrs["href"]) == served_url(target)
    else:  # typing into the search field and pressing Enter submits its form by GET
        assert tag == "input" and form is not None
        assert form.get("method") == "get"
        submitted = urljoin(served_url(page), form["action"]) + "?" + urlencode({attrs["name"]: action.text})
        assert urlsplit(submitted).path == urlsplit(served_url(target)).path
        assert parse_qs(urlsplit(submitted).query) == parse_qs(urlsplit(target.url).query)


def test_site_json_lists_every_page_file_and_nothing_else() -> None:
    listed_txt = {p.file.name for p in PAGES}
    listed_html = {p.html.name for p in PAGES}
    assert listed_txt == {f.name for f in (SITE_DIR / "pages").glob("*.txt")}
    assert listed_html == {f.name for f in HTML_DIR.glob("*.html")}
