"""The report of a run: a markdown file and two PNG plots, from the stored episodes alone.

``report.md`` holds the run (suite, split, policy, adapter, trials, temperature, step budget and
early-stop thresholds), the per-task table in the manner of the paper's Table 1 (episodes,
success rate with its 95% Wilson interval, Pass@1 and Pass@k, errored episodes, mean steps), the
Pass@k curve and how episodes ended. ``success_by_task.png`` plots each task's success rate with
its interval; ``pass_at_k.png`` plots overall Pass@k against k (one point when a run has one
trial per problem). Plots use matplotlib's Agg backend (no display needed).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from common.db import EvalRun
from evaluation.metrics import OVERALL, Outcome, Row, pass_at_curve, per_task_table
from evaluation.store import EvalStore


@dataclass(frozen=True)
class ReportFiles:
    markdown: Path
    success_plot: Path
    pass_at_k_plot: Path


def pct(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.1f}"


def table_lines(rows: list[Row], ks: list[int]) -> list[str]:
    head = [
        "task",
        "episodes",
        "success %",
        "95% CI (Wilson)",
        *(f"Pass@{k} %" for k in ks),
        "errors",
        "steps",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        low, high = row.interval
        name = f"**{row.task_id}**" if row.task_id == OVERALL else row.task_id
        cells = [
            name,
            str(row.episodes),
            pct(row.success_rate),
            f"{pct(low)}–{pct(high)}",
            *(pct(row.pass_at.get(k)) for k in ks),
            str(row.errors),
            f"{row.mean_steps:.1f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _run_lines(run: EvalRun) -> list[str]:
    config = run.config or {}
    temperature = "the policy's default" if run.temperature is None else f"{run.temperature:g}"
    return [
        f"- run: `{run.id}` ({run.status}, {run.episodes_done}/{run.episodes_total} episodes, {run.mode})",
        f"- suite: {run.suite}, split {run.split}, {len(run.problems)} problems x {run.trials} trials",
        f"- policy: {run.model}" + (f", adapter {run.adapter}" if run.adapter else ""),
        f"- sampling: temperature {temperature}, run seed {run.seed}",
        f"- step budget {run.max_steps}; early stop after {config.get('parsing_failure_threshold')} "
        f"steps without a valid action or the same action {config.get('repeating_action_threshold')} times",
        f"- created {run.created_at:%Y-%m-%d %H:%M:%S} UTC"
        + (f", finished {run.finished_at:%Y-%m-%d %H:%M:%S} UTC" if run.finished_at else ""),
    ]


def plot_success(rows: list[Row], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r.task_id for r in rows]
    rates = [100 * r.success_rate for r in rows]
    lows = [100 * (r.success_rate - r.interval[0]) for r in rows]
    highs = [100 * (r.interval[1] - r.success_rate) for r in rows]
    fig, ax = plt.subplots(figsize=(8, max(2.5, 0.32 * len(rows) + 1)))
    colours = ["#444444" if n == OVERALL else "#4878a8" for n in names]
    ax.barh(names, rates, xerr=[lows, highs], color=colours, capsize=3)
    ax.invert_yaxis()
    ax.set_xlim(0, 100)
    ax.set_xlabel("success rate (%), 95% Wilson interval")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_pass_at_k(curve: list[tuple[int, float]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    if curve:
        ks, values = zip(*curve, strict=True)
        ax.plot(ks, [100 * v for v in values], marker="o")
        ax.set_xticks(list(ks))
    ax.set_ylim(0, 100)
    ax.set_xlabel("k (trials)")
    ax.set_ylabel("Pass@k (%)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def stop_reasons(store: EvalStore, run_id: str) -> Counter[str]:
    return Counter(e.stop_reason for e in store.episodes(run_id))


def write_report(store: EvalStore, run_id: str, out_dir: Path) -> ReportFiles:
    run = store.run(run_id)
    outcomes: list[Outcome] = store.outcomes(run_id)
    ks = [k for k in (run.config or {}).get("ks", [1, 3]) if k <= run.trials] or [1]
    rows = per_task_table(outcomes, ks)
    curve = pass_at_curve(outcomes, run.trials)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = ReportFiles(out_dir / "report.md", out_dir / "success_by_task.png", out_dir / "pass_at_k.png")
    title = f"{run.suite} {run.split}: {run.model}"
    plot_success(rows, files.success_plot, title)
    plot_pass_at_k(curve, files.pass_at_k_plot, title)
    reasons = stop_reasons(store, run_id)
    lines = [
        f"# Evaluation: {title}",
        "",
        *_run_lines(run),
        "",
        "## Success by task",
        "",
        "Success is the task's own verdict (MiniWoB++: raw reward == 1). Pass@k is the unbiased "
        "estimator 1 - C(n-c, k)/C(n, k) over each problem's n trials (with n == k: any of the k "
        "trials passed), averaged over problems; errored episodes count as failures.",
        "",
        *table_lines(rows, ks),
        "",
        "![success by task](success_by_task.png)",
        "",
        "## Pass@k against k",
        "",
        " | ".join(f"Pass@{k}: {pct(v)}%" for k, v in curve) or "no complete trials yet",
        "",
        "![Pass@k](pass_at_k.png)",
        "",
        "## How episodes ended",
        "",
        *(f"- {reason}: {count}" for reason, count in reasons.most_common()),
        "",
    ]
    tmp = files.markdown.with_suffix(".md.tmp")
    tmp.write_text("\n".join(lines), encoding="utf-8")
    tmp.replace(files.markdown)
    return files
