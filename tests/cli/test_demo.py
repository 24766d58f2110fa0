"""``websynth demo``: run as a new user would, in a clean folder, and its outputs checked."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app
from common.actions import extract_action
from example_site import load_site
from tests.search_algo.golden import canonical, flatten, load_golden

SITE = load_site()


def run_demo(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    """The demo as a subprocess, without any WEBSYNTH_* variables of the calling environment."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("WEBSYNTH_")}
    return subprocess.run(
        [sys.executable, "-m", "cli.main", "demo", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=240,
        env={**env, "COLUMNS": "200"},
        check=False,
    )


@pytest.fixture(scope="module")
def first_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    cwd = tmp_path_factory.mktemp("clean")
    return cwd, run_demo(cwd)


def depth(node: dict) -> int:
    return 1 + max((depth(c) for c in node["children"]), default=0)


def test_the_demo_writes_a_tree_with_several_levels(first_run) -> None:
    cwd, done = first_run
    assert done.returncode == 0, done.stderr
    tree = json.loads((cwd / "websynth-out" / "tree.json").read_text())
    assert tree["objective"] == SITE.task.intent
    root = tree["root"]
    assert root["observation"] == SITE.page(SITE.task.start_url).text
    assert depth(root) > 2
    assert len(root["children"]) >= 3  # the policy proposes at least three actions per expansion


def test_the_demo_writes_its_tree_as_a_page_that_needs_no_server(first_run) -> None:
    cwd, done = first_run
    page = (cwd / "websynth-out" / "inspector.html").read_text(encoding="utf-8")
    assert "inspector.html" in " ".join(done.stdout.split())
    inlined = re.search(r'<script type="application/json" id="ws-data">(.*?)</script>', page, re.S)
    data = json.loads(inlined[1])
    tree = json.loads((cwd / "websynth-out" / "tree.json").read_text())
    ids = sorted(n["id"] for n in flatten(tree["root"]))
    assert [n["id"] for n in data["view"]["nodes"]] == ids and sorted(map(int, data["details"])) == ids
    assert not re.search(r"<(script|link)[^>]+(src|href)=", page)  # nothing to fetch


def test_the_demo_writes_valid_chat_samples(first_run) -> None:
    cwd, _ = first_run
    records = [json.loads(line) for line in (cwd / "websynth-out" / "sft.jsonl").read_text().splitlines()]
    assert records
    for record in records:
        messages = record["messages"]
        assert [m["role"] for m in messages] == ["system", "user", "assistant"]
        assert all(m["content"].strip() for m in messages)
        assert str(extract_action(messages[-1]["content"])) == record["action"]
    assert {r["kind"] for r in records} == {"valuable", "rollback"}
    assert any(r["action"] == f"stop [{SITE.task.answer}]" for r in records)


def test_the_summary_names_the_files_and_the_numbers(first_run) -> None:
    cwd, done = first_run
    text = done.stdout
    out = (cwd / "websynth-out").resolve()
    for name in ("tree.json", "sft.jsonl", "websynth-demo.db"):
        assert str(out / name) in text
    assert "scripted models" in text
    for label in ("nodes expanded", "page cache:", "tokens:", "trajectories:"):
        assert label in text
    samples = len((cwd / "websynth-out" / "sft.jsonl").read_text().splitlines())
    assert f"({samples} chat samples)" in text
    best = [t.action for t in SITE.shortest_path(SITE.task.start_url, SITE.task.goal_url)]
    listing = "\n".join(f"  {i}. {a}" for i, a in enumerate([*best, f"stop [{SITE.task.answer}]"], start=1))
    assert listing in text
    assert "correct" in text
    cache_hits = int(text.split("page cache:", 1)[1].split("hits")[0])
    assert cache_hits > 0  # branches meet at the same URLs (two links lead to the reviews)
    # the progress bar's last "best" is the summary's best value (issue 12)
    best_value = text.split("best value:", 1)[1].split()[0]
    bar = text.split("summary", 1)[0]
    assert bar.rsplit("best ", 1)[1].split()[0] == best_value, bar[-400:]


def test_the_same_seed_gives_the_same_tree_and_another_seed_another(first_run, tmp_path: Path) -> None:
    cwd, _ = first_run
    again = run_demo(tmp_path, "--out", "again")
    assert again.returncode == 0, again.stderr
    other = run_demo(tmp_path, "--out", "other", "--seed", "1")
    assert other.returncode == 0, other.stderr

    def shape(path: Path) -> list:
        def walk(n: dict) -> list:
            return [n["action"], n["url"], n["score"], [walk(c) for c in n["children"]]]

        return walk(json.loads(path.read_text())["root"])

    first = shape(cwd / "websynth-out" / "tree.json")
    assert shape(tmp_path / "again" / "tree.json") == first
    assert shape(tmp_path / "other" / "tree.json") != first  # the seed reaches the search


def test_the_demo_one_leaf_at_a_time_builds_the_golden_tree(tmp_path: Path) -> None:
    done = run_demo(tmp_path, "--parallel", "1")
    assert done.returncode == 0, done.stderr
    tree = json.loads((tmp_path / "websynth-out" / "tree.json").read_text())
    assert canonical(flatten(tree["root"])) == load_golden()["nodes"]


def invoke(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, ["demo", *args])
    assert "Traceback" not in result.output
    return result.exit_code, " ".join(result.output.split())


def test_a_port_in_use_is_named_with_what_to_do(tmp_path: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        code, text = invoke("--out", str(tmp_path / "out"), "--reward-port", str(port), "--iterations", "1")
    assert code == 2
    assert f"port {port} on 127.0.0.1 is in use" in text and "--reward-port" in text


def test_demo_mistakes_get_clear_messages(tmp_path: Path) -> None:
    a_file = tmp_path / "file"
    a_file.write_text("")
    code, text = invoke("--out", str(a_file))
    assert code == 2 and "is a file" in text
    code, text = invoke("--model-path", str(tmp_path))
    assert code == 2 and "--model-path is for --model smollm2" in text
    code, text = invoke(
        "--model", "smollm2", "--model-path", str(tmp_path / "missing"), "--out", str(tmp_path / "o")
    )
    assert code == 2 and "does not exist" in text and "checkpoint directory" in text
    code, text = invoke("--model", "smollm2", "--model-path", str(tmp_path), "--out", str(tmp_path / "o"))
    assert code == 2 and "has no config.json" in text
    code, text = invoke("--model", "gpt5")
    assert code == 2 and "gpt5" in text


# what the optional extras (local, browser, vllm) bring; `./websynth demo` installs none of them
EXTRAS_ONLY = (
    "torch",
    "transformers",
    "peft",
    "accelerate",
    "gguf",
    "tokenizers",
    "playwright",
    "miniwob",
    "vllm",
)


def test_the_scripted_demo_needs_only_the_core_install(tmp_path: Path) -> None:
    """The README's first command sets up the core package only: nothing optional may be imported."""
    block = "; ".join(f"sys.modules[{name!r}] = None" for name in EXTRAS_ONLY)  # import then fails
    run = "from cli.main import app; app(['demo', '--iterations', '2'], prog_name='websynth')"
    code = f"import sys; {block}; {run}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("WEBSYNTH_")}
    done = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=240,
        env=env,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert (tmp_path / "websynth-out" / "sft.jsonl").is_file()
