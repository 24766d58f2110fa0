"""The versioned prompt template object and the errors the reply parsers raise.

A template's ``version`` is derived from its text as well as its revision number, so a trajectory
or an SFT sample that records the version it was built with can never silently refer to different
wording: any edit of the text changes the version even if nobody bumps the revision.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

Message = dict[str, str]


class ReplyParseError(ValueError):
    """A model reply that does not have the shape its prompt asked for; the message says why."""


@dataclass(frozen=True)
class PromptTemplate:
    """One prompt: the system text, the user text with ``str.format`` fields, and named sub-parts.

    ``parts`` hold the smaller format strings the builders assemble into the user text (one
    trajectory step, the optional ``URL:`` line, ...), so every word a model reads lives here.
    """

    name: str
    revision: int
    system: str
    user: str
    parts: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "parts", MappingProxyType(dict(self.parts)))

    @property
    def version(self) -> str:
        """``v<revision>-<first 8 hex digits of the sha256 of all the text>``."""
        digest = hashlib.sha256()
        for piece in (self.name, self.system, self.user, *sorted(self.parts.items())):
            text = piece if isinstance(piece, str) else "\0".join(piece)
            digest.update(text.encode())
            digest.update(b"\x1e")
        return f"v{self.revision}-{digest.hexdigest()[:8]}"

    def part(self, key: str, **fields: object) -> str:
        return self.parts[key].format(**fields)

    def url_line(self, url: str) -> str:
        """The ``URL: ...`` line, or nothing when the URL is unknown (an empty one would mislead)."""
        return self.part("url_line", url=url) if url else ""

    def messages(self, **fields: object) -> list[Message]:
        """The chat: this template's system text, then the user text filled with ``fields``."""
        return [
            {"role": "system", "content": self.system},
            {"role": "user", "content": self.user.format(**fields)},
        ]
