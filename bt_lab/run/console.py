"""The live console of a run: what a chemist watches for, as it happens.

``Console`` is a *subscriber* of the journal's event stream (call it with every journal event: typed
(``bt_lab.run.events``), or its line, a dict as ``journal.jsonl`` holds it, which it parses; it matches
on the type) plus a per-tick status hook (``console.status``, given a ``TickStatus``: the clock time and
the running leaf, which ``tick_status`` takes from the runner's one walk of the tree a tick,
``Runner.scan()``). It prints

- a line per action with its values: the pH and temperature a ``measure`` read, the volume a dispense
  delivered and the running total of that reagent, the delta E (CIEDE2000) and image file of a capture,
  a wait's target and the value it reached, a retry with its count and reason (``retry 2/5: ...``);
- below them, one status line: step N of M (the tree's leaves in pre-flight order, from the ``tree``
  event; a loop's round beside it), the lab-clock time, the ETA (``StepOrder.eta``: what it assumes is
  written there) and the current node's path, with a wait's target, current value and time left.

Modes: ``human`` (the default), ``quiet`` (errors only, on ``err``) and ``json`` (every event as one JSON
object a line on ``out``, exactly the journal's fields, nothing else). The status line is drawn by
rich's ``Live`` on the same console as the log when that is a terminal (else on ``err`` when that is one,
else not at all), so it is erased before a log line is printed and redrawn after; colours only on a
terminal, and never with ``NO_COLOR`` set (rich honours it).

``StepGate`` is ``--step``: a pause hook the runner calls before every tick (``Runner.pause_control``);
it holds the run before each world-changing action starts (the leaves defer starting one while
``ctx.pausing`` is set), so one key press is one action, not one tick.
"""

from __future__ import annotations

import json
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TextIO

from bt_lab.clock import hms as clock_hms

from . import events as ev

__all__ = [
    "DEFAULT_FLOW_ML_S",
    "DEFAULT_MOTION_S",
    "Console",
    "Step",
    "StepGate",
    "StepOrder",
    "TickStatus",
    "hms",
    "tick_status",
]

#: the ETA's guess for a motion nothing in the run has timed yet (s): the shipped skills take 2-9 s
DEFAULT_MOTION_S = 5.0
#: the ETA's guess for a dispenser's flow before any dose of the run was timed (mL/s; sim_lab: ~1.4)
DEFAULT_FLOW_ML_S = 1.0
#: leaves that are steps (the lines a chemist sees); conditions and composites are not
_STEP_KINDS = ("action", "skill")
#: a wait for a reading extrapolates the rate of the probe's last this many readings (the 10 s poll: 1 min)
_RATE_READINGS = 7
#: how often the status line is redrawn at most (s of wall time)
_REDRAW_S = 0.1


def hms(t: float) -> str:
    """``H:MM:SS.s`` of a clock time or a duration (s), never below zero (``bt_lab.clock.hms``)."""
    return clock_hms(max(0.0, float(t)))


def _as_dict(event: Any) -> dict[str, Any]:
    """A journal line: a dict as journaled, or a typed event (``bt_lab.run.events``) with ``to_json``."""
    if isinstance(event, dict):
        return event
    to_json = getattr(event, "to_json", None)
    if callable(to_json):
        value = to_json()
        return json.loads(value) if isinstance(value, str) else dict(value)
    raise TypeError(f"not a journal event: {event!r}")


def _typed(event: Any) -> ev.Event | None:
    """A journal event as its type: a typed event as it is, a journal line (its dict) parsed
    (``events.parse``); None for a line of the wrong shape, one ``parse`` refuses (``read_journal`` and
    the journal's subscribers never hand one)."""
    if isinstance(event, ev.Event):
        return event
    try:
        return ev.parse(_as_dict(event))
    except ev.EventError:
        return None


def _given(value: Any, default: Any = None) -> Any:
    """A field's value, ``default`` when the event was written without it (``ev.ABSENT``), as ``Event.get``."""
    return default if value is ev.ABSENT else value


def _time(e: ev.Event, default: float) -> float:
    return float(e.time) if e.time is not None else default


def _base(action_id: str) -> str:
    """The node path of an action id or node id (``root/10/repeat/0#r12`` -> ``root/10/repeat/0``)."""
    return str(action_id).partition("#")[0]


def _last_round(node_id: str) -> int | None:
    """The innermost loop's round of a node id (``...#r3.r1`` -> 1), None outside loops."""
    _, sep, rounds = str(node_id).partition("#")
    if not sep:
        return None
    found = re.findall(r"r(\d+)", rounds)
    return int(found[-1]) if found else None


@dataclass(frozen=True)
class TickStatus:
    """What the status hook is told after a tick: the clock time and the running leaf (path and name)."""

    now_s: float
    path: str | None = None
    name: str | None = None


def tick_status(scan, now_s: float) -> TickStatus:
    """The status after a tick, from the runner's one walk of the tree (``Runner.scan()``, a
    ``runner.Scan``): its current node, the first running leaf that is a protocol node (a guard's
    condition, watched beside its child, is not it). Given a tree's root instead, it walks that once
    (``runner.scan_tree``)."""
    from bt_lab.run.runner import Scan, scan_tree

    if not isinstance(scan, Scan):
        scan = scan_tree(scan)
    node = scan.current
    if node is None:
        return TickStatus(now_s)
    return TickStatus(now_s, node.spec.path, node.name)


@dataclass(frozen=True)
class Step:
    """A leaf of the protocol as the console counts it: ``index`` in the pre-flight order (0-based)."""

    index: int
    path: str
    name: str
    type: str
    params: dict
    loops: tuple[str, ...] = ()  # the paths of the loop nodes around it, outermost first
    until: dict | None = None  # a wait's condition node (its type and params)
    timeout_s: float | None = None  # a wait's enclosing timeout (s)


class StepOrder:
    """The tree's steps in pre-flight order, from a ``tree`` event's ``nodes`` (depth first, as the
    journal lists them), and the ETA.

    The ETA walks the steps still to come on a forward clock: a timed wait takes its duration, a wait
    for ``elapsed >= X`` ends at the run's start + X (or now, if that passed), a dispense takes its
    volume over the flow this run has shown for its reagent (any reagent's, before one was timed;
    ``DEFAULT_FLOW_ML_S`` before any), a motion the time this leaf took last (in a loop), else that of
    its skill, else of any motion this run, else ``DEFAULT_MOTION_S``; a measure, relay or capture the
    time it took before, else nothing. A ``repeat`` of N rounds counts its body for the rounds left; a
    ``repeat ... until`` counts the rest of this round only (how many more a reading decides), a wait
    until a reading (temperature) nothing: the ETA is then a lower bound, shown with ``+``."""

    def __init__(self, nodes: list[dict]):
        self.nodes = {n["path"]: n for n in nodes}
        self.steps: list[Step] = []
        for n in nodes:
            if n.get("kind") not in _STEP_KINDS or n.get("role", "child") != "child":
                continue
            loops: list[str] = []
            timeout: float | None = None
            parent = self.nodes.get(n.get("parent"))
            while parent is not None:
                if parent.get("type") in ("repeat", "retry"):
                    loops.insert(0, parent["path"])
                if parent.get("type") == "timeout" and timeout is None:
                    timeout = float(parent["params"]["duration"])
                parent = self.nodes.get(parent.get("parent"))
            until = next((c for c in nodes if c.get("parent") == n["path"] and c.get("role") == "until"), None)
            self.steps.append(Step(len(self.steps), n["path"], n.get("name", n["path"]), n.get("type", ""),
                                   dict(n.get("params") or {}), tuple(loops), until,
                                   timeout if n.get("type") == "wait" else None))
        self.by_path = {s.path: s for s in self.steps}

    def __len__(self) -> int:
        return len(self.steps)

    def step_of(self, path: str | None) -> Step | None:
        """The step at ``path`` (a node id's path), the step above it (a wait's condition), or the first
        step under it (a composite's path)."""
        if path is None:
            return None
        path = _base(path)
        up = path
        while up:  # the node itself, or the step it belongs to (a wait's condition, ticked as its child)
            if up in self.by_path:
                return self.by_path[up]
            up = up.rpartition("/")[0]
        return next((s for s in self.steps if s.path.startswith(path + "/")), None)

    def loop_until(self, loop_path: str) -> bool:
        node = self.nodes.get(loop_path, {})
        return node.get("type") == "repeat" and not node.get("params", {}).get("times")

    def estimate(self, step: Step, seen: _Timings) -> float:
        """A step's expected duration (s) without the clock walk (a wait until elapsed is done in ``eta``)."""
        if step.type == "wait":
            duration = step.params.get("duration")
            return float(duration) if duration else 0.0
        if step.type == "dispense":
            volume = float(step.params.get("volume") or 0.0)
            return volume / seen.flow(step.params.get("reagent"))
        if step.path in seen.by_path:
            return seen.by_path[step.path]
        if "skill" in step.params or "object" in step.params:
            return seen.motion(step.params.get("skill") or step.type)
        return 0.0

    def eta(self, now_s: float, current: Step | None, current_left_s: float, rounds: dict[str, int],
            run_start_s: float, seen: _Timings) -> tuple[float, bool]:
        """(the clock time the run is expected to end, whether that is only a lower bound)."""
        t = now_s + max(0.0, current_left_s)
        bound = False
        if current is None:
            return t, bound
        if current.until is not None and current.until.get("type") != "elapsed" and current.timeout_s:
            bound = True  # a wait for a reading: it may take up to its timeout
        rest = self.steps[current.index + 1:]
        # a loop the current step is in runs its body again for the rounds it has left
        for loop in reversed(current.loops):
            node = self.nodes.get(loop, {})
            times = node.get("params", {}).get("times")
            body = [s for s in self.steps if loop in s.loops]
            later = [s for s in rest if loop not in s.loops]
            inside = [s for s in rest if loop in s.loops]
            if node.get("type") == "repeat" and times:
                left = int(times) - 1 - rounds.get(loop, 0)
                rest = inside + body * max(0, left) + later
            else:
                if self.loop_until(loop):
                    bound = True
                rest = inside + later
        for s in rest:
            if s.until is not None and s.until.get("type") == "elapsed":
                t = max(t, run_start_s + float(s.until["params"]["at_least"]))
                continue
            if s.until is not None:
                bound = True  # a wait for a reading: not known before it is read
            if s.loops and any(self.loop_until(lp) for lp in s.loops if lp not in current.loops):
                bound = True
            t += self.estimate(s, seen)
        return t, bound


@dataclass
class _Timings:
    """Durations this run has shown: each step's last one, motions by skill, dispense flows by reagent."""

    by_path: dict[str, float] = field(default_factory=dict)
    motions: dict[str, list[float]] = field(default_factory=dict)
    flows: dict[Any, tuple[float, float]] = field(default_factory=dict)  # reagent -> (mL, s)

    def motion(self, skill: str) -> float:
        if self.motions.get(skill):
            values = self.motions[skill]
        else:
            values = [v for vs in self.motions.values() for v in vs]
        return sum(values) / len(values) if values else DEFAULT_MOTION_S

    def flow(self, reagent: str | None) -> float:
        ml, s = self.flows.get(reagent, (0.0, 0.0)) if reagent else (0.0, 0.0)
        if s <= 0:
            ml = sum(v[0] for v in self.flows.values())
            s = sum(v[1] for v in self.flows.values())
        return ml / s if s > 0 and ml > 0 else DEFAULT_FLOW_ML_S


class Console:
    """A run's console. ``mode``: ``human``, ``quiet`` or ``json``. ``live``: draw the status line (None:
    when the console's stream is a terminal). ``color``: None lets rich decide (a terminal, no
    ``NO_COLOR``). Call it with every journal event; call ``status`` after every tick; ``close`` at the end."""

    def __init__(self, mode: str = "human", out: TextIO | None = None, err: TextIO | None = None,
                 live: bool | None = None, color: bool | None = None, width: int | None = None):
        if mode not in ("human", "quiet", "json"):
            raise ValueError(f"console mode {mode!r}: expected human, quiet or json")
        self.mode = mode
        self.out = out if out is not None else sys.stdout
        self.err = err if err is not None else sys.stderr
        self.order: StepOrder | None = None
        self.seen = _Timings()
        self.totals_ml: dict[Any, float] = {}  # reagent -> mL
        self.readings: dict[str, tuple[float, float, str]] = {}  # probe -> (time, value, unit)
        self.history: dict[str, list[tuple[float, float]]] = {}  # probe -> its last readings (time, value)
        self.rounds: dict[str, int] = {}
        self.started: dict[str, float] = {}  # action id -> its start time
        self.wait_deadlines: dict[str, float] = {}  # wait path -> deadline
        self.step_since: dict[str, float] = {}  # step path -> when it became current
        self.run_start_s = 0.0
        self.current: str | None = None
        self.now_s = 0.0
        self.lines: list[str] = []  # every log line printed (plain text)
        self._live = None
        self._gone: set[int] = set()  # the streams whose reader went away (a closed pipe): not written again
        self._last_draw = 0.0
        self._last_took: float | None = None
        self._action_failed: tuple[Any, Any] | None = None  # (path, reason) of the failed action printed last
        if mode == "human":
            # the status line goes on the log's console when that is a terminal (so rich erases and redraws
            # it around every log line), else on err when that is one, else nowhere
            stream = self.out if _isatty(self.out) or not _isatty(self.err) else self.err
            draw = _isatty(stream) if live is None else live
            terminal = True if live and not _isatty(stream) else None  # asked for off a terminal (a test)
            self._log = _rich(self.out, color, width, terminal if stream is self.out else None)
            if draw:
                from rich.live import Live

                status_console = self._log if stream is self.out else _rich(self.err, color, width, terminal)
                # started by the first status (after the tree has started): what is printed before it, a
                # warning or the 3D view's address, needs no erasing
                self._live = Live(console=status_console, auto_refresh=False, transient=True,
                                  redirect_stdout=False, redirect_stderr=False)

    # -- the event stream ---------------------------------------------------------------------------------
    def __call__(self, event: Any) -> None:
        if self.mode == "json":
            line = json.dumps(_as_dict(event), default=str) + "\n"
            self._write(self.out, lambda: (self.out.write(line), self.out.flush()))
            return
        e = _typed(event)
        if e is None:
            return
        self._follow(e)
        text = self._line(e)
        if text is None:
            return
        level, message = text
        if self.mode == "quiet":
            if level == "error":
                self._write(self.err, lambda: print(message, file=self.err, flush=True))
            return
        stamp = f"[{hms(_time(e, self.now_s))}] "
        self.print(stamp + message, style={"error": "bold red", "warn": "yellow", "ok": "green"}.get(level))

    def prime(self, events) -> None:
        """Follow a resumed run's earlier events without printing them: the tree, the totals, the rounds."""
        for event in events:
            e = _typed(event)
            if e is not None:
                self._follow(e)

    def say(self, text: str) -> None:
        """A message to the operator (a pause, a step's prompt): a log line; on stderr in json or quiet mode."""
        if self.mode == "human":
            self.print(text, style="bold")
        else:
            self._write(self.err, lambda: print(text, file=self.err, flush=True))

    def print(self, text: str, style: str | None = None) -> None:
        """A log line (above the status line, which is erased and redrawn around it)."""
        self.lines.append(text)
        if self.mode == "json":
            return
        if self.mode == "quiet":
            return
        live = self._live
        if live is not None and live.is_started and live.console is not self._log:
            # the status line is on stderr's terminal and the log goes to a pipe that may end on that same
            # terminal (| tee run.log): take the status line off before the line is written, and draw it
            # again only at a later status (_REDRAW_S on), once the pipe's reader has printed the line
            self._write(live.console.file, live.stop)
            self._last_draw = time.monotonic()
        self._write(self.out, lambda: (self._log.print(text, style=style, soft_wrap=True), self._log.file.flush()))

    def _write(self, stream, write: Callable[[], object]) -> None:
        """Write to ``stream``, unless its reader has gone (``| head -3`` exited): a closed pipe is not a
        failure of the run, which goes on with its journal; the console just stops writing there."""
        if id(stream) in self._gone:
            return
        try:
            write()
        except BrokenPipeError:
            self._gone.add(id(stream))

    def _follow(self, e: ev.Event) -> None:
        """Keep what the status line and the lines need: totals, readings, rounds, timings, the step."""
        t = _time(e, 0.0)
        self.now_s = max(self.now_s, t)
        if isinstance(e, ev.Tree) and isinstance(e.nodes, list):
            self.order = StepOrder(e.nodes)
        elif isinstance(e, ev.RunStarted):
            self.run_start_s = t
        elif isinstance(e, ev.ActionStarted):
            self.started[e.action_id] = t
            self._enter(e.path or _base(e.action_id), t)
            for loop, n in self._rounds_of(e.action_id).items():
                self.rounds[loop] = n
        elif isinstance(e, ev.ActionFinished):
            began = self.started.pop(e.action_id, None)
            took = None if began is None else t - began
            self._last_took = took
            path = e.path or _base(e.action_id)
            ok = _given(e.ok, True)
            reagent = _given(e.reagent)
            if took is not None and ok:
                self.seen.by_path[path] = took
                if e.kind == "motion":
                    self.seen.motions.setdefault(e.skill or "", []).append(took)
                if e.kind == "dispense" and took > 0:
                    ml, s = self.seen.flows.get(reagent, (0.0, 0.0))
                    self.seen.flows[reagent] = (ml + float(e.volume_ml or 0.0), s + took)
            if e.kind == "dispense" and ok:
                if _given(e.total_ml) is not None:
                    self.totals_ml[reagent] = float(e.total_ml)
                else:
                    self.totals_ml[reagent] = self.totals_ml.get(reagent, 0.0) + float(e.volume_ml or 0)
        elif isinstance(e, ev.DispenseCancelled):
            reagent = _given(e.reagent)
            self.totals_ml[reagent] = self.totals_ml.get(reagent, 0.0) + float(e.volume_ml or 0.0)
        elif isinstance(e, ev.WaitStarted):
            path = _base(e.wait_id)
            self.wait_deadlines[path] = float(e.deadline)
            self._enter(path, t)
        elif isinstance(e, ev.Measurement) and e.probe:
            reading = (float(_given(e.time_s, t)), float(e.value), _given(e.unit, ""))
            self.readings[e.probe] = reading
            history = self.history.setdefault(e.probe, [])
            history.append(reading[:2])
            del history[:-_RATE_READINGS]
            if e.action_id:
                self._enter(_base(e.action_id), t)
            elif e.source == "condition" and self.order is not None:
                self._enter_wait_for(e.probe, t)
        elif isinstance(e, ev.NodeFinished) and self.order is not None:
            step = self.order.by_path.get(_given(e.path, ""))
            if step is not None and step.path in self.step_since and step.path not in self.seen.by_path \
                    and e.status == "SUCCESS":
                self.seen.by_path[step.path] = t - self.step_since[step.path]
    def _rounds_of(self, action_id: str) -> dict[str, int]:
        """The loops' rounds an action id carries (``root/10/repeat/0#r12`` -> {``root/10``: 12})."""
        step = self.order.step_of(action_id) if self.order is not None else None
        _, sep, rounds = str(action_id).partition("#")
        if step is None or not sep:
            return {}
        numbers = [int(x) for x in re.findall(r"r(\d+)", rounds)]
        return dict(zip(step.loops, numbers))

    def _enter(self, path: str, t: float) -> None:
        if path != self.current:
            self.current = path
            self.step_since[path] = t

    def _enter_wait_for(self, probe: str, t: float) -> None:
        """A condition's reading without a node path: the current step, or the next wait on that probe."""
        assert self.order is not None
        current = self.order.step_of(self.current) if self.current else None
        if current is not None and current.until is not None:
            return
        start = current.index + 1 if current is not None else 0
        for s in self.order.steps[start:]:
            if s.until is not None and s.until.get("params", {}).get("probe") == probe:
                self._enter(s.path, t)
                return
            if s.type != "wait":
                return  # not the next step: a guard's or a loop's check, the step stays

    def _step_name(self, path: str) -> str:
        step = self.order.step_of(path) if self.order is not None else None
        return step.name if step is not None else path

    def _line(self, e: ev.Event) -> tuple[str, str] | None:
        """(level, text) of an event worth a line, None for the others."""
        if isinstance(e, ev.ActionStarted):
            if e.kind == "motion":  # a motion is seen as it starts
                return "info", self._step_name(e.path or _base(e.action_id))
            return None
        if isinstance(e, ev.ActionFinished):
            return self._action_line(e)
        if isinstance(e, ev.Measurement):
            if e.source != "condition":
                return "info", f"{self._step_name(_base(_given(e.action_id, '')))}: {self._reading(e)}"
            return None
        if isinstance(e, ev.WaitStarted):
            path = _base(e.wait_id)
            length = float(e.deadline) - _time(e, 0.0)
            return "info", f"{self._step_name(path)}: waiting {hms(length)} (until {hms(e.deadline)})"
        if isinstance(e, ev.NodeFinished):
            return self._node_line(e)
        if isinstance(e, ev.LeafFailed):
            if self._under_retry(_given(e.path, "")):
                return None  # its node_finished says "retry n/m: reason"
            if self._action_failed == (_given(e.path), _given(e.reason)):
                return None  # its action's end said it, with the same reason
            return "error", f"{self._step_name(_given(e.path, ''))} failed: {_given(e.reason, '')}"
        if isinstance(e, ev.Check):
            if e.status != "SUCCESS":
                return None
            loop = _base(e.check_id).rpartition("/")[0]
            rounds = _last_round(e.check_id)
            name = (self.order.nodes.get(loop, {}).get("name") if self.order else None) or loop
            return "ok", f"{name}: {_given(e.detail, '')} after {rounds or 0} rounds"
        if isinstance(e, ev.DispenseCancelled):
            reagent = _given(e.reagent)
            return "warn", (f"{reagent} dose cut: {float(e.volume_ml or 0):.2f} of "
                            f"{_given(e.requested_ml)} mL delivered{' (estimated)' if e.estimated else ''}; "
                            f"total {self.totals_ml.get(reagent, 0.0):.2f} mL")
        if isinstance(e, ev.Spill):
            return "error", (f"spill: {float(e.volume_ml or 0):.1f} mL, {_given(e.reason)} at "
                             f"{_given(e.source)}")
        if isinstance(e, ev.CameraDrift):
            return "warn", f"camera drift: {_given(e.warning)}"
        if isinstance(e, ev.FaultInjected):
            return "warn", f"fault injected: {_given(e.fault)}"
        if isinstance(e, ev.FaultUnavailable):
            return "warn", f"fault {_given(e.fault)} not injected: {_given(e.reason, '')}"
        if isinstance(e, ev.Paused):
            return "warn", f"paused ({_given(e.reason, '')})"
        if isinstance(e, ev.Unpaused):
            return "info", "going on"
        if isinstance(e, ev.RunResumed):
            return "info", f"resumed from t={hms(_given(e.from_time, 0))}"
        if isinstance(e, ev.Error):
            return "error", f"error: {_given(e.reason, '')}"
        if isinstance(e, ev.RunFinished):
            status = _given(e.status)
            reason = f": {e.reason}" if e.reason else ""
            return ("ok" if status == "success" else "error"), f"run {status}{reason}"
        return None

    def _reading(self, e: ev.Measurement) -> str:
        value, unit = float(e.value), _given(e.unit, "")
        if e.kind == "ph":
            text = f"pH {value:.2f}"
            if _given(e.temperature_C) not in (None, ""):
                text += f" at {float(e.temperature_C):.1f} degC"
            if e.titrant:
                text += f" ({e.titrant} {float(e.total_dispensed_ml or 0):.1f} mL)"
            return text
        return f"{value:.1f} {unit}".strip()

    def _action_line(self, e: ev.ActionFinished) -> tuple[str, str] | None:
        path = e.path or _base(e.action_id)
        name = self._step_name(path)
        took = self._last_took  # set by _follow from its action_started
        after = f" ({took:.1f} s)" if took is not None and e.kind in ("motion", "dispense") else ""
        if not _given(e.ok, True):
            if self._under_retry(path):
                return None  # its node_finished says "retry n/m: reason", not the leaf's name again
            self._action_failed = (path, _given(e.reason))
            return "error", f"{name} failed: {_given(e.reason, '')}"
        kind = e.kind
        if kind == "motion":
            return None  # its line was printed as it started
        if kind == "dispense":
            reagent = _given(e.reagent)
            return "info", (f"{name}: {float(e.volume_ml or 0):.2f} mL delivered, {reagent} total "
                            f"{self.totals_ml.get(reagent, 0.0):.2f} mL{after}")
        if kind == "image":
            text = f"{name}: {_given(e.file, '')}"
            if _given(e.delta_e) is not None:
                text += (f", delta E (CIEDE2000) {float(e.delta_e):.1f} from the first image, L*a*b* "
                         f"({float(e.L):.1f}, {float(e.a):.1f}, {float(e.b):.1f})")
            return "info", text
        if kind == "relay":
            return "info", f"relay {_given(e.relay)} {'on' if e.on else 'off'}"
        return "info", f"{name}{after}"

    def _under_retry(self, path: str) -> bool:
        if self.order is None:
            return False
        parent = self.order.nodes.get(self.order.nodes.get(path, {}).get("parent"))
        return parent is not None and parent.get("type") == "retry"

    def _node_line(self, e: ev.NodeFinished) -> tuple[str, str] | None:
        if self.order is None:
            return None
        path = _given(e.path, "")
        node = self.order.nodes.get(path, {})
        if e.status == "FAILURE" and self._under_retry(path):
            retry = self.order.nodes[node["parent"]]
            times = int(retry["params"].get("times") or 0)
            attempt = (_last_round(e.node_id) or 0) + 1
            if attempt >= times:
                return None  # the retry's own node_finished says it failed every attempt
            return "warn", f"{node.get('name')}: retry {attempt + 1}/{times}: {_given(e.reason, '')}"
        if e.status == "FAILURE" and node.get("type") == "retry":
            return "error", f"{node.get('name')}: {_given(e.reason, '')}"
        step = self.order.by_path.get(path)
        if step is not None and step.type == "wait" and step.until is not None and e.status == "SUCCESS":
            since = self.step_since.get(step.path)
            value = self._condition_value(step)
            took = f" after {hms(_time(e, 0.0) - since)}" if since is not None else ""
            return "ok", f"{self._wait_label(step)}: reached{(' ' + value) if value else ''}{took}"
        if e.status == "FAILURE" and node.get("type") == "timeout":
            return "error", f"{node.get('name')}: {_given(e.reason, 'timed out')}"
        return None

    def _wait_label(self, step: Step) -> str:
        parent = self.order.nodes.get(self.order.nodes.get(step.path, {}).get("parent"), {}) if self.order else {}
        return str(parent.get("name")) if parent.get("type") == "timeout" else step.name

    def _condition_value(self, step: Step) -> str:
        until = step.until or {}
        probe = until.get("params", {}).get("probe")
        if probe in self.readings:
            _, value, unit = self.readings[probe]
            return f"{value:.2f} pH" if unit == "pH" else f"{value:.1f} {unit}"
        return ""

    # -- the status line ----------------------------------------------------------------------------------
    def status(self, tick: TickStatus) -> None:
        """After every tick: the clock time and the running leaf; redraws the status line (rate-limited)."""
        self.now_s = max(self.now_s, tick.now_s)
        if tick.path is not None:
            self._enter(_base(tick.path), tick.now_s)
        if self._live is None:
            return
        if time.monotonic() - self._last_draw < _REDRAW_S:
            return
        self._last_draw = time.monotonic()
        live = self._live
        stream = live.console.file

        def draw() -> None:
            if not live.is_started:
                live.start()
            live.update(self.status_line(), refresh=True)

        self._write(stream, draw)
        if id(stream) in self._gone:  # the terminal went away: no status line any more
            self._live = None

    def status_line(self) -> str:
        """``step N of M · round r · t=H:MM:SS · ETA ... · path name: detail``."""
        now = self.now_s
        parts = []
        order = self.order
        step = order.step_of(self.current) if order is not None and self.current else None
        if order is not None and len(order):
            parts.append(f"step {step.index + 1 if step else 0} of {len(order)}")
            if step is not None and step.loops:
                loop = step.loops[0]
                params = order.nodes.get(loop, {}).get("params", {})
                most = params.get("times") or params.get("at_most")
                limit = f" of {'' if params.get('times') else '<='}{most}" if most else ""
                parts.append(f"round {self.rounds.get(loop, 0) + 1}{limit}")
        parts.append(f"t={hms(now)}")
        left, detail = self._current_left(step, now)
        if order is not None and step is not None:
            end, bound = order.eta(now, step, left if left is not None else 0.0, self.rounds,
                                        self.run_start_s, self.seen)
            parts.append(f"ETA {hms(end)}{'+' if bound else ''} (in {hms(end - now)}{'+' if bound else ''})")
        if step is not None:
            parts.append(f"{step.path} {self._wait_label(step) if step.type == 'wait' else step.name}"
                         + (f": {detail}" if detail else ""))
        return "  ".join(parts)

    def _current_left(self, step: Step | None, now: float) -> tuple[float | None, str]:
        """(the time the current step has left, if known; what it shows: a wait's value and target)."""
        if step is None:
            return None, ""
        since = self.step_since.get(step.path, now)
        if step.type == "wait":
            if step.path in self.wait_deadlines and step.until is None:
                left = self.wait_deadlines[step.path] - now
                return left, f"{hms(left)} left"
            until = step.until or {}
            params = until.get("params", {})
            if until.get("type") == "elapsed":
                left = self.run_start_s + float(params.get("at_least", 0.0)) - now
                return left, f"{hms(left)} left"
            value = self._condition_value(step)
            target = params.get("value")
            unit = "degC" if "temperature" in str(until.get("type")) else "pH" if "ph" in str(until.get("type")) else ""
            text = f"{value or '?'} (target {target:g} {unit})".replace("  ", " ") if target is not None else value
            limit = since + step.timeout_s - now if step.timeout_s else None
            guess = self._rate_guess(params.get("probe"), target, since)
            if guess is not None:
                left_s, rate = guess
                if limit is not None:
                    left_s = min(left_s, max(0.0, limit))
                text += f", about {hms(left_s)} at {rate * 60:+.2f} {unit}/min"
            if limit is not None:
                text += f", at most {hms(limit)} left"
            return (guess[0] if guess is not None else 0.0), text
        expected = self.order.estimate(step, self.seen) if self.order is not None else 0.0
        return max(0.0, expected - (now - since)), ""

    def _rate_guess(self, probe, target, since: float) -> tuple[float, float] | None:
        """(the time until ``probe`` reaches ``target`` at the rate of its readings of this wait, that
        rate per s), None before two readings a minute apart or when it is not moving towards it."""
        history = [r for r in self.history.get(probe, []) if r[0] >= since]
        if target is None or len(history) < 2 or history[-1][0] - history[0][0] < 30.0:
            return None
        (t0, v0), (t1, v1) = history[0], history[-1]
        rate = (v1 - v0) / (t1 - t0)
        gap = float(target) - v1
        if gap == 0 or rate == 0 or (gap > 0) != (rate > 0):
            return None
        return gap / rate, rate

    def close(self) -> None:
        live = self._live
        if live is not None:
            if live.is_started:
                self._write(live.console.file, live.stop)
            self._live = None


def _rich(file, color: bool | None, width: int | None, terminal: bool | None):
    """A rich console on ``file`` that prints text as it is (no markup, no highlighting, no wrapping).
    ``color`` None: rich decides (a terminal, and no ``NO_COLOR`` in the environment)."""
    from rich.console import Console as RichConsole

    class _Console(RichConsole):
        def on_broken_pipe(self) -> None:  # rich's own exits the process (SystemExit(1)) mid-run
            self.quiet = True
            raise BrokenPipeError(32, "Broken pipe")  # Console._write stops writing to this stream

    return _Console(file=file, highlight=False, markup=False, emoji=False, soft_wrap=True,
                       width=width or (100 if terminal else None),
                       force_terminal=terminal if color is None else (terminal or color or None),
                       no_color=None if color is None else not color)


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class StepGate:
    """``--step``: a pause hook (``Runner.pause_control``) that holds the run before each world-changing
    action starts and asks for a key press: Enter starts it, ``q`` (or the end of the input) stops the run.

    It keeps ``ctx.pausing`` set, so a leaf that would start an action defers it (and says
    ``feedback_message == "paused"``); when one is waiting, it asks, then lifts the pause until that
    leaf's ``action_started`` (``on_event``) or the end of the tick. Waits, measures and conditions run
    freely. (Do subscribe ``on_event``: without it, actions started within one tick share a key press.)"""

    def __init__(self, ctx, root, read_line: Callable[[], str] | None = None, say: Callable[[str], None] | None = None):
        self.ctx, self.root = ctx, root
        self.read_line = read_line or sys.stdin.readline
        self.say = say or (lambda text: print(text, file=sys.stdout, flush=True))
        self.stop = False  # the operator said q: the runner's stop_requested should read it
        self.presses = 0
        ctx.pausing = True

    def waiting(self) -> list:
        """The leaves holding back an action start (deferred by the pause)."""
        from py_trees.common import Status

        from bt_lab.tree.leaves import BenchLeaf

        return [n for n in self.root.iterate() if isinstance(n, BenchLeaf) and n.status == Status.RUNNING
                and n.action_kind is not None and n.feedback_message == "paused"]

    def on_event(self, event: Any) -> None:
        """A subscriber of the journal's events: an action that starts closes the gate at once, so a
        second one in the same tick (after a relay that switched at once) waits for its own key press."""
        if isinstance(_typed(event), ev.ActionStarted):
            self.ctx.pausing = True

    def __call__(self, runner=None) -> None:
        # the tick just gone started the released action (or failed to), or a Ctrl-C pause lifted its
        # own hold: hold the next one
        self.ctx.pausing = True
        if self.stop:
            return
        waiting = self.waiting()
        if not waiting:
            return
        self.say(f"next: {waiting[0].name}   [Enter] start it, q to stop")
        line = self.read_line()
        self.presses += 1
        if line == "" or line.strip().lower() == "q":
            self.stop = True
            return
        self.ctx.pausing = False
