"""Equal-budget baselines on the example task with the example site's scripted models (the demo's).

The scripted policy orders a page's sensible actions by its seed, the scripted world model follows
the site's graph and the scripted reward grades progress toward the answer (``example_site.scripted``),
so what each method reaches at a given budget is fixed and checked here.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

from typer.testing import CliRunner

from cli.eval_bench import _scripted_example_settings
from cli.main import app
from common.schemas import Candidate, Usage
from common.settings import Settings
from evaluation.baselines import STEP_CALLS, Task, compare, greedy, rollout
from evaluation.models import Meter, metered, roles_from_settings
from example_site import load_site
from services.search.mcts import MCTSConfig, Models, NodeState, Prediction, Proposal, Score, ScoreInput

SETTINGS = _scripted_example_settings(Settings(_env_file=None))


def example_task() -> Task:
    site = load_site()
    return Task(site.task.intent, site.page(site.task.start_url).text, site.task.start_url)


def scripted_models(meter: Meter) -> Models:
    return roles_from_settings(SETTINGS, meter=meter).models()


def test_at_webmctss_budget_greedy_stalls_and_search_reaches_the_answer() -> None:
    results = asyncio.run(
        compare(example_task(), scripted_models, MCTSConfig(iterations=30, max_depth=8, seed=0))
    )
    mcts, greedy_run, best = results
    assert [r.method for r in results] == ["webmcts", "greedy", "best-of-n"]
    budget = mcts.calls
    assert all(r.detail["budget"] == budget for r in results) and budget > 100
    assert mcts.goal_reached and mcts.best_value == 1.0
    assert mcts.best_actions[-1] == "stop [Dana Whitfield, Marcus Lee]"
    # greedy takes one line and never gets there; it cannot spend the budget
    assert not greedy_run.goal_reached and greedy_run.rollouts == 1 and greedy_run.calls <= 3 * 8
    # best-of-N spends the budget on sampled rollouts, short of a whole step at the end
    assert best.rollouts > 1 and budget - STEP_CALLS < best.calls <= budget
    assert best.tokens > 0 and mcts.tokens > 0


def test_a_small_budget_cuts_best_of_n_to_what_fits() -> None:
    results = asyncio.run(
        compare(example_task(), scripted_models, MCTSConfig(iterations=3, max_depth=8, seed=0))
    )
    mcts, greedy_run, best = results
    assert greedy_run.calls <= mcts.calls and best.calls <= mcts.calls
    assert greedy_run.detail["ended"] == "budget"  # its line was longer than the budget


class ScriptedLinePolicy:
    """A fake policy that always proposes the next action of a fixed line (one candidate)."""

    def __init__(self, line: list[str]) -> None:
        self.line = line

    async def propose(self, state: NodeState) -> Proposal:
        return Proposal(
            [Candidate(action=self.line[state.depth])], Usage(prompt_tokens=10, completion_tokens=2)
        )


class ScriptedWorld:
    async def predict(self, state: NodeState, actions: list[str]) -> list[Prediction | Exception]:
        return [
            Prediction(
                state.observation.replace("'T'", f"'T{state.depth + 1}'"), f"{state.url}/{state.depth + 1}"
            )
            for _ in actions
        ]


class ScriptedDepthReward:
    """Values a step by how deep it is: 0.25, 0.5, 0.75, 1.0."""

    async def score(self, objective: str, items: list[ScoreInput]) -> list[Score | Exception]:
        return [Score(2, "deeper", min(1.0, 0.25 * len(i.trajectory))) for i in items]


def test_greedy_follows_the_first_candidate_to_the_goal_and_counts_its_calls() -> None:
    page = "Tab 0 (current): T\n\n[1] RootWebArea 'T' focused: True\n\t[2] link 'Next'"
    line = ["click [2]"] * 3 + ["stop [done]"]
    meter = Meter()
    models = metered(Models(ScriptedLinePolicy(line), ScriptedWorld(), ScriptedDepthReward()), meter)
    run = asyncio.run(
        rollout(
            Task("go", page, "http://t"), models, meter, budget=100, max_depth=8, value_threshold=0.9, seed=0
        )
    )
    assert run.actions == line and run.values == [0.25, 0.5, 0.75, 1.0] and run.ended == "goal"
    assert meter.calls == {"policy": 4, "world_model": 3, "reward": 4}  # stop: no prediction
    assert meter.total_tokens == 4 * 12
    meter = Meter()
    models = metered(Models(ScriptedLinePolicy(line), ScriptedWorld(), ScriptedDepthReward()), meter)
    result = asyncio.run(
        greedy(Task("go", page, "http://t"), models, meter, budget=7, config=MCTSConfig(max_depth=8))
    )
    # two whole steps fit in 7 calls; a third would need 9
    assert result.calls == 6 and result.best_actions == ["click [2]", "click [2]"]
    assert result.detail["ended"] == "budget"


def test_the_command_prints_the_table_and_writes_the_results(tmp_path: Path) -> None:
    out = tmp_path / "baselines.json"
    result = CliRunner().invoke(
        app, ["eval", "baselines", "--scripted", "--iterations", "5", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    payload = json.loads(out.read_text())
    methods = {r["method"]: r for r in payload["results"]}
    assert set(methods) == {"webmcts", "greedy", "best-of-n"}
    assert methods["best-of-n"]["calls"] <= methods["webmcts"]["calls"]
    assert "equal budget" in result.output
    bad = CliRunner().invoke(app, ["eval", "baselines", "--task", str(tmp_path / "none.json")])
    assert bad.exit_code == 2 and "no such task file" in bad.output
