"""The inspector's reads of the job tables: the tree without pages, one node in full, every node in full.

Job-level facts (status, progress, cost) come from the job service's own ``get``, so the page
shows exactly what ``GET /v1/jobs/{id}`` says; only what the REST API has no read for is queried
here.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any, Protocol

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from common.observation import diff_observations, parse_observation
from services.search.inspector.best import best_line, best_valuable
from services.search.inspector.schemas import (
    BestTrajectory,
    CallView,
    ChangedLine,
    InspectorView,
    NodeDetail,
    NodeSummary,
    PageDiff,
    TimelinePoint,
    TrajectoryOutline,
)
from services.search.jobs import JobNotFound, ModelCall, Node, Trajectory
from services.search.schemas import JobDetail

SUMMARY_COLUMNS = tuple(NodeSummary.model_fields)
DETAIL_COLUMNS = tuple(name for name in NodeDetail.model_fields if name not in ("diff", "calls"))
_NODE_COLUMN = {"id": Node.node_index, "parent_id": Node.parent_index}


class Jobs(Protocol):
    """What the inspector needs of the job service."""

    sessions: sessionmaker[Session]

    def get(self, job_id: str) -> JobDetail: ...


def _columns(names: tuple[str, ...]) -> list[Any]:
    return [_NODE_COLUMN[name] if name in _NODE_COLUMN else getattr(Node, name) for name in names]


class InspectorQueries:
    def __init__(self, jobs: Jobs) -> None:
        self.jobs = jobs

    def view(self, job_id: str) -> InspectorView:
        job = self.jobs.get(job_id)  # JobNotFound for an unknown id
        with self.jobs.sessions() as session:
            rows = session.execute(
                select(*_columns(SUMMARY_COLUMNS), Node.created_at)
                .where(Node.job_id == job_id)
                .order_by(Node.node_index)
            ).all()
            outlines = session.execute(
                select(Trajectory.ordinal, Trajectory.kind, Trajectory.node_path, Trajectory.value)
                .where(Trajectory.job_id == job_id)
                .order_by(Trajectory.ordinal)
            ).all()
        nodes = [NodeSummary(**dict(zip(SUMMARY_COLUMNS, row[:-1], strict=True))) for row in rows]
        trajectories = [TrajectoryOutline.model_validate(row._asdict()) for row in outlines]
        return InspectorView(
            job=job,
            nodes=nodes,
            trajectories=trajectories,
            best=best_trajectory(nodes, trajectories),
            timeline=timeline([(row[-1], row.reward_value) for row in rows]),
        )

    def node(self, job_id: str, node_id: int) -> NodeDetail:
        details = self._details(job_id, node_id)
        if node_id not in details:
            raise JobNotFound(f"job {job_id} has no node {node_id}")
        return details[node_id]

    def details(self, job_id: str) -> dict[int, NodeDetail]:
        """Every node in full (what the standalone page inlines)."""
        return self._details(job_id, None)

    def _details(self, job_id: str, node_id: int | None) -> dict[int, NodeDetail]:
        self.jobs.get(job_id)
        with self.jobs.sessions() as session:
            query = select(*_columns(DETAIL_COLUMNS)).where(Node.job_id == job_id)
            calls = select(ModelCall).where(ModelCall.job_id == job_id, ModelCall.node_index.is_not(None))
            if node_id is not None:
                query = query.where(Node.node_index == node_id)
                calls = calls.where(ModelCall.node_index == node_id)
            rows = [dict(zip(DETAIL_COLUMNS, r, strict=True)) for r in session.execute(query)]
            parents = {r["parent_id"] for r in rows} - {r["id"] for r in rows} - {None}
            parent_pages = dict(
                session.execute(
                    select(Node.node_index, Node.observation).where(
                        Node.job_id == job_id, Node.node_index.in_(parents)
                    )
                ).all()
            )
            call_rows = session.scalars(calls.order_by(ModelCall.id)).all()
        pages = {r["id"]: r["observation"] for r in rows} | parent_pages
        by_node: dict[int, list[CallView]] = defaultdict(list)
        for call in call_rows:
            by_node[call.node_index].append(call_view(call))
        return {
            r["id"]: NodeDetail(
                **r,
                diff=page_diff(pages.get(r["parent_id"]), r["observation"], r["parent_id"]),
                calls=by_node.get(r["id"], []),
            )
            for r in sorted(rows, key=lambda r: r["id"])
        }


def call_view(call: ModelCall) -> CallView:
    # a policy call of a node is the one that expanded it; every other call made the node
    purpose = "expanded" if call.role == "policy" else "made"
    return CallView(
        role=call.role,
        iteration=call.iteration,
        outcome=call.outcome,
        prompt_tokens=call.prompt_tokens,
        completion_tokens=call.completion_tokens,
        latency_s=call.latency_s,
        error=call.error,
        purpose=purpose,
    )


def page_diff(parent_page: str | None, page: str, parent_id: int | None) -> PageDiff | None:
    if parent_id is None or parent_page is None or not page:
        return None
    diff = diff_observations(parse_observation(parent_page), parse_observation(page))
    return PageDiff(
        parent_id=parent_id,
        added=[e.id for e in diff.added],
        changed=[ChangedLine(id=after.id, before=before.line) for before, after in diff.changed],
        removed=[e.line for e in diff.removed],
        tabs_changed=diff.tabs_changed,
        summary=diff.to_text(),
    )


def best_trajectory(nodes: list[NodeSummary], trajectories: list[TrajectoryOutline]) -> BestTrajectory:
    valuable = [t.model_dump() for t in trajectories if t.kind == "valuable"]
    best = best_valuable(valuable)
    if best is not None:
        return BestTrajectory(
            source="valuable", ordinal=best["ordinal"], node_path=best["node_path"], value=best["value"]
        )
    line = best_line([n.model_dump() for n in nodes])
    value = line[-1]["value"] if len(line) > 1 else None
    return BestTrajectory(source="tree", ordinal=None, node_path=[n["id"] for n in line], value=value)


def timeline(points: list[tuple[Any, float | None]]) -> list[TimelinePoint]:
    """The best reward value as nodes were stored: one point per improvement, and the last node.

    ``points`` are (created_at, reward_value) in node order. Reward values never change once a
    node is stored, so this is exactly the job's ``best_value`` as it was after each iteration.
    """
    if not points:
        return []
    start = points[0][0]
    best = 0.0
    out: list[TimelinePoint] = []
    for count, (created, value) in enumerate(points, start=1):
        t = max((created - start).total_seconds(), 0.0)
        if value is not None and value > best:
            best = value
            out.append(TimelinePoint(t_s=t, nodes=count, best_value=best))
        elif count == 1 or count == len(points):
            out.append(TimelinePoint(t_s=t, nodes=count, best_value=best))
    return out
