"""Client messages found unclear by following the README: short job ids, and an empty filtered export.

The progress bar shows the first 8 characters of a job id; ``websynth status`` with those said only
"no job with id" (now a unique start of an id is looked up in the job list). An export whose
--kind/--min-value matched nothing said the jobs "have no trajectories (yet)" although they had
some, and ``--min-value 2`` (values are in [0, 1]) was taken.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from cli.client import CliError, resolve_job_id
from tests.cli.conftest import Api
from tests.cli.test_client import websynth


def test_the_short_job_id_progress_prints_is_accepted(search_api: Api) -> None:
    auth = ["--api", search_api.url, "--token", search_api.token]
    code, text = websynth("submit", "--example", "--iterations", "2", "--follow", "--interval", "0.1", *auth)
    assert code == 0, text
    job_id = text.split("submitted job ", 1)[1].split()[0]
    assert f"job {job_id[:8]}" in text  # what the progress bar printed
    code, text = websynth("show", job_id[:8], *auth)
    assert code == 0, text
    assert f"job {job_id}" in text and "best" in text
    code, text = websynth("status", job_id[:8], *auth)
    assert code == 0 and text.startswith(job_id)
    code, text = websynth("status", "ffffffff-nope", *auth)
    assert (
        code == 1
        and "no job with id 'ffffffff-nope'" in text
        and "nor does any job's id start with it" in text
    )


class FakeJobList:
    """The list endpoint over a fixed set of ids, two per page, as the API pages them."""

    def __init__(self, ids: list[str]) -> None:
        self.ids, self.pages_read = ids, 0

    def json(self, method: str, path: str, what: str, params: dict) -> dict:
        assert (method, path) == ("GET", "/v1/jobs")
        self.pages_read += 1
        start = params["offset"]
        end = start + 2
        return {
            "items": [{"id": i} for i in self.ids[start:end]],
            "next_offset": end if end < len(self.ids) else None,
        }


def test_a_job_id_prefix_resolves_through_every_page_and_an_ambiguous_one_names_the_matches() -> None:
    ids = ["a1b2c3d4-0000", "a1b2ffff-0000", "b0000000-0000", "c0000000-0000", "a1b2c3d4-1111"]
    jobs = FakeJobList(ids)
    assert resolve_job_id(jobs, "b0000") == "b0000000-0000"
    assert jobs.pages_read == 3
    assert resolve_job_id(FakeJobList(ids), "zz") == "zz"  # no match: the API's 404 says so
    with pytest.raises(CliError, match="a1b2c3d4 is the start of 2 job ids") as ambiguous:
        resolve_job_id(FakeJobList(ids), "a1b2c3d4")
    assert "a1b2c3d4-0000, a1b2c3d4-1111" in str(ambiguous.value) and ambiguous.value.code == 2
    full = "12345678-1234-1234-1234-123456789012"
    assert resolve_job_id(FakeJobList([]), full) == full  # a whole id is not looked up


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
