"""The real web in WebArena's format: headless Chromium observed and driven the way WebArena does.

``launch_chromium`` starts Debian's Chromium under Playwright; ``BrowserEnv`` turns its pages into
WebArena observations and runs WebArena actions; ``StaticServer`` serves a directory on loopback
(the example site, MiniWoB++'s tasks); ``browser_env.miniwob`` wraps a MiniWoB++ task as an episode.
"""

from browser_env.allowlist import Allowlist, hosts_of
from browser_env.env import BrowserEnv, EnvConfig, RefusedRequest, Snapshot, StepResult
from browser_env.launch import ChromiumNotFoundError, RunningBrowser, find_chromium, launch_chromium
from browser_env.server import StaticServer

__all__ = [
    "Allowlist",
    "BrowserEnv",
    "ChromiumNotFoundError",
    "EnvConfig",
    "RefusedRequest",
    "RunningBrowser",
    "Snapshot",
    "StaticServer",
    "StepResult",
    "find_chromium",
    "hosts_of",
    "launch_chromium",
]
