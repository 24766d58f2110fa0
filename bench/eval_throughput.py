"""Throughput of the evaluation harness on MiniWoB++ with the scripted oracle, side by side.

Three ways of playing the same problems (the first ``--seeds`` held-out seeds of ``--tasks``):

1. **browser only**: reset the task and send the oracle's actions straight to ``BrowserEnv.step``
   (the floor: what Chromium, the observation and the task's JavaScript cost);
2. **agent loop**: ``evaluation.loop.run_episode`` (early-stop checks, the async bridge to the
   agent, the verdict), nothing stored;
3. **stored run**: the in-process runner path, ``EpisodeExecutor.play`` (the loop plus the JSONL
   trace and the episode with its steps in the database, SQLite unless ``--database-url``).

It prints episodes per minute of each and its ratio to the browser-only floor, and the browser
side's steps per second (the time ``BrowserEnv.step`` takes: the action, waiting for the page,
observing it). The oracle answers instantly, so the gap between the rows is the harness's own cost.

    .venv/bin/python bench/eval_throughput.py [--tasks click-checkboxes,login-user,...] [--seeds 4]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

if __name__ == "__main__" and not __package__:
    sys.path[0] = str(Path(__file__).resolve().parents[1])

from browser_env import BrowserEnv
from browser_env.launch import launch_chromium
from common.db import make_engine, session_factory
from common.db.migrate import upgrade
from common.observation import parse_observation
from common.schemas import HistoryStep
from common.settings import Settings
from evaluation.agents import AsyncBridge
from evaluation.executor import EpisodeExecutor
from evaluation.loop import TrialSpec, run_episode
from evaluation.oracles.miniwob import ScriptedMiniWoBOracle, next_action
from evaluation.runner import create_run
from evaluation.spec import PolicySpec, RunSpec
from evaluation.store import EvalStore
from evaluation.suites.miniwob import HELDOUT_SEEDS, MiniWoBSuite
from evaluation.task import Problem

DEFAULT_TASKS = "click-button,click-checkboxes,enter-text,login-user,read-table-2,multi-orderings"


def browser_only(env: BrowserEnv, suite: MiniWoBSuite, problems: list[Problem]) -> tuple[float, int, float]:
    """Seconds, steps, and seconds inside ``BrowserEnv.step`` when the oracle's actions go straight in."""
    steps, step_s = 0, 0.0
    started = time.perf_counter()
    for problem in problems:
        task = suite.task(problem.task_id)
        start = task.start(env, problem.seed)
        snapshot, history = start.snapshot, []
        for _ in range(suite.default_max_steps):
            action, why = next_action(start.objective, parse_observation(snapshot.text), history)
            result = env.step(action)
            steps, step_s = steps + 1, step_s + result.duration_s
            history.append(HistoryStep(observation=snapshot.text, action=action, reasoning=why))
            snapshot = result.snapshot
            if result.done or task.ended(env, result):
                break
    return time.perf_counter() - started, steps, step_s


def agent_loop(
    env: BrowserEnv, suite: MiniWoBSuite, problems: list[Problem]
) -> tuple[float, int, float, int]:
    bridge, agent = AsyncBridge(), ScriptedMiniWoBOracle()
    from evaluation.early_stop import EarlyStopRules

    steps, step_s, wins = 0, 0.0, 0
    started = time.perf_counter()
    for problem in problems:
        spec = TrialSpec(problem, 0, policy_seed=0)
        rules = EarlyStopRules(max_steps=suite.default_max_steps)
        episode = run_episode(env, suite.task(problem.task_id), agent, spec, rules, bridge.run)
        steps += len(episode.steps)
        step_s += sum(s.env_latency_s for s in episode.steps)
        wins += episode.success
    elapsed = time.perf_counter() - started
    bridge.close()
    return elapsed, steps, step_s, wins


def stored_run(tasks: list[str], seeds: int, database_url: str | None, out: Path) -> tuple[float, int, int]:
    url = database_url or f"sqlite:///{out / 'bench.db'}"
    upgrade(url)
    engine = make_engine(url)
    store = EvalStore(session_factory(engine))
    settings = Settings(_env_file=None, database_url=url, output_dir=str(out))
    spec = RunSpec(suite="miniwob", policy=PolicySpec(kind="oracle"), tasks=tasks, seeds_per_task=seeds)
    run_id = create_run(store, settings, spec)
    executor = EpisodeExecutor(settings, store)
    view = store.view(run_id)
    executor.browser()  # launched before the clock starts, as in the other two rows
    started = time.perf_counter()
    for key in view.episode_keys():
        executor.play(view, key)
    elapsed = time.perf_counter() - started
    executor.close()
    run = store.run(run_id)
    engine.dispose()
    return elapsed, run.episodes_done, run.successes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", default=DEFAULT_TASKS)
    parser.add_argument("--seeds", type=int, default=4, help="held-out seeds per task")
    parser.add_argument("--database-url", default=None, help="default: a temporary SQLite file")
    args = parser.parse_args()
    tasks = args.tasks.split(",")
    problems = [Problem(t, s) for t in tasks for s in HELDOUT_SEEDS[: args.seeds]]
    suite = MiniWoBSuite(tuple(tasks))
    with launch_chromium() as running:
        env = BrowserEnv(running.browser, suite.env_config())
        browser_only(env, suite, problems[:2])  # warm the pages' caches and the JIT
        raw_s, raw_steps, raw_step_s = browser_only(env, suite, problems)
        loop_s, loop_steps, loop_step_s, wins = agent_loop(env, suite, problems)
        env.close()
    suite.close()
    with tempfile.TemporaryDirectory() as tmp:  # the executor launches its own browser
        store_s, stored, store_wins = stored_run(tasks, args.seeds, args.database_url, Path(tmp))
    n = len(problems)
    floor = n / raw_s * 60

    def row(name: str, per_min: float, steps: str, success: str) -> str:
        return f"{name:18}{per_min:14.1f}{per_min / floor:12.2f}{steps:>8}{success:>9}"

    print(f"{n} MiniWoB++ episodes ({len(tasks)} tasks x {args.seeds} held-out seeds), scripted oracle")
    print(f"{'':18}{'episodes/min':>14}{'vs browser':>12}{'steps':>8}{'success':>9}")
    print(row("browser only", floor, str(raw_steps), ""))
    print(row("agent loop", n / loop_s * 60, str(loop_steps), f"{wins}/{n}"))
    print(row("stored run", stored / store_s * 60, "", f"{store_wins}/{stored}"))
    print(
        f"browser side: {raw_steps / raw_step_s:.1f} steps/s inside BrowserEnv.step "
        f"({loop_steps / loop_step_s:.1f} in the agent loop); "
        f"per episode {raw_s / n * 1000:.0f} ms of which {raw_step_s / n * 1000:.0f} ms in steps"
    )


if __name__ == "__main__":
    main()
