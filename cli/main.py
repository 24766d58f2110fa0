"""``websynth``: the single entry point. Each submodule registers the commands of its own area."""

from __future__ import annotations

import typer

from cli import capture, client, collect, demo, eval_bench, ops, serve

app = typer.Typer(
    name="websynth",
    help="WebSynthesis: world-model-guided MCTS that synthesizes web-agent training trajectories.",
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
)
serve_app = typer.Typer(help="Start a service (model services, search API, local OpenAI-compatible server).")
app.add_typer(serve_app, name="serve")
# Temporary: the `eval` group belongs to cli/eval.py (the evaluation harness's commands); until it
# is on main, the fidelity and baseline commands register into this one. On merge, call
# eval_bench.register(...) with that module's sub-app instead and drop these lines.
eval_app = typer.Typer(help="Evaluate: world-model fidelity, equal-budget synthesis baselines.")
app.add_typer(eval_app, name="eval")
eval_bench.register(eval_app)

serve.register(serve_app)
ops.register(app, serve_app)
client.register(app)
collect.register(app)
capture.register(app)
demo.register(app)

if __name__ == "__main__":
    app()
