"""The world model's prompt and the two things read back from its reply: the page and its URL.

The reply format is the paper's ("In summary, the next web page observation is ```...```"), plus
a ``URL: ...`` line before that phrase, which our template asks for (the search keys its page
cache on it). Two variations real models produce are accepted as well: a reply without the phrase
whose last fenced block is plainly a page, and the paper's released code's ``<a11y>...</a11y>``
wrapper. A ``URL:`` line copied into the fence after the page (the input shows the URL there) is
moved out of the page and still read as the URL.
"""

from __future__ import annotations

import re
from urllib.parse import urljoin, urlsplit

from common.prompts.template import Message, ReplyParseError
from common.prompts.templates import WORLD_MODEL


class PageParseError(ReplyParseError):
    """The world model's reply holds no predicted page."""


_PHRASE = re.compile(r"in summary,?\s+the\s+next\s+web\s*page\s+observation\s+is", re.IGNORECASE)
_FENCE = "```"
# The paper's prompt tells the world model to end its prediction with this mark; roles stop on it.
WORLD_MODEL_END = "[END]"
_LANG_TAG = re.compile(r"[A-Za-z0-9_+.-]*")
_END = re.compile(r"\s*\[END\]\s*$")
_A11Y = re.compile(r"<a11y>(.*?)(?:</a11y>|$)", re.DOTALL | re.IGNORECASE)
_URL_LINE = re.compile(
    r"^[ \t>*_-]*(?:next\s+|predicted\s+)?(?:page\s+)?url[*_ \t]*[:：][*_ \t]*(?P<value>\S.*?)\s*$",
    re.IGNORECASE | re.MULTILINE,
)
_LOOKS_LIKE_PAGE = re.compile(r"^\s*(?:Tab \d|\[\d+\] )")


def world_model_messages(observation: str, url: str, action: str, objective: str = "") -> list[Message]:
    """The chat asking the world model for the page ``action`` leads to from ``observation``."""
    return WORLD_MODEL.messages(
        objective_block=WORLD_MODEL.part("objective_block", objective=objective) if objective else "",
        observation=observation,
        url_line=WORLD_MODEL.url_line(url),
        action=action,
    )


def world_model_reply(observation: str, url: str = "") -> str:
    """The answer a world model is trained on: ``URL:`` line, the phrase, the fenced page, ``[END]``.

    ``extract_predicted_page`` and ``extract_predicted_url`` read ``observation`` and ``url`` back
    from it unchanged, unless the page itself breaks the format (a ``` inside it, surrounding
    whitespace, a last line that reads as a URL): dataset builders check the round trip.
    """
    url_line = WORLD_MODEL.part("reply_url_line", url=url) if url else ""
    return WORLD_MODEL.part("reply", url_line=url_line, observation=observation)


def _fenced_after(text: str, start: int, finished: bool) -> str | None:
    """The body of the first fenced block at or after ``start``.

    A bare word on the opening line is a language tag, not page text. A block the model stopped
    with ``[END]`` instead of a closing fence still counts, and so does one that runs to the end
    of a ``finished`` reply; in any other reply an unclosed block was cut off mid-page.
    """
    open_at = text.find(_FENCE, start)
    if open_at < 0:
        return None
    body_at = open_at + len(_FENCE)
    first_line_end = text.find("\n", body_at)
    if first_line_end >= 0 and _LANG_TAG.fullmatch(text[body_at:first_line_end].strip()):
        body_at = first_line_end + 1
    close_at = text.find(_FENCE, body_at)
    if close_at < 0:
        end_mark = text.rfind("[END]", body_at)
        if end_mark < 0 and finished:
            end_mark = len(text)
        if end_mark < 0:
            raise PageParseError("the page's ``` block is never closed: the reply was probably cut off")
        return text[body_at:end_mark]
    return text[body_at:close_at]


def _split_page(body: str) -> tuple[str, str | None]:
    """The page without surrounding blank lines, [END] or a trailing ``URL:`` line, and that URL."""
    page = _END.sub("", body.rstrip()).rstrip()
    page = page.lstrip("\r\n ")  # WebArena indents with tabs, never spaces
    lines = page.split("\n")
    url = None
    if len(lines) > 1 and (match := _URL_LINE.fullmatch(lines[-1])):
        url = match.group("value")
        page = "\n".join(lines[:-1]).rstrip()
    return page, url


def _locate_page(reply: str, finished: bool = False) -> tuple[str, str | None, int]:
    """The page body, a URL found inside it, and where in the reply the page begins."""
    for match in reversed(list(_PHRASE.finditer(reply))):
        block = _fenced_after(reply, match.end(), finished)
        if block is not None:
            page, url = _split_page(block)
            return page, url, match.start()
    blocks = re.findall(r"```(?:[A-Za-z0-9_+.-]*\n)?(.*?)```", reply, flags=re.DOTALL)
    for body in reversed(blocks):
        if _LOOKS_LIKE_PAGE.match(body):
            page, url = _split_page(body)
            return page, url, reply.rfind(body)
    if wrapped := _A11Y.search(reply):
        page, url = _split_page(wrapped.group(1))
        return page, url, wrapped.start()
    raise PageParseError(
        'no page: the reply has no "In summary, the next web page observation is" followed by a ``` block'
    )


def extract_predicted_page(reply: str, *, finished: bool = False) -> str:
    """The predicted accessibility-tree text; raises ``PageParseError`` with the reason if absent.

    ``finished``: the backend says the reply ended by itself or on a stop sequence (finish reason
    ``stop``, e.g. ``stop=["[END]"]``), not at the token limit; a page whose fence was never
    closed is then complete rather than cut off.
    """
    page, _, _ = _locate_page(reply, finished)
    if not page.strip():
        raise PageParseError("the predicted page is empty")
    return page


def _clean_url(value: str, base_url: str | None) -> str | None:
    previous = None
    while value != previous:  # markup and punctuation may nest: **`<url>`**.
        previous, value = value, value.strip().strip("*_`'\"<>[]()").rstrip(".,;")
    if not value:
        return None
    if base_url and value.startswith("/"):
        value = urljoin(base_url, value)
    parts = urlsplit(value)
    if value.lower() == "about:blank" or (parts.scheme and parts.netloc and " " not in value):
        return value
    return None


def extract_predicted_url(reply: str, base_url: str | None = None) -> str | None:
    """The URL the world model gave for the next page, or ``None`` when it gave no usable one.

    The last ``URL:`` line before the page wins (the template asks for it there); a ``URL:`` line
    the model put after the page inside the fence is the fallback. A path (``/admin/...``) is
    resolved against ``base_url``, the current page's URL, when given. Placeholders and prose
    ("unknown", "<next url>") give ``None``: callers then derive the URL some other way.
    """
    try:
        _, inner_url, page_start = _locate_page(reply)
    except PageParseError:
        inner_url, page_start = None, len(reply)
    for match in reversed(list(_URL_LINE.finditer(reply, 0, page_start))):
        cleaned = _clean_url(match.group("value"), base_url)
        if cleaned:
            return cleaned
    return _clean_url(inner_url, base_url) if inner_url else None
