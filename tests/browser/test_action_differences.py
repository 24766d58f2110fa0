"""Action differences from WebArena that no other test declares (docs/architecture.md, browser).

- The click point. WebArena clicks the centre of the element's ``getBoundingClientRect()``; for a
  link wrapped over two lines that box spans both lines, and its centre lies on the text beside
  the link, so the click misses it. Our environment clicks the centre of the element's first
  box (``DOM.getContentQuads``), which is on the link.
- Text. WebArena turns the text of ``type`` into ids of its fixed character set
  (``browser_env/actions.py:_keys2ids``: code points 32-127 and 129-999 and its special keys), so
  an action whose text holds anything else (a tab, a curly apostrophe, a euro sign, an em dash,
  CJK, emoji) fails to parse there and is never typed. Our grammar takes any one-line text and
  the environment types it (Playwright's ``keyboard.type``).
"""

from __future__ import annotations

import pytest

from browser_env import StaticServer
from common.actions import parse_action
from tests.browser.conftest import CheckedEnv
from tests.helpers.libwebarena import upstream

pytestmark = pytest.mark.browser


def test_a_wrapped_link_is_clicked_where_webarena_would_miss_it(
    env: CheckedEnv, pages_server: StaticServer
) -> None:
    snap = env.reset(pages_server.url("wrapped.html"))
    # WebArena's click point: the centre of the link's bounding client rect
    hit = env.page.evaluate(
        """() => {
        const r = document.getElementById('wrapped').getBoundingClientRect();
        const fragments = document.getElementById('wrapped').getClientRects().length;
        const at = document.elementFromPoint(r.x + r.width / 2, r.y + r.height / 2);
        return [fragments, at.id || at.tagName];
    }"""
    )
    assert hit == [2, "P"]  # two line boxes; the union's centre is on the paragraph, not the link
    link = next(e for e in snap.observation.elements if e.role == "link")
    result = env.step(f"click [{link.id}]")
    assert result.ok and env.page.url.endswith("#clicked")


def test_text_outside_webarenas_charset_is_typed_though_webarena_cannot(
    env: CheckedEnv, pages_server: StaticServer
) -> None:
    snap = env.reset(pages_server.url("wrapped.html"))
    box = next(e for e in snap.observation.elements if e.role == "textbox")
    text = "it\u2019s 5\u20ac \u2014 \u4f60\u597d \U0001f600"  # curly quote, euro, em dash, CJK, emoji
    action = f"type [{box.id}] [{text}] [0]"
    with pytest.raises(KeyError):  # its _keys2ids has no id for the curly quote: not ActionParsingError,
        upstream("browser_env").create_id_based_action(action)  # so run.py ends the task unhandled
    assert parse_action(action).text == text
    result = env.step(action)
    assert result.ok
    assert env.page.evaluate("() => document.querySelector('input').value") == text
