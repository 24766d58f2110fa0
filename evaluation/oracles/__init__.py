"""Scripted agents: the oracles that give each suite its ceiling, and scripted policies for tests.

Named by dotted path and imported when used; ``SUITE_ORACLES`` names each suite's oracle
(``--policy oracle`` in the CLI).
"""

from __future__ import annotations

import importlib

from evaluation.agents import Agent

SCRIPTED_AGENTS: dict[str, str] = {
    "miniwob-oracle": "evaluation.oracles.miniwob:ScriptedMiniWoBOracle",
    "example-site-oracle": "evaluation.oracles.example_site:ScriptedExampleSiteOracle",
    "example-site-wrong": "evaluation.oracles.example_site:ScriptedExampleSiteWrongPolicy",
}
SUITE_ORACLES: dict[str, str] = {"miniwob": "miniwob-oracle", "example-site": "example-site-oracle"}


def scripted_agent(name: str) -> Agent:
    target = SCRIPTED_AGENTS.get(name)
    if target is None:
        raise ValueError(f"unknown scripted agent {name!r}; known: {', '.join(sorted(SCRIPTED_AGENTS))}")
    module, _, cls = target.partition(":")
    return getattr(importlib.import_module(module), cls)()


def suite_oracle(suite: str) -> Agent:
    name = SUITE_ORACLES.get(suite)
    if name is None:
        raise ValueError(
            f"the {suite} suite has no scripted oracle; suites with one: {', '.join(SUITE_ORACLES)}"
        )
    return scripted_agent(name)
