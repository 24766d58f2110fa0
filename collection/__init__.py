"""Random-exploration transition collection (paper, section 3.1 Stage 1) and its JSONL export.

``collect(env, store, config)`` explores from start URLs in a :class:`browser_env.BrowserEnv` and
stores each (page, action, next page) triple through ``TransitionStore``; duplicates only raise
``seen_count``. ``TransitionStore.export_jsonl`` and ``load_jsonl`` write and re-read the
versioned JSONL format documented in docs/architecture.md.
"""

from collection.collector import CollectConfig, CollectStats, StepEvent, collect
from collection.explore import ActionWeights, choose_action, page_words
from collection.records import (
    SCHEMA,
    TransitionFileError,
    TransitionRecord,
    content_hash,
    iter_jsonl,
    load_jsonl,
    write_jsonl,
)
from collection.store import TransitionStore

__all__ = [
    "SCHEMA",
    "ActionWeights",
    "CollectConfig",
    "CollectStats",
    "StepEvent",
    "TransitionFileError",
    "TransitionRecord",
    "TransitionStore",
    "choose_action",
    "collect",
    "content_hash",
    "iter_jsonl",
    "load_jsonl",
    "page_words",
    "write_jsonl",
]
