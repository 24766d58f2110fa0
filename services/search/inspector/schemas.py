"""What the inspector page reads: one job's tree without its pages, and one node in full.

The tree API (``/v1/jobs/{id}/tree``) carries every page, which on WebArena sites runs to tens of
kilobytes a node; the page draws from ``NodeSummary`` rows instead and asks for one node's page,
diff and model calls (``NodeDetail``) when it is clicked.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

from services.search.schemas import JobDetail, TreeNode


class NodeSummary(BaseModel):
    """A node as the drawing needs it: structure, value, visits, how it ended."""

    id: int
    parent_id: int | None
    depth: int
    action: str | None
    score: int | None
    reward_value: float | None
    value: float
    visits: int
    terminal: bool
    terminal_reason: str | None
    expanded: bool
    unexpandable_reason: str | None
    page_cache: str | None


class TrajectoryOutline(BaseModel):
    """An extracted trajectory without its chats: which nodes it runs through."""

    ordinal: int
    kind: Literal["valuable", "rollback"]
    node_path: list[int]
    value: float


class BestTrajectory(BaseModel):
    """What ``websynth show`` calls the best trajectory, as nodes (``best.best_trajectory``)."""

    source: Literal["valuable", "tree"] = Field(
        description="valuable: the most valuable extracted trajectory; tree: the tree's best line"
    )
    ordinal: int | None = Field(description="the valuable trajectory's ordinal (source valuable)")
    node_path: list[int]
    value: float | None


class TimelinePoint(BaseModel):
    """The best reward value found by ``t_s`` seconds after the first node, over ``nodes`` nodes."""

    t_s: float
    nodes: int
    best_value: float


class InspectorView(BaseModel):
    job: JobDetail
    nodes: list[NodeSummary]
    trajectories: list[TrajectoryOutline]
    best: BestTrajectory
    timeline: list[TimelinePoint]


class CallView(BaseModel):
    """One model call the node's expansion or creation made (``model_calls`` rows)."""

    role: str
    iteration: int | None
    outcome: str
    prompt_tokens: int
    completion_tokens: int
    latency_s: float
    error: str | None
    purpose: Literal["made", "expanded"] = Field(
        description="made: predicted or scored this node; expanded: proposed this node's children"
    )


class ChangedLine(BaseModel):
    id: str = Field(description="the element's id on this node's page")
    before: str = Field(description="the element's line on the parent's page")


class PageDiff(BaseModel):
    """This node's page against its parent's (``common.observation.diff_observations``)."""

    parent_id: int
    added: list[str] = Field(description="ids of elements new on this page")
    changed: list[ChangedLine]
    removed: list[str] = Field(description="lines of the parent's page that are gone")
    tabs_changed: bool
    summary: str = Field(description="one line per change, as ObservationDiff.to_text")


class NodeDetail(TreeNode):
    diff: PageDiff | None = Field(
        description="null for the root and for a node without a page (a failed prediction)"
    )
    calls: list[CallView]
