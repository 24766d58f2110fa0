"""The WebSynthesis domain core: actions, pages, prompts, schemas, settings, LLM backends.

No web framework code lives here: every service and offline stage imports from this package.
"""
