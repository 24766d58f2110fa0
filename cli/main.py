"""``websynth``: the single entry point. Each submodule registers the commands of its own area."""

from __future__ import annotations

import typer

from cli import capture, client, collect, dataset, demo, eval_bench, ops, pipeline, serve, train
from cli import eval as eval_cli

app = typer.Typer(
    name="websynth",
    help="WebSynthesis: world-model-guided MCTS that synthesizes web-agent training trajectories.",
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
)
serve_app = typer.Typer(help="Start a service (model services, search API, local OpenAI-compatible server).")
app.add_typer(serve_app, name="serve")
serve.register(serve_app)
ops.register(app, serve_app)
client.register(app)
collect.register(app)
capture.register(app)
dataset.register(app)
train.register(app)
demo.register(app)
eval_cli.register(app)
pipeline.register(app)
eval_bench.register(eval_cli.eval_app)

if __name__ == "__main__":
    app()
