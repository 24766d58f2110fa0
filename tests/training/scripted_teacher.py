"""A scripted TextUI teacher: deterministic answers read off the prompt, no model (named as such).

It answers in each kind's required style from what the prompt shows (the page title, the
element's line, the action), records whether it was shown a screenshot, and gives a wrong-style
answer for elements of role ``tab`` so that the builders' answer checks have something to drop.
"""

from __future__ import annotations

import re

from common.llm.base import image_count, message_text

_TITLE = re.compile(r"Tab \d+ \(current\): ([^\n|]*)")
_ELEMENT = re.compile(r"the element \[(\d+)\]")

calls: list[dict] = []


def textui_teacher(messages, *, n, seed, temperature):
    user = message_text(messages[-1])
    calls.append({"images": image_count(messages), "user": user})
    titles = _TITLE.findall(user)
    title = titles[0].strip() if titles else "an untitled page"
    if "NEXT OBSERVATION" in user:
        after = titles[-1].strip() if len(titles) > 1 else title
        changes = user.count("\n+ ") + user.count("\n- ") + user.count("\n~ ")
        reply = (
            f"Let's think step-by-step. The interaction acts on the page '{title}' and changes "
            f"{changes} elements. In summary, the webpage now displays '{after}'."
        )
    elif match := _ELEMENT.search(user):
        element_id = match.group(1)
        line = re.search(rf"\[{element_id}\] (\S+) ('[^\n]*'|\"[^\n]*\")", user)
        role, name = (line.group(1), line.group(2)) if line else ("element", "''")
        if role == "tab":
            reply = f"Let's think step-by-step. The {role} {name} switches what the page shows."  # no phrase
        else:
            reply = (
                f"Let's think step-by-step. [{element_id}] is a {role} named {name}. The functionality "
                f"of this element is to let the user use {name} on '{title}'."
            )
    else:
        reply = f"Let's think step-by-step. The page '{title}' has {user.count(chr(10))} lines of layout."
    return [reply] * n
