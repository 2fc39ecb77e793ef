"""Ticking trees and leaves on the simulated clock, for tests."""

from __future__ import annotations

import py_trees
from py_trees.common import Status

from bt_lab.run.runner import Runner

__all__ = ["tick_until", "TickTimeout"]


class TickTimeout(AssertionError):
    """The behaviour did not reach the wanted status within the tick or time budget."""


def tick_until(behaviour: py_trees.behaviour.Behaviour, clock, status=None, *, max_ticks: int = 10_000,
               max_time_s: float | None = None) -> Status:
    """Tick ``behaviour`` (a leaf or a whole tree) until its status is ``status`` (default: SUCCESS or
    FAILURE), jumping the simulated ``clock`` to the next deadline between ticks, as ``bt-lab run`` does.
    Returns the final status; raises ``TickTimeout`` past ``max_ticks`` ticks or ``max_time_s`` of clock."""
    wanted = {status} if status is not None else {Status.SUCCESS, Status.FAILURE}
    runner = Runner(behaviour, clock)
    start = clock.now()
    for _ in range(max_ticks):
        if runner.tick() in wanted:
            return behaviour.status
        if behaviour.status in (Status.SUCCESS, Status.FAILURE):
            raise TickTimeout(f"{behaviour.name} ended {behaviour.status.name}, expected "
                              f"{', '.join(s.name for s in wanted)}: {behaviour.feedback_message}")
        deadline = runner.next_deadline()
        if max_time_s is not None and (clock.now() - start > max_time_s
                                       or deadline is not None and deadline - start > max_time_s):
            break
        runner.wait()
    raise TickTimeout(f"{behaviour.name} still {behaviour.status.name} after {runner.ticks} ticks "
                      f"and {clock.now() - start:.1f} s of clock")
