"""Valuable and rollback trajectories (paper section 3.3) from a (pruned) search tree.

Valuable: a DFS finds the nodes whose value reaches ``trajectory_threshold`` and that have no
such node below them (the deepest valuable point of each branch); each is traced back to the
root, and every step of that path is one training sample.

A valuable trajectory is *finished* when its last step is a ``stop``: a policy trained on paths
that walk to the answer page and end there learns never to give the answer. Where the target's
own action is not a ``stop`` (the search reached the answer page but did not expand it, or the
target is a goal leaf, which the search does not expand), the policy is asked once on the
target's page (``closing_step``: one ``propose`` call with the job's k) and the first ``stop``
candidate with an answer (not "N/A") becomes the trajectory's closing step (a sample like any
other). Without one (no proposer, the knob off, no such ``stop`` among the candidates, a failed
call) the trajectory is kept but marked unfinished, and the export leaves it out unless asked.

Rollback: for each step C of a valuable path, with parent P, every *failed* sibling S of C gives
the trajectory root..P -> S -> (reflection, ``go_back``) -> P -> C -> ... -> target. Its training
samples start at S: the go_back turn (written from an LLM reflection), then the valuable steps
from P on, each with the detour in its history. The prefix root..P is the valuable trajectory's
and is not repeated.

A sibling S is failed when the search has evidence against it: it was scored (a failed model
call says nothing about the action), it is not a ``stop`` (there is no going back from stopping),
it leads to no valuable node, and either its value is below ``failure_threshold`` or it is a dead
end (max depth, or unexpandable) whose value stays below ``trajectory_threshold``.

A rollback also needs ``go_back`` at S to land on P, as WebArena's ``go_back`` (the browser's
history back) would: S must be a navigation from P. A scroll, hover, text typed without Enter, a
menu opened or a tab switched in place (S keeps P's URL, see the URL cache decision), a
``go_back`` of its own or a tab action adds no history entry for P, so going back from there
leaves P's site altogether; such a sample would teach the policy that go_back undoes it. Nor
does a sibling that reached C's own state (the same URL, or the same page: two links to one
product) give a rollback beside C: there was nothing wrong to go back from.
"""

from __future__ import annotations

import asyncio
import itertools
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

from common.actions import ActionParseError, ActionType, parse_action
from common.cache import normalise_url
from common.job_spec import JobSpec
from common.schemas import HistoryStep, ReflectionRequest, ReflectionResponse, Usage
from services.search.mcts.interfaces import NodeState, Proposer
from services.search.mcts.tree import Node, TerminalReason, Tree
from services.search.trajectories.compare import Comparer
from services.search.trajectories.prune import PruneResult, prune
from services.seeds import closing_seed, reflection_seed

GO_BACK = ActionType.GO_BACK.value
# Actions after which the browser's history back does not return to the page they were taken on.
_NOT_NAVIGATIONS = frozenset(
    {
        ActionType.SCROLL,
        ActionType.HOVER,
        ActionType.GO_BACK,
        ActionType.GO_FORWARD,
        ActionType.NEW_TAB,
        ActionType.TAB_FOCUS,
        ActionType.CLOSE_TAB,
        ActionType.STOP,
    }
)


@runtime_checkable
class Reflector(Protocol):
    """Writes the rollback reflection (the reward judge's ``reflect`` verb)."""

    async def reflect(self, req: ReflectionRequest) -> ReflectionResponse: ...


@dataclass(frozen=True)
class ExtractionConfig:
    """The knobs extraction reads: a view of the job spec (defaults and bounds live there)."""

    trajectory_threshold: float
    failure_threshold: float  # a scored sibling below this is a failure
    concurrency: int  # reflections (and closing-step calls) in flight at once
    seed: int  # see services.seeds.reflection_seed and closing_seed
    closing_step: bool = True  # ask the policy for a closing stop (see the module docstring)
    k: int = 3  # candidates asked for in that call

    @classmethod
    def of(cls, spec: JobSpec) -> ExtractionConfig:
        return cls(
            spec.trajectory_threshold,
            spec.failure_threshold,
            spec.reflection_concurrency,
            spec.seed,
            closing_step=spec.closing_step,
            k=spec.k,
        )


@dataclass
class TrajectoryStep:
    """One training sample: the agent on ``node_id``'s page, with this history, should do this."""

    node_id: int
    observation: str
    url: str
    history: list[HistoryStep]
    reasoning: str
    action: str


@dataclass
class Trajectory:
    kind: Literal["valuable", "rollback"]
    node_path: list[int]  # rollback: root..P, S, P, C, ..., target (P appears twice)
    steps: list[TrajectoryStep]
    value: float  # the target's value
    failed_node: int | None = None
    reflection: str | None = None
    closing: TrajectoryStep | None = None  # the policy's closing stop on the target's page, if asked

    @property
    def finished(self) -> bool:
        """Whether the trajectory ends in ``stop`` (its own or a closing step's)."""
        return bool(self.steps) and is_stop(self.steps[-1].action)


@dataclass
class ExtractionResult:
    pruned: PruneResult
    valuable: list[Trajectory]
    rollback: list[Trajectory]
    errors: list[str] = field(default_factory=list)
    usage: Usage = field(default_factory=Usage)
    closed: int = 0  # valuable trajectories that got a closing step

    @property
    def merges(self) -> int:
        """Nodes pruning merged into another (see ``prune``)."""
        return len(self.pruned.merged)

    @property
    def unfinished(self) -> int:
        return sum(1 for t in self.trajectories if not t.finished)

    @property
    def trajectories(self) -> list[Trajectory]:
        return [*self.valuable, *self.rollback]


def is_stop(action: str) -> bool:
    try:
        return parse_action(action).type is ActionType.STOP
    except ActionParseError:
        return False


def is_answer(action: str) -> bool:
    """A ``stop`` that gives an answer: "N/A" says the task is impossible, which a closing step on a
    page the judge scored as (nearly) complete must not teach; the search's own ``stop [N/A]``
    nodes are scored like any other and end trajectories by their value."""
    try:
        parsed = parse_action(action)
    except ActionParseError:
        return False
    return parsed.type is ActionType.STOP and (parsed.text or "").strip().upper() != "N/A"


def _step(parent: Node, child: Node, history: list[HistoryStep]) -> TrajectoryStep:
    return TrajectoryStep(
        parent.id, parent.observation, parent.url, history, child.reasoning, child.action or ""
    )


def valuable_targets(tree: Tree, threshold: float) -> list[Node]:
    """Deepest nodes at or above ``threshold`` on each branch, in DFS (pre-)order."""
    targets: list[Node] = []

    def visit(node: Node) -> bool:
        below = False
        for child in tree.children(node.id):
            if not child.failed:
                below = visit(child) or below
        if below:
            return True
        if node.parent_id is not None and node.value >= threshold:
            targets.append(node)
            return True
        return False

    visit(tree.root)
    order = {n.id: i for i, n in enumerate(_preorder(tree))}
    return sorted(targets, key=lambda n: order[n.id])


def _preorder(tree: Tree) -> list[Node]:
    out, stack = [], [tree.root]
    while stack:
        node = stack.pop()
        out.append(node)
        stack.extend(reversed(tree.children(node.id)))
    return out


def valuable_trajectories(tree: Tree, threshold: float) -> list[Trajectory]:
    out = []
    for target in valuable_targets(tree, threshold):
        path = tree.path(target.id)
        steps = [_step(p, c, tree.history(p.id)) for p, c in itertools.pairwise(path)]
        out.append(Trajectory("valuable", [n.id for n in path], steps, target.value))
    return out


def is_failed(node: Node, config: ExtractionConfig) -> bool:
    """Whether ``node`` is a failed sibling (see the module docstring)."""
    if node.failed or node.reward_value is None or not node.observation:
        return False
    if node.terminal_reason in (TerminalReason.STOP, TerminalReason.GOAL):
        return False
    if node.value < config.failure_threshold:
        return True
    dead_end = node.terminal_reason == TerminalReason.MAX_DEPTH or node.unexpandable_reason is not None
    return dead_end and node.value < config.trajectory_threshold


def go_back_returns(parent: Node, node: Node) -> bool:
    """Whether ``go_back`` on ``node``'s page leads back to ``parent``'s (see the module docstring).

    With both URLs known the URL must change (normalised, so a derived ``#ws-`` key counts as the
    same page); without them the action kind decides.
    """
    try:
        action = parse_action(node.action or "")
    except ActionParseError:
        return False
    if action.type in _NOT_NAVIGATIONS or (action.type is ActionType.TYPE and not action.press_enter):
        return False
    if not (parent.url and node.url):
        return True
    try:
        return normalise_url(parent.url) != normalise_url(node.url)
    except ValueError:
        return parent.url != node.url


def same_state(a: Node, b: Node) -> bool:
    """Whether two siblings reached one state (one URL, or the very same page): going back from
    one of them to take the other teaches nothing but a detour."""
    if a.observation == b.observation:
        return True
    if not (a.url and b.url):
        return False
    try:
        return normalise_url(a.url) == normalise_url(b.url)
    except ValueError:
        return a.url == b.url


def reflection_request(tree: Tree, failed: Node, config: ExtractionConfig) -> ReflectionRequest:
    parent = tree[failed.parent_id]  # type: ignore[index]
    return ReflectionRequest(
        objective=tree.objective,
        trajectory=tree.history(parent.id),
        parent_observation=parent.observation,
        parent_url=parent.url,
        failed_action=failed.action or "",
        failed_reasoning=failed.reasoning,
        failed_observation=failed.observation,
        failed_url=failed.url,
        seed=reflection_seed(config.seed, failed.id),
    )


def rollback_pairs(tree: Tree, valuable: list[Trajectory], config: ExtractionConfig):
    """(S, trajectory, index of C in its path) for each distinct (S, C), first trajectory first."""
    on_paths = {nid for t in valuable for nid in t.node_path}
    seen: set[tuple[int, int]] = set()
    pairs: list[tuple[Node, Trajectory, int]] = []
    for traj in valuable:
        for i in range(1, len(traj.node_path)):
            parent, correct = traj.node_path[i - 1], traj.node_path[i]
            for sibling in tree.children(parent):
                if sibling.id == correct or sibling.id in on_paths or not is_failed(sibling, config):
                    continue
                if not go_back_returns(tree[parent], sibling) or same_state(sibling, tree[correct]):
                    continue
                if (sibling.id, correct) not in seen:
                    seen.add((sibling.id, correct))
                    pairs.append((sibling, traj, i))
    return pairs


def rollback_trajectory(tree: Tree, failed: Node, traj: Trajectory, i: int, reflection: str) -> Trajectory:
    """root..P -> S -> go_back -> P -> C -> ... -> target, training samples from S on."""
    path = [tree[n] for n in traj.node_path]
    parent = path[i - 1]
    before = tree.history(parent.id)
    to_failed = HistoryStep(
        observation=parent.observation, url=parent.url, reasoning=failed.reasoning, action=failed.action or ""
    )
    back = HistoryStep(observation=failed.observation, url=failed.url, reasoning=reflection, action=GO_BACK)
    steps = [
        TrajectoryStep(failed.id, failed.observation, failed.url, [*before, to_failed], reflection, GO_BACK)
    ]
    detour = [*before, to_failed, back]
    for j in range(i, len(path)):
        since_parent = tree.history(path[j - 1].id)[len(before) :]
        steps.append(_step(path[j - 1], path[j], [*detour, *since_parent]))
    if traj.closing is not None:
        target = path[-1]
        since_parent = tree.history(target.id)[len(before) :]
        closing = traj.closing
        steps.append(
            TrajectoryStep(
                target.id,
                target.observation,
                target.url,
                [*detour, *since_parent],
                closing.reasoning,
                closing.action,
            )
        )
    node_path = [*traj.node_path[:i], failed.id, parent.id, *traj.node_path[i:]]
    return Trajectory(
        "rollback",
        node_path,
        steps,
        traj.value,
        failed_node=failed.id,
        reflection=reflection,
        closing=traj.closing,
    )


async def close_trajectories(
    tree: Tree, valuable: list[Trajectory], proposer: Proposer, config: ExtractionConfig
) -> tuple[int, list[str], Usage]:
    """Give each unfinished valuable trajectory its closing ``stop`` where the policy offers one
    (one ``propose`` call on the target's page); returns (closed, errors, usage)."""
    gate = asyncio.Semaphore(max(1, config.concurrency))
    errors: list[str] = []
    usage = Usage()

    async def close(traj: Trajectory) -> bool:
        nonlocal usage
        target = tree[traj.node_path[-1]]
        history = tree.history(target.id)
        state = NodeState(
            objective=tree.objective,
            observation=target.observation,
            url=target.url,
            history=history,
            k=config.k,
            seed=closing_seed(config.seed, target.id),
            node_id=target.id,
        )
        async with gate:
            try:
                proposal = await proposer.propose(state)
            except Exception as exc:
                errors.append(f"closing step for node {target.id} failed: {type(exc).__name__}: {exc}")
                usage = usage + (getattr(exc, "usage", None) or Usage())
                return False
        usage = usage + proposal.usage
        stop = next((c for c in proposal.candidates if is_answer(c.action)), None)
        if stop is None:
            return False
        traj.closing = TrajectoryStep(
            target.id, target.observation, target.url, history, stop.reasoning, stop.action
        )
        traj.steps.append(traj.closing)
        return True

    open_ones = [t for t in valuable if not t.finished and tree[t.node_path[-1]].observation]
    closed = await asyncio.gather(*(close(t) for t in open_ones))
    return sum(closed), errors, usage


async def rollback_trajectories(
    tree: Tree, valuable: list[Trajectory], reflector: Reflector, config: ExtractionConfig
) -> tuple[list[Trajectory], list[str], Usage]:
    """One reflection per failed sibling (shared by every C it stands beside), then the samples."""
    pairs = rollback_pairs(tree, valuable, config)
    failed_ids = list(dict.fromkeys(s.id for s, _, _ in pairs))
    gate = asyncio.Semaphore(max(1, config.concurrency))

    async def reflect(node_id: int) -> ReflectionResponse | Exception:
        async with gate:
            try:
                return await reflector.reflect(reflection_request(tree, tree[node_id], config))
            except Exception as exc:
                return exc

    answers = dict(zip(failed_ids, await asyncio.gather(*(reflect(n) for n in failed_ids)), strict=True))
    errors: list[str] = []
    usage = Usage()
    for node_id, answer in answers.items():
        if isinstance(answer, Exception):
            errors.append(f"reflection for node {node_id} failed: {type(answer).__name__}: {answer}")
            usage = usage + (getattr(answer, "usage", None) or Usage())
        else:
            usage = usage + answer.usage
    out = []
    for failed, traj, i in pairs:
        answer = answers[failed.id]
        if isinstance(answer, ReflectionResponse):
            out.append(rollback_trajectory(tree, failed, traj, i, answer.reflection))
    return out, errors, usage


async def extract(
    tree: Tree,
    config: ExtractionConfig | None = None,
    reflector: Reflector | None = None,
    comparer: Comparer | None = None,
    proposer: Proposer | None = None,
) -> ExtractionResult:
    """Prune, then valuable trajectories (closed by ``proposer`` where they do not end in
    ``stop``), then (with a reflector) rollback trajectories."""
    config = config or ExtractionConfig.of(JobSpec())
    pruned = await prune(tree, comparer)
    valuable = valuable_trajectories(pruned.tree, config.trajectory_threshold)
    result = ExtractionResult(pruned=pruned, valuable=valuable, rollback=[])
    if proposer is not None and config.closing_step:
        result.closed, result.errors, result.usage = await close_trajectories(
            pruned.tree, valuable, proposer, config
        )
    if reflector is None:
        return result
    result.rollback, errors, usage = await rollback_trajectories(pruned.tree, valuable, reflector, config)
    result.errors += errors
    result.usage = result.usage + usage
    return result
