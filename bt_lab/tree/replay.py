"""Resuming a tree where a killed run left it: node outcomes journaled as they happen, and replayed.

Every node of the tree writes a ``node_finished`` event (its id, SUCCESS or FAILURE) when it ends; the id
is its tree path plus the rounds of the loops around it, so each round of a titration has its own. The
lines come from a py_trees visitor (``NodeJournal``, made by ``instrument``): the runner hands it every
node ``root.tick()`` yields, and it journals the protocol's nodes that ended in that tick. Nothing is
stuck onto a behaviour, and no method is replaced.

A resumed run builds the same tree and ticks it from the top; the builder puts each journaled node
behind a gate (``resumable``: ``Selector[recorded SUCCESS, Sequence[not recorded FAILURE, node]]``,
memoryless), so a node whose id finished before is not run again: the gate takes its recorded status at
once (a finished sequence skips its whole subtree). Loops then count their rounds up to where the run
stood, ``repeat until`` takes its recorded checks, and the first node without a record runs live.
Actions are guarded a second time by their own ``action_finished`` event, so an action whose node
outcome was lost to the kill is still not repeated.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import py_trees
from py_trees.common import Status

from bt_lab.run import events as ev

from .context import NodeLine, Placed
from .control import Internal

__all__ = ["Replay", "instrument", "node_id", "NodeJournal", "resumable"]


@dataclass
class Replay:
    """What a journal says a run did, for resuming it."""

    finished: dict[str, dict] = field(default_factory=dict)  # action_id -> its action_finished event
    started: dict[str, dict] = field(default_factory=dict)  # action_id -> its action_started event
    nodes: dict[str, str] = field(default_factory=dict)  # node id -> SUCCESS | FAILURE
    checks: dict[str, str] = field(default_factory=dict)  # repeat-until check id -> status
    measurements: dict[str, dict] = field(default_factory=dict)  # measure action id -> its event
    waits: dict[str, float] = field(default_factory=dict)  # wait id -> its deadline
    rest: dict[str, float] = field(default_factory=dict)  # dispense action id -> mL still to deliver
    accepted_changes: list[str] = field(default_factory=list)  # resume --accept-changes: what changed
    run_started: dict = field(default_factory=dict)
    last_time: float = 0.0
    events: list[dict] = field(default_factory=list)
    #: the lines the resume itself wrote before the run (its decisions about cut actions, a new tree): the
    #: console shows them as this session's, not as the run's past
    session_lines: list[dict] = field(default_factory=list)

    @classmethod
    def from_events(cls, events: list[dict]) -> Replay:
        r = cls(events=list(events))
        for e in events:
            try:
                r._take(e)
            except (KeyError, TypeError, ValueError):  # a line of the wrong shape: skipped like a torn one
                continue
        return r

    def _take(self, e: dict) -> None:
        """One journal line: parsed (``events.parse``: a line of the wrong shape raises and is skipped),
        matched on its type; the line's dict is what is kept."""
        r = self
        t = ev.parse(e)
        r.last_time = max(r.last_time, float(e.get("time", 0.0)))
        if isinstance(t, ev.RunStarted) and not r.run_started:
            r.run_started = e
        elif isinstance(t, ev.ActionStarted):
            r.started[t.action_id] = e
        elif isinstance(t, ev.ActionFinished):
            r.finished[t.action_id] = e
        elif isinstance(t, ev.NodeFinished):
            r.nodes[t.node_id] = t.status
        elif isinstance(t, ev.Check):
            r.checks[t.check_id] = t.status
        elif isinstance(t, ev.Measurement) and t.get("action_id"):
            r.measurements[t.get("action_id")] = e
        elif isinstance(t, ev.WaitStarted):
            r.waits[t.wait_id] = float(t.deadline)
        elif isinstance(t, ev.InterruptedMarkedDone):
            r.finished[t.action_id] = dict(e, ok=True)
        elif isinstance(t, ev.InterruptedRest) and t.get("rest_ml") is not None:
            r.rest[t.action_id] = float(t.get("rest_ml"))
            r.finished.pop(t.action_id, None)
        elif isinstance(t, ev.InterruptedRedo) and t.get("action_id"):
            r.rest.pop(t.get("action_id"), None)

    @property
    def interrupted(self) -> list[dict]:
        """Actions that started and never finished: killed halfway (no finish at all), or stopped halfway
        by an abort (finished with ``reason: interrupted``, a dispense cut short, say)."""
        out = []
        for a, e in self.started.items():
            done = self.finished.get(a)
            if done is None or (not done.get("ok", True) and done.get("reason") == "interrupted"):
                out.append(e)
        return out

    def finished_ok(self, action_id: str) -> bool:
        e = self.finished.get(action_id)
        return bool(e and e.get("ok", True))


def node_id(node, ctx) -> str:
    placed = ctx.built.of(node)
    return ctx.action_id(placed.spec.path, placed.loops)


def instrument(root, ctx) -> NodeJournal:
    """The visitor that journals the outcome of every node of the tree (``ctx.instrumented``: their ids);
    a condition a decorator holds is not journaled. Hand it to the runner (``Runner(visitors=[...])``)."""
    journal = NodeJournal(ctx)
    for node in root.iterate():
        placed = ctx.built.of(node)
        if placed is not None and placed.journaled:
            ctx.instrumented.add(id(node))
            journal.add(node, placed)
    return journal


class NodeJournal(py_trees.visitors.VisitorBase):
    """A py_trees visitor writing ``node_finished`` for each journaled node that ends (SUCCESS/FAILURE) in
    a tick: ``run(node)`` is called for every node ``root.tick()`` yields, right after it ticked, which is
    right after py_trees stopped it, so the lines keep their order among the other events.

    What a line needs of a node is made once (its ``NodeLine``: path, type, name and their JSON text);
    only the id's rounds and the status are added as it ends."""

    def __init__(self, ctx):
        super().__init__(full=False)
        self.ctx = ctx
        self._nodes: dict[int, tuple[NodeLine, tuple[str, ...], Placed]] = {}
        self._suffix: dict[tuple[str, ...], str] = {}  # loops -> "#r..": a loop's round is one per tick

    def add(self, node, placed: Placed) -> None:
        self._nodes[id(node)] = (NodeLine.of(placed.spec, node.name), tuple(placed.loops), placed)

    def initialise(self) -> None:
        """Before each tick: a loop counts its next round between ticks (in its ``update``, after its
        child ended, or its ``initialise``, before), so the rounds a node's id carries hold for one tick."""
        self._suffix.clear()

    def run(self, behaviour) -> None:
        entry = self._nodes.get(id(behaviour))
        if entry is None:
            return
        status = _ENDED.get(behaviour.status)
        if status is None:
            return
        line, loops, placed = entry
        if line.name != behaviour.name:  # a leaf may rename itself when it starts (an image's name)
            line = NodeLine.of(placed.spec, behaviour.name)
            self._nodes[id(behaviour)] = (line, loops, placed)
        reason = getattr(behaviour, "reason", None) or (behaviour.feedback_message if status == "FAILURE" else "")
        if loops:
            suffix = self._suffix.get(loops)
            if suffix is None:
                rounds = self.ctx.rounds
                suffix = self._suffix[loops] = "#" + ".".join([f"r{rounds.get(p, 0)}" for p in loops])
            self.ctx.recorder.node_finished_line(line, line.path + suffix, status, reason)
        else:
            self.ctx.recorder.node_finished_line(line, line.path, status, reason)


_ENDED = {Status.SUCCESS: "SUCCESS", Status.FAILURE: "FAILURE"}


class _RecordedSuccess(Internal, py_trees.behaviour.Behaviour):
    """SUCCESS when a resumed run recorded the node as done with SUCCESS (and it is not running now)."""

    def __init__(self, node, placed: Placed, ctx):
        super().__init__(name="recorded: success")
        self.node, self.placed, self.ctx = node, placed, ctx

    def update(self) -> Status:
        return Status.SUCCESS if _recorded(self) == "SUCCESS" else Status.FAILURE


class _NotRecordedFailure(Internal, py_trees.behaviour.Behaviour):
    """FAILURE when a resumed run recorded the node as done with FAILURE, else SUCCESS (run it)."""

    def __init__(self, node, placed: Placed, ctx):
        super().__init__(name=node.name)
        self.node, self.placed, self.ctx = node, placed, ctx

    def update(self) -> Status:
        if _recorded(self) == "FAILURE":
            self.feedback_message = "done before the run was resumed"
            return Status.FAILURE
        self.feedback_message = ""
        return Status.SUCCESS


def _recorded(gate) -> str | None:
    if gate.node.status == Status.RUNNING:  # running live: its outcome is this run's
        return None
    placed = gate.placed
    return gate.ctx.replay.nodes.get(gate.ctx.action_id(placed.spec.path, placed.loops))


def resumable(node, ctx):
    """``node`` behind the gate that takes a resumed run's recorded outcome instead of ticking it:
    ``Selector(memory=False)[recorded SUCCESS, Sequence(memory=False)[not recorded FAILURE, node]]``.
    The builder adds it to every journaled node, on resume only."""
    placed = ctx.built.of(node)
    return py_trees.composites.Selector(node.name, memory=False, children=[
        _RecordedSuccess(node, placed, ctx),
        py_trees.composites.Sequence(node.name, memory=False, children=[_NotRecordedFailure(node, placed, ctx), node])])
