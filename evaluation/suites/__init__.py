"""The registry of evaluation suites: a name -> ``"module:factory"``, the factory ``(Settings) -> EvalSuite``.

Factories are imported only when their suite is opened, so a suite's heavy or optional
dependencies (the browser extra, a benchmark's data) load only for runs that use it. A benchmark
adds its suites here with one line each.
"""

from __future__ import annotations

import importlib

from common.settings import Settings
from evaluation.task import EvalSuite

SUITES: dict[str, str] = {
    "miniwob": "evaluation.suites.miniwob:miniwob_suite",
    "example-site": "evaluation.suites.example_site:example_site_suite",
}


class UnknownSuiteError(ValueError):
    """A suite name the registry does not know; the message lists the known ones."""


def suite_names() -> list[str]:
    return sorted(SUITES)


def open_suite(name: str, settings: Settings) -> EvalSuite:
    """Build the named suite; the caller closes it."""
    target = SUITES.get(name)
    if target is None:
        raise UnknownSuiteError(f"unknown suite {name!r}; known suites: {', '.join(suite_names())}")
    module_name, _, factory_name = target.partition(":")
    factory = getattr(importlib.import_module(module_name), factory_name)
    return factory(settings)
