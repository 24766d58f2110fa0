"""World-model fidelity: the metrics on hand-counted pages, the floor and an oracle on real data.

The real transitions are the shared fixtures' ten (WMA's Magento-admin sample) and the example
task's path walked in Chromium. :class:`ScriptedOracleWorldModel` (a fake that "predicts" the real
next page, which a real model cannot know) and the copy-the-page floor bracket what a world
model can score; :class:`ScriptedPageScorer` (a fake reward model) values a page by whether it is
the real next page, so the ranking test has a known answer.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from browser_env import BrowserEnv, EnvConfig, StaticServer
from browser_env.launch import launch_chromium
from cli.main import app
from common.schemas import Usage
from evaluation.fidelity import (
    CopyPageWorldModel,
    RealTransition,
    alternatives_for,
    change_scores,
    evaluate_fidelity,
    load_fixture_transitions,
    page_scores,
    record_example_site_path,
    same_url,
)
from example_site import HTML_DIR
from services.search.mcts import NodeState, Prediction, Score, ScoreInput

FIXTURE = (
    Path(__file__).resolve().parents[2].parent
    / "shared"
    / "fixtures"
    / "webarena"
    / "transitions_shopping_admin.json"
)
HEAD = "Tab 0 (current): T\n\n[1] RootWebArea 'T' focused: True\n"


class ScriptedOracleWorldModel:
    """A fake world model that knows the real next page of each transition (the ceiling)."""

    def __init__(self, transitions: list[RealTransition]) -> None:
        self.real = {(t.observation_before, t.action): t for t in transitions}

    async def predict(self, state: NodeState, actions: list[str]) -> list[Prediction | Exception]:
        out: list[Prediction | Exception] = []
        for action in actions:
            t = self.real.get((state.observation, action))
            if t is None:  # another action: the oracle knows nothing, it keeps the page
                out.append(Prediction(state.observation, state.url, Usage()))
            else:
                out.append(Prediction(t.observation_after, t.url_after or state.url, Usage()))
        return out


class FakeFailingWorldModel:
    async def predict(self, state: NodeState, actions: list[str]) -> list[Prediction | Exception]:
        return [RuntimeError("world model gave no usable page") for _ in actions]


class ScriptedPageScorer:
    """A fake reward model: 1.0 when the page is what the real action led to, else 0.25."""

    def __init__(self, transitions: list[RealTransition]) -> None:
        self.real = {(t.observation_before, t.action): t.observation_after for t in transitions}
        self.calls = 0

    async def score(self, objective: str, items: list[ScoreInput]) -> list[Score | Exception]:
        self.calls += len(items)
        out: list[Score | Exception] = []
        for item in items:
            last = item.trajectory[-1]
            right = self.real.get((last.observation, last.action)) == item.observation
            out.append(Score(5, "real", 1.0) if right else Score(2, "other", 0.25))
        return out


@pytest.fixture(scope="module")
def fixtures() -> list[RealTransition]:
    return load_fixture_transitions(FIXTURE)


@pytest.fixture(scope="module")
def example_path() -> list[RealTransition]:
    # recorded, then the browser is closed: Playwright's sync API keeps an event loop running in
    # this thread while it is open, and the fidelity run below needs asyncio.run
    with StaticServer(HTML_DIR) as server, launch_chromium() as running:
        env = BrowserEnv(running.browser, EnvConfig(allowed_hosts=("127.0.0.1",)))
        try:
            return record_example_site_path(env, server)
        finally:
            env.close()


def test_page_and_change_scores_count_content_matched_elements() -> None:
    before = HEAD + "\t[2] link 'A'\n\t[3] link 'B'"
    real = HEAD + "\t[7] link 'A'\n\t[8] heading 'C'"  # B removed, C added; ids renumbered
    predicted = HEAD + "\t[2] link 'A'\n\t[4] heading 'C'\n\t[5] button 'D'"
    page = page_scores(predicted, real)
    assert (page.matched, page.predicted, page.real) == (3, 4, 3)  # root, A, C; ids do not count
    assert (page.precision, page.recall) == (0.75, 1.0)
    changes = change_scores(before, predicted, real)  # predicted: -B +C +D; real: -B +C
    assert (changes.matched, changes.predicted, changes.real) == (2, 3, 2)
    assert changes.precision == pytest.approx(2 / 3) and changes.recall == 1.0
    assert change_scores(before, before, before).f1 == 1.0  # a predicted no-op that was one
    copy = change_scores(before, before, real)
    assert (copy.precision, copy.recall, copy.f1) == (1.0, 0.0, 0.0)


def test_urls_match_after_normalisation() -> None:
    assert same_url("HTTP://Shop.Test:80/a/?b=2&a=1#top", "http://shop.test/a?a=1&b=2")
    assert not same_url("http://shop.test/a?a=1", "http://shop.test/a?a=2")


def test_the_fixture_transitions_load_with_their_next_urls(fixtures: list[RealTransition]) -> None:
    assert len(fixtures) == 10
    assert [t.action for t in fixtures[:3]] == ["click [1121]", "click [12]", "click [1122]"]
    # task 1's steps follow each other, so each but its last knows the next URL
    assert fixtures[3].url_after == fixtures[4].url_before
    assert sum(t.url_after is not None for t in fixtures) == 6
    # WMA's sample: click [12] (SALES) opens the menu: 11 new lines and SALES gets the focus
    sales = fixtures[1]
    real = change_scores(sales.observation_before, sales.observation_before, sales.observation_after)
    assert real.real == 12


def test_alternatives_are_reproducible_and_never_the_real_action(fixtures: list[RealTransition]) -> None:
    t = fixtures[1]
    first, again = alternatives_for(t, 3, seed=0), alternatives_for(t, 3, seed=0)
    assert first == again and len(first) == 3 and t.action not in first
    assert alternatives_for(t, 3, seed=1) != first


def test_the_example_task_path_walks_in_chromium(example_path: list[RealTransition]) -> None:
    assert len(example_path) == 3
    assert example_path[-1].url_after.endswith("/aurora-anc-wireless-over-ear-headphones-reviews.html")
    assert example_path[0].action.startswith("type [") and example_path[0].action.endswith(
        "[Aurora ANC headphones] [1]"
    )
    assert [len(t.history) for t in example_path] == [0, 1, 2]
    assert all(t.observation_before != t.observation_after for t in example_path)


def test_the_oracle_beats_the_copy_floor_on_every_metric(
    fixtures: list[RealTransition], example_path: list[RealTransition]
) -> None:
    real = fixtures + example_path
    scorer = ScriptedPageScorer(real)
    oracle = asyncio.run(
        evaluate_fidelity(real, ScriptedOracleWorldModel(real), scorer, world_model="oracle")
    )
    floor = asyncio.run(evaluate_fidelity(real, CopyPageWorldModel(), scorer, world_model="copy"))
    o, f = oracle.summary(), floor.summary()
    assert o["page_f1"] == 1.0 and o["change_f1"] == 1.0 and o["url_exact"] == 1.0
    assert o["ranking_pairwise"] == 1.0 and o["ranking_state"] == 1.0 and o["ranked"] == 13
    assert f["change_recall"] == 0.0 and f["change_f1"] == 0.0  # every transition changed the page
    assert 0.3 < f["page_f1"] < 1.0  # copying keeps most of a page: the floor is not zero
    assert f["ranking_pairwise"] == 0.5 and f["ranking_state"] == 0.0  # every action looks the same
    assert f["url_exact"] < 1.0 and f["url_known"] == 9
    assert scorer.calls == 2 * 13 * 3  # the real action and two alternatives, for both models


def test_failed_predictions_score_zero_and_are_counted(fixtures: list[RealTransition]) -> None:
    report = asyncio.run(evaluate_fidelity(fixtures[:3], FakeFailingWorldModel(), None, world_model="broken"))
    s = report.summary()
    assert s["failed"] == 3 and s["page_f1"] == 0.0 and s["url_exact"] == 0.0 and s["ranked"] == 0
    assert "no usable page" in report.results[0].error


def test_the_command_writes_results_and_refuses_bad_input(tmp_path: Path) -> None:
    out = tmp_path / "fidelity.json"
    result = CliRunner().invoke(
        app, ["eval", "fidelity", "--world-model", "copy", "--reward", "none", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    payload = json.loads(out.read_text())
    assert payload["reports"][0]["summary"]["world_model"] == "scripted/copy-the-page"
    assert payload["reports"][0]["summary"]["transitions"] == 10
    assert "world-model fidelity" in result.output
    missing = CliRunner().invoke(app, ["eval", "fidelity", "--transitions", str(tmp_path / "nope.jsonl")])
    assert missing.exit_code == 2 and "no such transitions file" in missing.output
    # the default reward section is the scripted backend without a script: a setting to fix
    unset = CliRunner().invoke(
        app, ["eval", "fidelity", "--world-model", "copy", "--limit", "1", "--out", str(out)]
    )
    assert unset.exit_code == 2 and "WEBSYNTH_<ROLE>__LLM__" in unset.output


def test_the_world_model_service_over_http_is_measured_like_the_role(
    example_path: list[RealTransition],
) -> None:
    """The example site's scripted world model served by the real app, called through its client."""
    from common.llm import ScriptedBackend
    from common.settings import WorldModelSettings
    from evaluation.models import Meter, MeteredPredictor, RolePredictor
    from example_site.scripted import world_model as scripted_world_model
    from services.app import world_model_app as create_app
    from services.client import WorldModelClient
    from services.world_model.role import WorldModel
    from tests.helpers.servers import running_server

    settings = WorldModelSettings()
    role = WorldModel(ScriptedBackend(scripted_world_model, model="example-site-world_model"), settings)

    async def measure(url: str | None) -> tuple[dict, Meter]:
        meter = Meter()
        if url is None:
            predictor = MeteredPredictor(RolePredictor(role.predict), meter)
            return (
                await evaluate_fidelity(example_path, predictor, None, world_model="role")
            ).summary(), meter
        async with WorldModelClient(url) as client:
            predictor = MeteredPredictor(RolePredictor(client.predict), meter)
            return (
                await evaluate_fidelity(example_path, predictor, None, world_model="http")
            ).summary(), meter

    in_process, in_meter = asyncio.run(measure(None))
    with running_server(create_app(role, settings)) as base_url:
        over_http, http_meter = asyncio.run(measure(base_url))
    same = ("page_precision", "page_recall", "page_f1", "change_f1", "url_exact", "failed")
    assert {k: over_http[k] for k in same} == {k: in_process[k] for k in same}
    assert in_meter.calls == http_meter.calls == {"world_model": 3}
    # the graph's next pages are the site's own text pages: close to Chromium's, never equal
    assert 0.5 < in_process["page_f1"] < 1.0 and in_process["failed"] == 0
