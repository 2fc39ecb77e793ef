"""Decorators and composites that read the run's clock and count loop rounds.

py_trees' own ``Timeout`` reads wall time, and its ``Retry``/``Repeat`` keep their counters to themselves;
a protocol needs both on the run's clock and in the journal, so these replace them:

- ``ClockTimeout``: ``Sequence(memory=False)[within the time, child]``: FAILURE when the child runs longer
  than ``duration`` seconds of the run's clock; the child is stopped (so it cancels its device action)
  *without* being ticked once more.
- ``Retry``: re-runs a failing child up to ``times`` attempts, ``pause`` apart (a gate before the attempt);
  the attempt number is a loop round.
- ``Repeat``: runs the child ``times`` times; the round number is a loop round.
- ``RepeatUntil``: checks a condition (a real child) before every round and stops (SUCCESS) when it holds;
  FAILURE if the child fails, or after ``at_most`` rounds.
- ``WaitUntil``: SUCCESS when a condition (a real child) holds, read every ``ctx.probe_poll_s``.
- ``Guard``: ticks a condition (a real child) on every tick while the child runs; stops the child and fails
  when the condition fails; a pending reading counts as holding without stopping the child.

The gates and checks these add inside themselves are ``Internal``: not nodes of the protocol, so neither
journaled nor shown as the current step. ``update()`` does each decorator's work; none overrides
``tick()``.

Rounds go to ``ctx.rounds[path]`` so that the leaves inside build stable action ids from them.
"""

from __future__ import annotations

import py_trees
from py_trees.common import Status

from bt_lab.run import events as ev

from .context import RunContext

__all__ = ["ClockTimeout", "Retry", "Repeat", "RepeatUntil", "Guard", "WaitUntil", "Internal", "Beside", "Step"]


def deepest_reason(node) -> str:
    """The reason of the deepest failed node under ``node`` that gave one (a leaf's device error, say)."""
    best = ""
    for n in node.iterate():
        if n.status == Status.FAILURE:
            reason = getattr(n, "reason", None) or n.feedback_message
            if reason:
                best = f"{n.name}: {reason}" if n is not node else reason
    return best


class _Looping(py_trees.decorators.Decorator):
    """A decorator that counts rounds in ``ctx.rounds[path]`` and asks for an immediate tick between them."""

    def __init__(self, name, child, ctx: RunContext, path: str):
        super().__init__(name=name, child=child)
        self.ctx = ctx
        self.path = path
        self.round = 0
        self._between = False

    def set_round(self, n: int) -> None:
        self.round = n
        self.ctx.rounds[self.path] = n

    def initialise(self) -> None:
        self.set_round(0)
        self._between = False

    def next_deadline(self) -> float | None:
        return self.ctx.now() if self._between else None


class Internal:
    """A behaviour a factory adds inside a node (a gate, a time check): not a node of the protocol, so it
    is neither journaled nor shown as the current step."""


class Beside(Internal):
    """A condition watched beside the running step (a guard's): neither it nor anything below it is the
    current step, even while it reads its probe."""


class Step:
    """A behaviour shown as one step of the protocol while it runs, whatever runs inside it (a wait
    reading its condition): the runner's current step is it, not the leaves below it."""


class _PauseOver(Internal, py_trees.behaviour.Behaviour):
    """RUNNING until the retry's pause after a failed attempt is over (SUCCESS at once otherwise)."""

    def __init__(self, retry: Retry):
        super().__init__(name="pause")
        self.retry = retry

    def update(self) -> Status:
        return Status.RUNNING if self.retry.ctx.now() < self.retry._not_before else Status.SUCCESS

    def next_deadline(self) -> float | None:
        return self.retry._not_before


class Retry(_Looping):
    """SUCCESS when an attempt succeeds; FAILURE when ``times`` attempts failed. After a failed attempt
    it waits ``pause`` seconds of the run's clock before the next (a probe's dropout takes a while).

    Its py_trees child is ``Sequence(memory=True)[pause over, attempt]``: the attempt is not ticked while
    the pause runs. ``body`` is the attempt (the protocol's child)."""

    def __init__(self, name, child, ctx, path, times: int, pause: float = 0.0):
        self._not_before = 0.0
        self.body = child
        gate = py_trees.composites.Sequence("attempt after the pause", memory=True,
                                            children=[_PauseOver(self), child])
        super().__init__(name, gate, ctx, path)
        self.times = int(times)
        self.pause = float(pause or 0.0)

    def initialise(self) -> None:
        super().initialise()
        self._not_before = 0.0

    def update(self) -> Status:
        status = self.decorated.status
        self._between = False
        if status == Status.FAILURE:
            reason = deepest_reason(self.body)
            if self.round + 1 >= self.times:
                self.feedback_message = f"failed {self.times} attempts: {reason}"
                return Status.FAILURE
            self.set_round(self.round + 1)
            self._between = True
            self._not_before = self.ctx.now() + self.pause
            self.feedback_message = f"attempt {self.round + 1} of {self.times} after: {reason}"
            return Status.RUNNING
        return status

    def next_deadline(self) -> float | None:
        return max(self._not_before, self.ctx.now()) if self._between else None


class Repeat(_Looping):
    """Runs the child ``times`` times; FAILURE as soon as a round fails."""

    def __init__(self, name, child, ctx, path, times: int):
        super().__init__(name, child, ctx, path)
        self.times = int(times)

    def update(self) -> Status:
        status = self.decorated.status
        self._between = False
        if status == Status.SUCCESS:
            if self.round + 1 >= self.times:
                return Status.SUCCESS
            self.set_round(self.round + 1)
            self._between = True
            self.feedback_message = f"round {self.round + 1} of {self.times}"
            return Status.RUNNING
        return status


class _Within(Internal, py_trees.behaviour.Behaviour):
    """SUCCESS while the timeout's child may still run, FAILURE once its time is up (never RUNNING)."""

    def __init__(self, timeout: ClockTimeout):
        super().__init__(name="within the time")
        self.timeout = timeout

    def update(self) -> Status:
        t = self.timeout
        if t.ctx.now() - t.started >= t.duration:
            self.feedback_message = t.feedback_message = f"timed out after {t.duration:g} s"
            return Status.FAILURE
        return Status.SUCCESS


class ClockTimeout(py_trees.composites.Sequence):
    """FAILURE when the child is still running ``duration`` seconds (run clock) after it started.

    A ``Sequence(memory=False)[within the time, child]``: the time is checked before the child on every
    tick, so once it is up the child is stopped (and cancels its device action) without being ticked."""

    def __init__(self, name, child, ctx: RunContext, duration: float):
        self.ctx = ctx
        self.duration = float(duration)
        self.started = 0.0
        self.body = child
        super().__init__(name, memory=False, children=[_Within(self), child])

    def initialise(self) -> None:
        self.started = self.ctx.now()
        self.feedback_message = ""

    def next_deadline(self) -> float | None:
        return self.started + self.duration


class _Check(Internal, py_trees.decorators.Decorator):
    """A repeat-until's live check of its condition (a real child): SUCCESS when the condition does not
    hold yet (run the round), FAILURE when it holds or cannot be evaluated (``loop.outcome`` says which).
    The outcome is journaled as a ``check`` event, so that a resumed run takes it instead of reading."""

    def __init__(self, loop: RepeatUntil, condition):
        super().__init__(name="check", child=condition)
        self.loop = loop

    def update(self) -> Status:
        loop, cond = self.loop, self.decorated
        held = cond.status
        if held == Status.RUNNING:
            return Status.RUNNING
        reason = getattr(cond, "reason", None)
        if reason:
            loop.outcome = "error"
            return Status.FAILURE
        loop.ctx.recorder.emit(ev.Check(check_id=loop.check_id(), status=held.name, detail=cond.feedback_message))
        if held == Status.SUCCESS:
            loop.outcome = "held"
            return Status.FAILURE
        return Status.SUCCESS


class _RecordedNotHeld(Internal, py_trees.behaviour.Behaviour):
    """SUCCESS when a resumed run recorded this round's check as not holding (the condition is not read)."""

    def __init__(self, loop: RepeatUntil):
        super().__init__(name="recorded: not held")
        self.loop = loop

    def update(self) -> Status:
        return Status.SUCCESS if self.loop.recorded_check() == "FAILURE" else Status.FAILURE


class _NotRecordedHeld(Internal, py_trees.behaviour.Behaviour):
    """FAILURE (the loop ends: held) when a resumed run recorded this round's check as holding."""

    def __init__(self, loop: RepeatUntil):
        super().__init__(name="recorded: held")
        self.loop = loop

    def update(self) -> Status:
        if self.loop.recorded_check() == "SUCCESS":
            self.loop.outcome = "held"
            return Status.FAILURE
        return Status.SUCCESS


class _WithinRounds(Internal, py_trees.behaviour.Behaviour):
    """FAILURE once ``at_most`` rounds ran (checked after the condition, before the round)."""

    def __init__(self, loop: RepeatUntil):
        super().__init__(name="within at_most")
        self.loop = loop

    def update(self) -> Status:
        loop = self.loop
        if loop.at_most is not None and loop.round >= loop.at_most:
            loop.outcome = "limit"
            return Status.FAILURE
        return Status.SUCCESS


class RepeatUntil(_Looping):
    """Before each round, checks ``condition``: SUCCESS when it holds, else runs the child once more;
    FAILURE when a round fails, when the condition cannot be evaluated, or after ``at_most`` rounds.

    The condition and the body are real children, ticked by py_trees; a round is
    ``Sequence(memory=True)[check, within at_most, body]`` where the check is the recorded outcome of a
    resumed run's round, else the live condition:
    ``Sequence(memory=False)[not recorded held, Selector(memory=False)[recorded not held, check(condition)]]``.
    ``update()`` reads how the round ended and starts the next one."""

    def __init__(self, name, child, ctx, condition, path: str, at_most: int | None = None,
                 loops: tuple[str, ...] = ()):
        self.body = child
        self.condition = condition
        self.at_most = at_most
        self.loops = tuple(loops)  # the loops around this one (the check's id carries their rounds)
        self.outcome: str | None = None
        check = py_trees.composites.Sequence("check", memory=False, children=[
            _NotRecordedHeld(self),
            py_trees.composites.Selector("recorded or read", memory=False,
                                         children=[_RecordedNotHeld(self), _Check(self, condition)])])
        round_ = py_trees.composites.Sequence("round", memory=True, children=[check, _WithinRounds(self), child])
        super().__init__(name, round_, ctx, path)

    def initialise(self) -> None:
        super().initialise()
        self.outcome = None

    def check_id(self) -> str:
        return self.ctx.action_id(self.path + "/until", self.loops + (self.path,))

    def recorded_check(self) -> str | None:
        replay = self.ctx.replay
        return replay.checks.get(self.check_id()) if replay is not None else None

    def update(self) -> Status:
        status = self.decorated.status
        self._between = False
        if status == Status.RUNNING:
            return Status.RUNNING
        if status == Status.SUCCESS:  # a round ran: check again before the next
            self.set_round(self.round + 1)
            self.outcome = None
            self._between = True
            return Status.RUNNING
        outcome, self.outcome = self.outcome, None
        if outcome == "held":
            self.feedback_message = f"condition held after {self.round} rounds"
            return Status.SUCCESS
        if outcome == "error":
            self.feedback_message = f"cannot check the condition: {getattr(self.condition, 'reason', '')}"
        elif outcome == "limit":
            self.feedback_message = f"condition not met after {self.at_most} rounds"
        else:
            self.feedback_message = f"round {self.round + 1} failed: {deepest_reason(self.body)}"
        return Status.FAILURE


class _Watch(Beside, py_trees.decorators.Decorator):
    """A guard's condition (a real child): its status as it is, RUNNING while a reading is pending. Not a
    step of the protocol: the guarded child is the step shown while both run."""

    def __init__(self, condition):
        super().__init__(name="watch", child=condition)

    def update(self) -> Status:
        return self.decorated.status


class _Held(Internal, py_trees.behaviour.Behaviour):
    """SUCCESS while the guard's condition holds or its reading is pending, FAILURE once it failed (then
    the memoryless sequence it heads stops the child without ticking it). Ticked right after the
    condition, every tick; notes when the condition last gave an answer."""

    def __init__(self, guard: Guard):
        super().__init__(name="while it holds")
        self.guard = guard

    def update(self) -> Status:
        guard = self.guard
        held = guard.condition.status
        if held != Status.RUNNING:
            guard.last_check = guard.ctx.now()
        return Status.FAILURE if held == Status.FAILURE else Status.SUCCESS


class Guard(py_trees.decorators.Decorator):
    """Runs the child while ``condition`` holds (checked every tick); when it fails, stops the child and
    fails. A condition still reading its probe counts as holding until the reading says otherwise.

    The condition and the child are real children, ticked by py_trees:
    ``Parallel(success on the child)[watch(condition), Sequence(memory=False)[while it holds, child]]``.
    The condition is ticked first; a pending reading is RUNNING beside the running child (a memoryless
    sequence would stop the child behind it); once the condition failed, the gate fails before the
    child, so the sequence stops it without ticking it again, and the parallel fails. ``update()``
    takes the parallel's status and says why."""

    def __init__(self, name, child, ctx: RunContext, condition: py_trees.behaviour.Behaviour):
        self.ctx = ctx
        self.condition = condition
        self.body = child
        self.last_check: float | None = None
        guarded = py_trees.composites.Sequence("while it holds", memory=False, children=[_Held(self), child])
        both = py_trees.composites.Parallel(
            "guarded", policy=py_trees.common.ParallelPolicy.SuccessOnSelected([guarded], synchronise=False),
            children=[_Watch(condition), guarded])
        super().__init__(name=name, child=both)

    def update(self) -> Status:
        status = self.decorated.status
        if status == Status.FAILURE and self.condition.status == Status.FAILURE:
            reason = getattr(self.condition, "reason", None) or f"{self.condition.name} no longer holds"
            self.feedback_message = f"guard: {reason}"
        return status

    def next_deadline(self) -> float | None:
        """While the child runs, the condition is read again at least every ``ctx.probe_poll_s`` (while a
        reading is pending, the condition's own deadline stands)."""
        if self.condition.status == Status.RUNNING:
            return None
        return (self.last_check if self.last_check is not None else self.ctx.now()) + self.ctx.probe_poll_s


class _CheckDue(Internal, py_trees.behaviour.Behaviour):
    """RUNNING until the wait's next reading of its condition is due."""

    def __init__(self, wait: WaitUntil):
        super().__init__(name="until the next reading")
        self.wait = wait

    def update(self) -> Status:
        return Status.RUNNING if self.wait.ctx.now() < self.wait.next_check else Status.SUCCESS

    def next_deadline(self) -> float | None:
        return self.wait.next_check


class WaitUntil(Step, py_trees.decorators.Decorator):
    """``wait: {until: condition}``: SUCCESS when the condition holds, read every ``ctx.probe_poll_s``
    seconds of the run's clock; FAILURE when it cannot be evaluated (a device error: its ``reason``).

    The condition is a real child, ticked by py_trees: ``Sequence(memory=True)[reading due, condition]``;
    this decorator's ``update()`` reads the outcome and sets the next reading."""

    def __init__(self, spec, ctx: RunContext, loops: tuple[str, ...], condition: py_trees.behaviour.Behaviour):
        self.spec = spec
        self.ctx = ctx
        self.loops = tuple(loops)
        self.condition = condition
        self.reason: str | None = None
        self.next_check = 0.0
        gate = py_trees.composites.Sequence("read when due", memory=True, children=[_CheckDue(self), condition])
        super().__init__(name=spec.name, child=gate)

    def initialise(self) -> None:
        self.reason = None
        self.feedback_message = ""
        self.next_check = self.ctx.now()  # the first reading at once

    def update(self) -> Status:
        status = self.decorated.status
        if status != Status.FAILURE:
            return status
        reason = getattr(self.condition, "reason", None)
        if reason:  # the condition could not be evaluated: a device error
            self.reason = self.feedback_message = reason
            self.ctx.recorder.emit(ev.LeafFailed(path=self.spec.path, node=self.spec.type, reason=reason))
            return Status.FAILURE
        self.next_check = self.ctx.now() + self.ctx.probe_poll_s
        return Status.RUNNING

    def next_deadline(self) -> float | None:
        """The next reading, while the gate that waits for it has not started yet (once it runs, the gate
        and the condition, children, carry the deadlines)."""
        return self.next_check if self.decorated.status != Status.RUNNING else None
