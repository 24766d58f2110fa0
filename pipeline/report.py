"""The pipeline's report: every artifact by name, the comparison table, costs, fidelity, reward agreement.

Written from the stages' records alone (``<run>/stages/*.json``), so it can be rewritten at any
time without touching a model; a stage that has not run yet shows as pending.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipeline.config import PipelineConfig

CONDITION_TITLES = {
    "base": "(a) base model",
    "synthetic": "(b) world-model-synthesized trajectories",
    "real": "(c) real successful episodes",
    "mixed": "(d) (b) + (c), half each",
}


def _pct(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.0f}"


def _num(value: Any, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def _minutes(seconds: float | None) -> str:
    if seconds is None:
        return "–"
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def render(config: PipelineConfig, stages: dict[str, dict[str, Any] | None]) -> str:
    lines = [f"# The closed loop in miniature: `{config.name}`", ""]
    c = config
    co, sy, tr, ev = c.collect, c.synthesis, c.train, c.eval
    lines += [
        f"Base model `{c.base_model}`; MiniWoB++ tasks {', '.join(f'`{t}`' for t in c.tasks)}.",
        f"Collection: train seeds {co.first_seed}–{co.first_seed + co.seeds - 1} per task, "
        f"{co.steps_per_episode} random steps at most per episode, the seeds at every "
        f"{co.holdout_every}th place held out (reward agreement, world-model fidelity). "
        f"Synthesis: train seeds {sy.first_seed}–{sy.first_seed + sy.seeds_per_task - 1} per task, "
        f"{sy.iterations} iterations, depth {sy.max_depth}, W={sy.parallel}, k={sy.k}. "
        f"Training: LoRA r={tr.lora_r}, lr {tr.learning_rate:g}, max length {tr.max_length}, "
        f"steps WM {tr.world_model_steps} / reward {tr.reward_steps} / policy {tr.policy_steps}. "
        f"Evaluation: held-out seeds {ev.seeds_per_task} per task (10000–{10000 + ev.seeds_per_task - 1}), "
        f"{ev.max_steps} steps, constrained actions, {ev.max_tokens} reply tokens.",
        "",
    ]
    if config.teacher is not None:
        textui = stages.get("textui") or {}
        lines += [
            f"TextUI (stage 1 of every policy adapter, {tr.textui_steps} steps): teacher "
            f"`{config.teacher.backend}/{config.teacher.model}`, rows {textui.get('counts', 'pending')}, "
            f"dropped {textui.get('dropped', {})}.",
            "",
        ]
    if config.judge is not None:
        judge = f"{config.judge.backend}/{config.judge.model}"
        lines += [f"Reward: the LLM judge `{judge}` (no reward adapter).", ""]
    lines += _comparison(config, stages)
    lines += _costs(stages)
    lines += _fidelity(stages.get("fidelity"))
    lines += _agreement(stages.get("agreement"))
    lines += _training(stages)
    lines += _artifacts(config, stages)
    return "\n".join(lines).rstrip() + "\n"


def _comparison(config: PipelineConfig, stages: dict[str, dict[str, Any] | None]) -> list[str]:
    lines = ["## Success on held-out seeds (95% Wilson intervals)", ""]
    data = stages.get("policy-data") or {}
    n = data.get("samples_per_condition")
    if n is not None:
        lines += [
            f"Every trained condition has **{n}** training samples (pools: {data.get('pool_sizes')}).",
            "",
        ]
    header = ["task", *(CONDITION_TITLES[c] for c in config.eval.conditions)]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    results = {c: stages.get(f"eval-{c}") for c in config.eval.conditions}
    for task in [*config.tasks, "Overall"]:
        cells = [f"**{task}**" if task == "Overall" else task]
        for condition, result in results.items():
            if result is None:
                reason = (data.get("not_trained") or {}).get(condition)
                cells.append(f"not trained ({reason})" if reason else "pending")
                continue
            row = next((r for r in result["per_task"] if r["task_id"] == task), None)
            if row is None:
                cells.append("–")
                continue
            low, high = row["interval"]
            rate = f"{_pct(row['success_rate'])}% [{_pct(low)}–{_pct(high)}]"
            cells.append(f"{rate} ({row['successes']}/{row['episodes']})")
        lines.append("| " + " | ".join(cells) + " |")
    return [*lines, ""]


def _costs(stages: dict[str, dict[str, Any] | None]) -> list[str]:
    collect, synth = stages.get("collect") or {}, stages.get("synthesize") or {}
    wm, reward = stages.get("world-model") or {}, stages.get("reward") or {}
    data = stages.get("policy-data") or {}
    pools = data.get("pool_sizes") or {}
    cost = synth.get("cost") or {}
    stats = collect.get("stats") or {}
    tokens = (cost.get("prompt_tokens") or 0) + (cost.get("completion_tokens") or 0)
    upstream_s = (wm.get("wall_s") or 0) + (reward.get("wall_s") or 0)
    steps, collect_time = stats.get("steps", "–"), _minutes(collect.get("wall_s"))
    rows = [
        (
            "real transitions + episodes (collection, shared upstream)",
            f"{collect.get('transitions', '–')} transitions, {stats.get('episodes', '–')} episodes",
            "0",
            "0",
            str(steps),
            collect_time,
        ),
        (
            "world model + reward model (training, shared upstream of (b))",
            f"{wm.get('rows', '–')} + {reward.get('rows', '–')} rows",
            "–",
            "–",
            "0",
            _minutes(upstream_s or None),
        ),
        (
            "(b) synthesized (WebMCTS in the world model)",
            str(pools.get("synthetic", "–")),
            f"{cost.get('model_calls', '–')} ({cost.get('model_failures', '–')} failed)",
            f"{tokens:,}",
            f"{synth.get('browser_steps', '–')} (task starts only)",
            _minutes(synth.get("wall_s")),
        ),
        (
            "(c) real successful episodes (filtered from the collection)",
            str(pools.get("real", "–")),
            "0",
            "0",
            f"{steps} (the collection's)",
            f"{collect_time} (the collection's)",
        ),
    ]
    lines = [
        "## Cost of making each dataset",
        "",
        "| dataset | samples in the pool | model calls | tokens | browser steps | wall time |",
        "|---|---|---|---|---|---|",
        *("| " + " | ".join(row) + " |" for row in rows),
        "",
        "(b) also needs the upstream rows: the world model and the reward model learn from the collection.",
        "",
    ]
    jobs = synth.get("jobs") or {}
    if jobs:
        lines += [
            "| job (task:seed) | status | iterations | nodes | valuable | rollback | best value "
            "| model calls | failed calls |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for key, j in jobs.items():
            lines.append(
                f"| {key} | {j['status']} ({j.get('stop_reason') or j.get('error') or ''}) "
                f"| {j.get('iterations')} | "
                f"{j['nodes']} | {j['valuable']} | {j['rollback']} | {_num(j.get('best_value'), 2)} | "
                f"{j['model_calls']} | {j['model_failures']} |"
            )
        lines.append("")
    return lines


def _fidelity(fid: dict[str, Any] | None) -> list[str]:
    lines = ["## World-model fidelity on held-out real transitions", ""]
    if not fid:
        return [*lines, "pending", ""]
    if not fid.get("transitions"):
        return [*lines, fid.get("note", "no transitions"), ""]
    lines += [
        f"{fid['transitions']} transitions of held-out seeds (never trained on).",
        "",
        "| world model | page F1 | change F1 | change recall | URL exact | failed predictions |",
        "|---|---|---|---|---|---|",
    ]
    for name, key in (("trained world model (LoRA)", "trained"), ("copy-the-page floor", "copy_floor")):
        s = fid[key]
        lines.append(
            f"| {name} | {_num(s['page_f1'])} | {_num(s['change_f1'])} | {_num(s['change_recall'])} | "
            f"{_num(s['url_exact'])} | {s['failed']} |"
        )
    return [*lines, ""]


def _agreement(agr: dict[str, Any] | None) -> list[str]:
    lines = ["## Reward model against the real reward (held-out real episodes)", ""]
    if not agr:
        return [*lines, "pending", ""]
    lines += [
        f"{agr['episodes']} held-out episodes; the reward model's score of the last step, 5 read as success.",
        "",
        "| agreement | majority-class rate | true pos. | false pos. | true neg. | false neg. | unparsable |",
        "|---|---|---|---|---|---|---|",
        f"| {_pct(agr['agreement'])}% | {_pct(agr['majority_rate'])}% | {agr['tp']} | {agr['fp']} "
        f"| {agr['tn']} | {agr['fn']} | {agr['failed']} |",
        "",
    ]
    return lines


def _training(stages: dict[str, dict[str, Any] | None]) -> list[str]:
    lines = [
        "## Adapters",
        "",
        "| adapter | train / held-out records | steps | held-out loss before → after |",
        "|---|---|---|---|",
    ]
    named = [("world model", stages.get("world-model")), ("reward model", stages.get("reward"))]
    named += [(f"policy {k.removeprefix('train-')}", v) for k, v in stages.items() if k.startswith("train-")]
    for name, s in named:
        if s and "train_records" in s:  # a judge as the reward trains nothing
            lines.append(
                f"| {name} | {s['train_records']} / {s['eval_records']} | {s['steps']} | "
                f"{_num(s['eval_loss_before'])} → {_num(s['eval_loss_after'])} |"
            )
    return [*lines, ""]


def _artifacts(config: PipelineConfig, stages: dict[str, dict[str, Any] | None]) -> list[str]:
    lines = ["## Artifacts", "", "| stage | artifact |", "|---|---|"]

    def add(stage: str, text: str) -> None:
        lines.append(f"| {stage} | {text} |")

    if (c := stages.get("collect")) is not None:
        add("collect", f"collection run `{c['collection_run']}` ({c['transitions']} rows in `transitions`)")
        add("collect", f"`{c['episodes_file']}`, `{c['transitions_file']}`")
    if (w := stages.get("world-model")) is not None:
        add("world-model", f"dataset `{w['dataset']}` ({w['rows']} rows); adapter `{w['adapter']}`")
    if (t := stages.get("textui")) is not None:
        add("textui", f"`{t['dir']}` ({t['rows']} rows; teacher `{t['teacher']}`)")
    if (r := stages.get("reward")) is not None:
        if r.get("judge"):
            add("reward", f"the LLM judge `{r['judge']}`")
        else:
            add("reward", f"dataset `{r['dataset']}` ({r['rows']} rows); adapter `{r['adapter']}`")
    if (s := stages.get("synthesize")) is not None:
        for key, j in (s.get("jobs") or {}).items():
            add("synthesize", f"search job `{j['id']}` ({key})")
        add("synthesize", f"export `{s['export']}` ({s['export_records']} records)")
    if (d := stages.get("policy-data")) is not None:
        for name, ds in d["datasets"].items():
            add("policy-data", f"{name}: `{ds['path']}` ({ds['samples']} samples)")
    for key, value in stages.items():
        if key.startswith("train-") and value:
            stage1 = value.get("stage1")
            after = f" (after stage 1 {stage1['name']}: {stage1['steps']} steps)" if stage1 else ""
            add(key, f"adapter `{value['adapter']}`{after}")
        if key.startswith("eval-") and value:
            add(key, f"evaluation run `{value['eval_run']}` ({value['episodes']} episodes)")
    return [*lines, ""]


READING_MARK = "<!-- reading: text below this line is kept when the report is rewritten -->"


def write_report(config: PipelineConfig, stages: dict[str, dict[str, Any] | None], path: Path) -> Path:
    """Write the report; a hand-written reading below ``READING_MARK`` in the old file is kept."""
    path.parent.mkdir(parents=True, exist_ok=True)
    kept = ""
    if path.is_file():
        old = path.read_text(encoding="utf-8")
        if READING_MARK in old:
            kept = old.split(READING_MARK, 1)[1]
    tmp = path.with_suffix(".tmp")
    tmp.write_text(render(config, stages) + "\n" + READING_MARK + kept, encoding="utf-8")
    tmp.replace(path)
    return path
