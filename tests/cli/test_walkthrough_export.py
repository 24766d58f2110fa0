"""Client messages found unclear by following the README: short job ids, and an empty filtered export.

The progress bar shows the first 8 characters of a job id; ``websynth status`` with those said only
"no job with id". An export whose --kind/--min-value matched nothing said the jobs "have no
trajectories (yet)" although they had some, and ``--min-value 2`` (values are in [0, 1]) was taken.
"""

from __future__ import annotations

from pathlib import Path

from tests.cli.conftest import Api
from tests.cli.test_client import websynth


def test_a_short_job_id_is_refused_with_a_hint_to_give_the_whole_id(search_api: Api) -> None:
    auth = ["--api", search_api.url, "--token", search_api.token]
    code, text = websynth("submit", "--example", "--iterations", "2", "--follow", "--interval", "0.1", *auth)
    assert code == 0, text
    job_id = text.split("submitted job ", 1)[1].split()[0]
    code, text = websynth("status", job_id[:8], *auth)
    assert code == 1
    assert f"no job with id '{job_id[:8]}'" in text and "whole id that `websynth submit` printed" in text


def test_an_empty_export_names_the_filters_it_applied(search_api: Api, tmp_path: Path) -> None:
    auth = ["--api", search_api.url, "--token", search_api.token]
    out = tmp_path / "sft.jsonl"
    code, text = websynth("export", "-o", str(out), *auth)
    assert code == 0 and "no samples: the jobs have no trajectories (yet)" in text
    code, text = websynth("export", "-o", str(out), "--kind", "valuable", "--min-value", "0.5", *auth)
    assert code == 0 and "no samples: no trajectory passes --kind valuable --min-value 0.5" in text
    assert out.read_text() == ""


def test_a_min_value_outside_0_to_1_is_refused(tmp_path: Path) -> None:
    code, text = websynth("export", "-o", str(tmp_path / "sft.jsonl"), "--min-value", "2")
    assert code == 2 and "--min-value" in text and "less than or equal to 1" in text
