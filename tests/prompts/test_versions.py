"""Template versions: one per template, and a version always changes with the text."""

from __future__ import annotations

import dataclasses

import pytest

from common.prompts import PROMPT_VERSIONS, TEMPLATES, PromptTemplate

BUILT_TEMPLATES = {
    "policy",
    "world_model",
    "reward",
    "dense_caption",
    "element_functionality",
    "state_transition",
    "reflection",
    "compare",
}


def test_every_template_has_its_version_listed() -> None:
    assert set(PROMPT_VERSIONS) == set(TEMPLATES) == BUILT_TEMPLATES
    for name, template in TEMPLATES.items():
        assert template.name == name
        assert PROMPT_VERSIONS[name] == template.version
        assert template.version.startswith(f"v{template.revision}-")


def test_versions_are_distinct() -> None:
    assert len(set(PROMPT_VERSIONS.values())) == len(PROMPT_VERSIONS)


@pytest.mark.parametrize("field", ["system", "user"])
def test_any_edit_changes_the_version(field: str) -> None:
    template = TEMPLATES["policy"]
    edited = dataclasses.replace(template, **{field: getattr(template, field) + " "})
    assert edited.version != template.version


def test_editing_a_part_changes_the_version() -> None:
    template = TEMPLATES["policy"]
    parts = dict(template.parts, step=template.parts["step"].replace("ACTION", "ACT"))
    assert dataclasses.replace(template, parts=parts).version != template.version


def test_same_text_same_version() -> None:
    a = PromptTemplate("t", 1, "sys", "user {x}", {"p": "q"})
    b = PromptTemplate("t", 1, "sys", "user {x}", {"p": "q"})
    assert a.version == b.version
    assert dataclasses.replace(a, revision=2).version.startswith("v2-")


def test_templates_cannot_be_changed_in_place() -> None:
    template = TEMPLATES["reward"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        template.system = "x"  # type: ignore[misc]
    with pytest.raises(TypeError):
        template.parts["url_line"] = "x"  # type: ignore[index]
