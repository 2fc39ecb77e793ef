"""Ticking trees and leaves on the simulated clock, for tests."""

from __future__ import annotations

import py_trees
from py_trees.common import Status

from bt_lab.run.runner import Runner

__all__ = ["tick_until", "TickError", "TickFailed", "TickTimeout", "node_path"]


class TickError(AssertionError):
    """``tick_until`` did not see the status it was asked for (an ``AssertionError``, so pytest shows
    the message as a failed assertion)."""


class TickTimeout(TickError):
    """The behaviour did not end within the tick or time budget."""


class TickFailed(TickError):
    """The behaviour ended with the other status. ``path`` is the node the reason comes from (the
    deepest failed node that gave one; its protocol path when it has one), ``reason`` that reason."""

    def __init__(self, message: str, path: str = "", reason: str = ""):
        super().__init__(message)
        self.path, self.reason = path, reason


def node_path(node: py_trees.behaviour.Behaviour) -> str:
    """A node's path: its protocol path (``spec.path``: ``root/3/repeat/0``) when the builder made it,
    else the names from the root down, joined by ``/``."""
    spec = getattr(node, "spec", None)
    path = getattr(spec, "path", None)
    if isinstance(path, str) and path:
        return path
    names = []
    at: py_trees.behaviour.Behaviour | None = node
    while at is not None:
        names.append(at.name)
        at = at.parent
    return "/".join(reversed(names))


def _reason(node) -> str:
    return getattr(node, "reason", None) or node.feedback_message or ""


def _deepest_failure(root):
    """The deepest FAILURE node under ``root`` (root included) that gave a reason, else the deepest failed
    node, else ``root``."""
    best, best_depth, bare, bare_depth = None, -1, root, -1

    def walk(node, depth):
        nonlocal best, best_depth, bare, bare_depth
        if node.status == Status.FAILURE:
            if _reason(node) and depth > best_depth:
                best, best_depth = node, depth
            if depth > bare_depth:
                bare, bare_depth = node, depth
        for child in node.children:
            walk(child, depth + 1)

    walk(root, 0)
    return best if best is not None else bare


def _running(root) -> str:
    leaves = [n for n in root.iterate() if n.status == Status.RUNNING and not n.children]
    said = [f"{node_path(n)} ({n.name}{': ' + n.feedback_message if n.feedback_message else ''})"
            for n in leaves[:3]]
    return "; running: " + ", ".join(said) if said else ""


def tick_until(behaviour: py_trees.behaviour.Behaviour, clock, status: Status | None = Status.SUCCESS, *,
               max_ticks: int = 10_000, max_time_s: float | None = None) -> Status:
    """Tick ``behaviour`` (a leaf or a whole tree) until it ends, jumping the simulated ``clock`` to the
    next deadline between ticks, as ``bt-lab run`` does, and return its final status.

    ``status`` is the end wanted (default SUCCESS; ``Status.FAILURE`` to test a failure; ``None``: either).
    Ending with the other one raises ``TickFailed`` naming the deepest failed node's path and its reason
    (or, when a failure was wanted, that it succeeded); still running past ``max_ticks`` ticks or
    ``max_time_s`` of clock raises ``TickTimeout`` naming the running leaves."""
    if status is not None and not isinstance(status, Status):
        raise TypeError(f"tick_until: status must be a py_trees Status (Status.SUCCESS, Status.FAILURE) or None "
                        f"(either), got {status!r}")
    wanted = {status} if status is not None else {Status.SUCCESS, Status.FAILURE}
    runner = Runner(behaviour, clock)
    start = clock.now()
    for _ in range(max_ticks):
        runner.tick()
        if behaviour.status in wanted:
            return behaviour.status
        if behaviour.status == Status.FAILURE:
            node = _deepest_failure(behaviour)
            path, reason = node_path(node), _reason(node) or "no reason given"
            raise TickFailed(f"{behaviour.name} FAILED at t={clock.now() - start:.1f} s of clock: {path} "
                             f"({node.name}): {reason}", path=path, reason=reason)
        if behaviour.status == Status.SUCCESS:
            raise TickFailed(f"{behaviour.name} SUCCEEDED at t={clock.now() - start:.1f} s of clock, "
                             f"expected {', '.join(s.name for s in wanted)}", path=node_path(behaviour))
        deadline = runner.next_deadline()
        if max_time_s is not None and (clock.now() - start > max_time_s
                                       or deadline is not None and deadline - start > max_time_s):
            break
        runner.wait()
    raise TickTimeout(f"{behaviour.name} still {behaviour.status.name} after {runner.ticks} ticks "
                      f"and {clock.now() - start:.1f} s of clock{_running(behaviour)}")
