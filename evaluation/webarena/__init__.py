"""WebArena and WebArena-Lite: task configs, their evaluators, and tasks for the evaluation harness.

``config`` reads ``test.raw.json`` / the Lite file and fills the site placeholders from
``settings.webarena``; ``evaluators`` scores an episode (string_match, url_match, program_html)
under VisualAgentBench's Lite rules (default) or WebArena's; ``judge`` is the fuzzy-match LLM
judge; ``helpers`` the ``func:`` checks; ``task`` the ``EvalTask`` / ``EvalSuite`` for the harness.
"""
