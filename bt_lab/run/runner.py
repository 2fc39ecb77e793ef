"""Ticking a protocol tree on the run's clock.

The runner ticks the root (handing every node the tick yields to its py_trees visitors, the journal's
among them), then waits until the earliest ``next_deadline()`` of the running behaviours:
a simulated clock jumps straight there (nothing else can happen before it, because every simulated device
reads that same clock), a scaled or wall clock sleeps, in short naps so that the display stays live and
Ctrl-C is noticed. A behaviour without a deadline that is RUNNING (say, waiting on a thread) gets a tick
every ``idle_step`` seconds.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from py_trees.common import Status

from bt_lab.clock import Clock
from bt_lab.tree.context import next_deadline_of
from bt_lab.tree.control import Beside, Internal, Step, deepest_reason

__all__ = ["Runner", "RunOutcome", "Scan", "scan_tree", "running_leaves", "failure_reason"]


@dataclass
class RunOutcome:
    status: str  # success | failed | aborted
    reason: str
    ticks: int
    started: float
    ended: float


def running_leaves(root) -> list:
    """The running steps: the running leaves, a ``Step`` (a wait reading its condition) standing for what
    runs below it, and no factory's internal gate."""
    return scan_tree(root).leaves


@dataclass
class Scan:
    """What one walk over the tree after a tick found: the running leaves, the earliest deadline of the
    running behaviours (a decorator's held condition is in its own deadline), whether one waits on real
    time (a worker thread), and ``current``: the first running leaf, depth first, that is a protocol node
    (it has a ``spec``; a guard's watched condition, ``control.Beside``, and what is below it are not),
    the node the console's status line shows (``console.tick_status``)."""

    leaves: list
    deadline: float | None
    on_wall: bool
    current: Any = None  # a py_trees behaviour, or None


def scan_tree(root) -> Scan:
    """One walk down the running part of the tree (a node that is not running has no running child)."""
    leaves, best, on_wall, current = [], None, False, None
    stack = [(root, False, False)]
    while stack:
        node, in_step, beside = stack.pop()
        if node.status != Status.RUNNING:
            continue
        if isinstance(node, Beside):  # a guard's condition, watched beside the step: never the current node
            beside = True
        if isinstance(node, Step) and not in_step:
            leaves.append(node)
            in_step = True
        elif isinstance(node, Internal):  # a factory's gate or check: nothing below it is a step
            in_step = True
        if node.children:
            stack.extend((c, in_step, beside) for c in reversed(node.children))
        else:
            if not in_step and not isinstance(node, Internal):
                leaves.append(node)
            if current is None and not beside and getattr(node, "spec", None) is not None:
                current = node
        d = next_deadline_of(node)
        if d is not None and (best is None or d < best):
            best = d
        waiting = getattr(node, "waiting_on_wall", None)
        if waiting is not None and waiting():
            on_wall = True
    return Scan(leaves, best, on_wall, current)


def failure_reason(root) -> str:
    """The reason of the deepest failed node that gave one, else that the root failed."""
    reason = deepest_reason(root)
    if reason and not reason.startswith(f"{root.name}:") and root.status == Status.FAILURE \
            and reason == (getattr(root, "reason", None) or root.feedback_message):
        reason = f"{root.name}: {reason}"
    return reason or f"{root.name} failed"


#: the least the runner moves the clock between two ticks while every running leaf waits, s
MIN_STEP_S = 1e-3


class Runner:
    """Ticks ``root`` until it succeeds or fails. ``progress`` (a callable) is told after every tick."""

    def __init__(self, root, clock: Clock, *, idle_step: float = 0.05, wall_nap: float = 0.2, progress=None,
                 stop_requested=lambda: False, extra_deadline=None, before_tick=None, flush=None, visitors=()):
        self.root = root
        self.clock = clock
        self.idle_step = idle_step
        self.wall_nap = wall_nap
        self.progress = progress
        self.stop_requested = stop_requested
        self.extra_deadline = extra_deadline  # e.g. a scheduled fault: the clock stops there too
        self.before_tick = before_tick  # called with the clock time before every tick
        # called before every tick (with the runner); may hold the run at a safe point
        self.pause_control: Callable[[Runner], object] | None = None
        self.flush = flush  # called after every tick (the journal writes out what it held back)
        #: py_trees visitors (``VisitorBase``): each is handed every node the tick yields, as it yields it
        #: (the journal's ``tree.replay.NodeJournal``), as py_trees' ``BehaviourTree`` does
        self.visitors = list(visitors)
        self.ticks = 0
        self._scan: Scan | None = None

    def scan(self) -> Scan:
        """The tree as the last tick left it (walked once per tick): its deadlines, its running steps, the
        current node (the progress hook's status line takes it from here: ``console.tick_status``)."""
        if self._scan is None:
            self._scan = scan_tree(self.root)
        return self._scan

    def next_deadline(self) -> float | None:
        """The earliest deadline among the running behaviours (decorators and held conditions included)."""
        best = self.scan().deadline
        if self.extra_deadline is not None:
            d = self.extra_deadline()
            if d is not None and (best is None or d < best):
                best = d
        return best

    def tick(self) -> Status:
        if self.before_tick is not None:
            self.before_tick(self.clock.now())
        self._scan = None
        visitors = self.visitors
        if not visitors:
            self.root.tick_once()
        else:
            for visitor in visitors:
                visitor.initialise()
            if len(visitors) == 1:
                visit = visitors[0].run
                for node in self.root.tick():  # the one pass over the ticked nodes
                    visit(node)
            else:
                for node in self.root.tick():
                    for visitor in visitors:
                        visitor.run(node)
            for visitor in visitors:
                visitor.finalise()
        self.ticks += 1
        if self.flush is not None:
            self.flush()  # the journal's held-back node_finished lines: written once per tick
        if self.progress is not None:
            self.progress(self)
        return self.root.status

    def waiting_on_wall(self) -> bool:
        return self.scan().on_wall

    def wait(self) -> None:
        if self.waiting_on_wall():  # a worker thread (a camera frame) takes real time: the clock stands
            time.sleep(0.002)
            return
        now = self.clock.now()
        deadline = self.next_deadline()
        if deadline is None:
            deadline = now + self.idle_step
        # always move a little: a leaf not ready at its own deadline (a float sum that rounds below it)
        # must not be ticked again at the same instant for ever (a jumping or a scaled clock moves only here)
        target = max(deadline, now + MIN_STEP_S)
        if not self.clock.jumps:
            target = min(target, now + self.wall_nap * self.clock.speed)
        self.clock.sleep_until(target)

    def run(self) -> RunOutcome:
        started = self.clock.now()
        while True:
            if self.pause_control is not None:
                self.pause_control(self)
            if self.stop_requested():
                self.root.stop(Status.INVALID)
                return RunOutcome("aborted", "stopped by the operator", self.ticks, started, self.clock.now())
            status = self.tick()
            if status == Status.SUCCESS:
                return RunOutcome("success", "", self.ticks, started, self.clock.now())
            if status == Status.FAILURE:
                return RunOutcome("failed", failure_reason(self.root), self.ticks, started, self.clock.now())
            self.wait()
