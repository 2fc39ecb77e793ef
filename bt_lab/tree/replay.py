"""Resuming a tree where a killed run left it: node outcomes journaled as they happen, and replayed.

Every node of the tree writes a ``node_finished`` event (its id, SUCCESS or FAILURE) when it ends; the id
is its tree path plus the rounds of the loops around it, so each round of a titration has its own.
A resumed run builds the same tree and ticks it from the top; a node whose id finished before is not run
again: it takes its recorded status at once (a finished sequence skips its whole subtree). Loops then
count their rounds up to where the run stood, ``repeat until`` takes its recorded checks, and the first
node without a record runs live. Actions are guarded a second time by their own ``action_finished``
event, so an action whose node outcome was lost to the kill is still not repeated.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from py_trees.common import Status

__all__ = ["Replay", "instrument", "node_id"]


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
        r = self
        kind = e.get("event")
        r.last_time = max(r.last_time, float(e.get("time", 0.0)))
        if kind == "run_started" and not r.run_started:
            r.run_started = e
        elif kind == "action_started":
            r.started[e["action_id"]] = e
        elif kind == "action_finished":
            r.finished[e["action_id"]] = e
        elif kind == "node_finished":
            r.nodes[e["node_id"]] = e["status"]
        elif kind == "check":
            r.checks[e["check_id"]] = e["status"]
        elif kind == "measurement" and e.get("action_id"):
            r.measurements[e["action_id"]] = e
        elif kind == "wait_started":
            r.waits[e["wait_id"]] = float(e["deadline"])
        elif kind == "interrupted_marked_done":
            r.finished[e["action_id"]] = dict(e, ok=True)
        elif kind == "interrupted_rest" and e.get("rest_ml") is not None:
            r.rest[e["action_id"]] = float(e["rest_ml"])
            r.finished.pop(e["action_id"], None)
        elif kind == "interrupted_redo" and "action_id" in e:
            r.rest.pop(e["action_id"], None)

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


def instrument(root, ctx) -> None:
    """Make every node of the tree journal its outcome, and skip nodes a resumed run already finished."""
    for node in root.iterate():  # the tree's own nodes: a condition a decorator holds is not journaled
        placed = ctx.built.of(node)
        if placed is not None and placed.journaled and id(node) not in ctx.instrumented:
            ctx.instrumented.add(id(node))
            _wrap(node, placed.spec, ctx)


def _wrap(node, spec, ctx) -> None:
    original_tick = node.tick
    original_stop = node.stop

    def tick():
        replay = getattr(ctx, "replay", None)
        if replay is not None and node.status != Status.RUNNING:
            recorded = replay.nodes.get(node_id(node, ctx))
            if recorded is not None:
                node.status = Status[recorded]
                node.feedback_message = "done before the run was resumed"
                yield node
                return
        yield from original_tick()

    def stop(new_status=Status.INVALID):
        original_stop(new_status)
        if new_status in (Status.SUCCESS, Status.FAILURE):
            reason = getattr(node, "reason", None) or (node.feedback_message if new_status == Status.FAILURE else "")
            ctx.recorder.node_finished(node_id=node_id(node, ctx), path=spec.path, node=spec.type, name=node.name,
                                       status=new_status.name, **({"reason": reason} if reason else {}))

    if getattr(ctx, "replay", None) is not None:  # only a resumed run has recorded outcomes to take
        node.tick = tick
    node.stop = stop
