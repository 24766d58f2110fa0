"""Import WebArena's own code (the ``libwebarena`` package) for side-by-side conformance tests.

Its ``browser_env.env_config`` asserts at import time that the seven site URLs are set in the
environment. The tests never reach those sites: unset ones get a loopback address that nothing
listens on (the discard port) before the import. A test that needs upstream to reach a local
stand-in patches the module global instead (``helper_functions.SHOPPING``), which upstream's
helpers read at call time.
"""

from __future__ import annotations

import importlib
import os
from types import ModuleType

SITE_VARIABLES = ("REDDIT", "SHOPPING", "SHOPPING_ADMIN", "GITLAB", "WIKIPEDIA", "MAP", "HOMEPAGE")
UNREACHABLE = "http://127.0.0.1:9"


def upstream(module: str) -> ModuleType:
    """``webarena.<module>`` from libwebarena, importable offline.

    The variables set for the import are removed again: upstream reads them once, and this
    project's own code (``websynth capture``, settings.webarena) reads the same names.
    """
    added = [name for name in SITE_VARIABLES if name not in os.environ]
    for name in added:
        os.environ[name] = UNREACHABLE
    try:
        return importlib.import_module(f"webarena.{module}")
    finally:
        for name in added:
            del os.environ[name]
