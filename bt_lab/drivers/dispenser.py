"""Gravity-fed reagent dispensers: a volume in mL becomes valve opening time.

A dispenser is a reservoir above a solenoid valve.  The lab file gives its calibration
as a flow at a fill level (``calibration: {flow: 0.80 mL/s, at_volume: 400 mL}``) and
its current fill above the outlet (``reservoir: {volume: 400 mL}``).  Because the feed
is gravity-driven, the flow falls as the reservoir empties.  For a straight-walled
reservoir the head is proportional to the fill V, and Torricelli gives

    Q(V) = Q_cal * sqrt(V / V_cal).

Integrating dV/dt = -Q(V) (sqrt(V) falls linearly in time), delivering dV from a fill
V0 takes

    t = 2 sqrt(V_cal) / Q_cal * (sqrt(V0) - sqrt(V0 - dV)).

``Dispenser`` uses this and tracks the fill after every dose (``GravityFeed``).  The
uncompensated alternative, t = dV / Q_cal (``ConstantFlow``), under-delivers more and
more as the reservoir drains; tests/test_dispenser.py shows both.  docs/dispensers.md
says how to calibrate.

Units: mL, mL/s, seconds; valve openings are whole milliseconds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from bt_lab.clock import Clock, WallClock

__all__ = [
    "Calibration",
    "calibration_from_weighing",
    "GravityFeed",
    "ConstantFlow",
    "Dispenser",
    "DispenseError",
    "DispenseRefused",
]


class Valves(Protocol):
    """What a dispenser needs from the I/O board (``bt_lab.drivers.arduino.Arduino``)."""

    valve_cap_ms: int

    def open_valve(self, channel: int, ms: int) -> None: ...

    def close_valve(self, channel: int) -> None: ...

    def status(self) -> dict: ...


class DispenseError(Exception):
    """A dispense went wrong; the message says what is known about the volume."""


class DispenseRefused(DispenseError, ValueError):
    """A dispense was refused before anything was opened."""


@dataclass(frozen=True)
class Calibration:
    """Measured flow ``flow_ml_per_s`` at a fill of ``at_volume_ml`` above the outlet."""

    flow_ml_per_s: float
    at_volume_ml: float

    def __post_init__(self):
        if not (self.flow_ml_per_s > 0 and math.isfinite(self.flow_ml_per_s)):
            raise ValueError(f"calibration flow must be positive, got {self.flow_ml_per_s} mL/s")
        if not (self.at_volume_ml > 0 and math.isfinite(self.at_volume_ml)):
            raise ValueError(f"calibration fill must be positive, got {self.at_volume_ml} mL")


def calibration_from_weighing(delivered_ml: float, open_s: float, fill_ml: float) -> Calibration:
    """The calibration from one timed opening: ``delivered_ml`` came out in ``open_s``
    seconds, starting from ``fill_ml`` above the outlet.

    Exact under the gravity model (the fill falls during the opening):
    Q_cal = 2 sqrt(V0) (sqrt(V0) - sqrt(V0 - dV)) / t at V_cal = V0.
    """
    if not 0 < delivered_ml < fill_ml:
        raise ValueError(f"delivered volume must be between 0 and the fill {fill_ml} mL, got {delivered_ml} mL")
    if open_s <= 0:
        raise ValueError(f"opening must be positive, got {open_s} s")
    root = math.sqrt(fill_ml)
    flow = 2.0 * root * (root - math.sqrt(fill_ml - delivered_ml)) / open_s
    return Calibration(flow_ml_per_s=flow, at_volume_ml=fill_ml)


class GravityFeed:
    """Flow of a straight-walled gravity-fed reservoir: Q(V) = Q_cal sqrt(V / V_cal)."""

    def __init__(self, calibration: Calibration):
        self.calibration = calibration
        self._k = calibration.flow_ml_per_s / (2.0 * math.sqrt(calibration.at_volume_ml))  # d sqrt(V)/dt

    def flow_ml_per_s(self, fill_ml: float) -> float:
        cal = self.calibration
        return cal.flow_ml_per_s * math.sqrt(max(fill_ml, 0.0) / cal.at_volume_ml)

    def open_time_s(self, fill_ml: float, volume_ml: float) -> float:
        """Seconds of opening that deliver ``volume_ml`` from ``fill_ml``."""
        return (math.sqrt(fill_ml) - math.sqrt(max(fill_ml - volume_ml, 0.0))) / self._k

    def delivered_ml(self, fill_ml: float, open_s: float) -> float:
        """mL that ``open_s`` seconds of opening deliver from ``fill_ml``."""
        root = max(math.sqrt(max(fill_ml, 0.0)) - self._k * max(open_s, 0.0), 0.0)
        return fill_ml - root * root


class ConstantFlow:
    """A flow that ignores the fill: Q = Q_cal.  The uncompensated, drifting model."""

    def __init__(self, calibration: Calibration):
        self.calibration = calibration

    def flow_ml_per_s(self, fill_ml: float) -> float:
        return self.calibration.flow_ml_per_s if fill_ml > 0 else 0.0

    def open_time_s(self, fill_ml: float, volume_ml: float) -> float:
        return volume_ml / self.calibration.flow_ml_per_s

    def delivered_ml(self, fill_ml: float, open_s: float) -> float:
        return min(self.calibration.flow_ml_per_s * max(open_s, 0.0), max(fill_ml, 0.0))


def split_opening(total_ms: int, cap_ms: int) -> list[int]:
    """``total_ms`` as the fewest openings of at most ``cap_ms``, as equal as can be."""
    if total_ms <= 0:
        return []
    n = -(-total_ms // cap_ms)
    base, extra = divmod(total_ms, n)
    return [base + 1 if i < extra else base for i in range(n)]


@runtime_checkable
class FlowModel(Protocol):
    """What a dispenser asks of its flow model (``GravityFeed``, ``ConstantFlow``)."""

    def open_time_s(self, fill_ml: float, volume_ml: float) -> float: ...

    def delivered_ml(self, fill_ml: float, open_s: float) -> float: ...


class Dispenser:
    """One reagent dispenser: a valve channel, a flow model and the tracked fill.

    Non-blocking: ``start(volume_ml)`` opens the valve and returns; ``poll()`` returns
    True once the dose is complete and the valve is confirmed closed; ``cancel()``
    closes the valve now.  Openings longer than the firmware cap are sent as several
    consecutive openings.  ``start`` costs two serial round trips, ``poll`` at most one.
    If ``start`` raises an ArduinoError the valve state is unknown, but the firmware
    closes it by itself after the requested opening at the latest.

    Args:
        valves: the I/O board (``Arduino``), or anything with its valve methods.
        channel: valve channel of this dispenser.
        flow: a calibration (``Calibration`` or the lab file's; then Q(V) = Q_cal sqrt(V / V_cal))
            or a flow model (``GravityFeed``, ``ConstantFlow``).
        fill_ml: the fill above the outlet now (the lab file's reservoir volume).
        clock: ``now()`` in seconds (default: wall).
        name: the reagent, for messages.
        settle_s: how long past its planned end a valve may still report open.
    """

    def __init__(self, valves: Valves, channel: int, flow: Calibration | FlowModel,
                 fill_ml: float, *, clock: Clock | None = None, name: str = "", settle_s: float = 0.5):
        if fill_ml < 0:
            raise ValueError(f"fill must not be negative, got {fill_ml} mL")
        self.valves = valves
        self.channel = int(channel)
        self.model: FlowModel
        if isinstance(flow, FlowModel):
            self.model = flow
        else:  # a Calibration, or the lab file's (bt_lab.config.lab.Calibration has the same fields)
            self.model = GravityFeed(Calibration(float(flow.flow_ml_per_s), float(flow.at_volume_ml)))
        self.clock = clock if clock is not None else WallClock()
        self.name = name or f"valve {channel}"
        self.settle_s = float(settle_s)
        self.fill_ml = float(fill_ml)      # tracked estimate of the fill above the outlet
        self.last_volume_ml = 0.0          # what the last finished or cancelled dose delivered (model)
        self.last_open_ms = 0              # its total opening
        self._plan: list[int] = []         # openings still to send after the current one
        self._dose_ms = 0
        self._dose_fill = 0.0
        self._done_ms = 0                  # ms of openings already finished in this dose
        self._current_ms = 0
        self._current_start = 0.0
        self._deadline: float | None = None
        self._trips_at_start = 0
        self._busy = False
        #: called as ``on_valve(event, **fields)`` just before an opening is sent (``valve_open``: ``ms``,
        #: ``before_ml`` and ``up_to_ml``, the dose's volume before it and if it runs to its end), once the
        #: board confirmed it (``valve_opened``) and once a closing is known (``valve_closed``: ``by``
        #: host|board, ``delivered_ml``), so that a journal can rebuild a dose
        self.on_valve: Callable[..., None] | None = None

    @property
    def busy(self) -> bool:
        return self._busy

    def next_deadline(self) -> float | None:
        """The clock time at which ``poll`` has something to do, or None when idle."""
        return self._deadline if self._busy else None

    def open_time_s(self, volume_ml: float) -> float:
        """The opening that ``volume_ml`` needs from the tracked fill."""
        return self.model.open_time_s(self.fill_ml, volume_ml)

    def start(self, volume_ml: float) -> None:
        """Starts dispensing ``volume_ml``; raises DispenseRefused if it cannot."""
        if self._busy:
            raise DispenseRefused(f"{self.name}: a dose is already running")
        if not (volume_ml > 0 and math.isfinite(volume_ml)):
            raise DispenseRefused(f"{self.name}: volume must be positive, got {volume_ml} mL")
        if volume_ml > self.fill_ml:
            raise DispenseRefused(
                f"{self.name}: {volume_ml:g} mL asked but only {self.fill_ml:.2f} mL left above the outlet; refill it"
            )
        total_ms = int(round(self.open_time_s(volume_ml) * 1000.0))
        if total_ms < 1:
            raise DispenseRefused(f"{self.name}: {volume_ml:g} mL is less than 1 ms of flow")
        cap = int(getattr(self.valves, "valve_cap_ms", 0) or 0)
        if cap < 1:
            cap = int(self.valves.status()["valve_cap_ms"])
        self._trips_at_start = int(self.valves.status().get("watchdog_trips", 0))
        plan = split_opening(total_ms, cap)
        self._dose_ms = total_ms
        self._dose_fill = self.fill_ml
        self._done_ms = 0
        self._plan = plan[1:]
        self._open(plan[0])
        self._busy = True

    def poll(self) -> bool:
        """Advances the dose; True when it is complete (and the valve closed) or idle."""
        if not self._busy:
            return True
        now = self.clock.now()
        if now < self._current_start + self._current_ms / 1000.0:
            return False
        if self._plan:
            self._done_ms += self._current_ms
            self._open(self._plan.pop(0))  # re-arms the valve if it has not closed yet
            return False
        status = self.valves.status()
        if status["valves"][self.channel]:
            end = self._current_start + self._current_ms / 1000.0
            if now <= end + self.settle_s:
                self._deadline = now + max(status["valve_ms_left"][self.channel], 1) / 1000.0
                return False
            self.valves.close_valve(self.channel)
            # it flowed until this close, not only for its planned opening: count the whole time
            overrun_ms = int(math.ceil((self.clock.now() - self._current_start) * 1000.0))
            self._finish(max(self._dose_ms, self._done_ms + overrun_ms))
            self._tell("valve_closed", by="host", delivered_ml=self.last_volume_ml)
            raise DispenseError(f"{self.name}: the valve was still open {now - end:.2f} s after its end; closed it "
                               f"(up to {self.last_volume_ml:.2f} mL delivered, check the vessel)")
        self._finish(self._dose_ms)
        self._tell("valve_closed", by="board", delivered_ml=self.last_volume_ml)
        if int(status.get("watchdog_trips", 0)) != self._trips_at_start:
            raise DispenseError(
                f"{self.name}: the firmware watchdog fired during the dose; up to {self.last_volume_ml:.2f} mL "
                "may have been delivered, check the vessel"
            )
        return True

    def cancel(self) -> float:
        """Closes the valve now; returns the mL the model says were delivered."""
        if not self._busy:
            return 0.0
        try:
            self.valves.close_valve(self.channel)
        finally:
            elapsed_ms = int(round((self.clock.now() - self._current_start) * 1000.0))
            self._finish(self._done_ms + min(max(elapsed_ms, 0), self._current_ms))
        self._tell("valve_closed", by="host", delivered_ml=self.last_volume_ml)
        return self.last_volume_ml

    def refill(self, fill_ml: float) -> None:
        """Sets the tracked fill after a person topped the reservoir up."""
        if self._busy:
            raise DispenseRefused(f"{self.name}: cannot refill while dispensing")
        if fill_ml < 0:
            raise ValueError(f"fill must not be negative, got {fill_ml} mL")
        self.fill_ml = float(fill_ml)

    def _tell(self, event: str, **fields) -> None:
        if self.on_valve is not None:
            self.on_valve(event, channel=self.channel, **fields)

    def _open(self, ms: int) -> None:
        up_to = self.model.delivered_ml(self._dose_fill, (self._done_ms + ms) / 1000.0)
        before = self.model.delivered_ml(self._dose_fill, self._done_ms / 1000.0)
        self._tell("valve_open", ms=int(ms), dose_fill_ml=self._dose_fill, open_before_ms=self._done_ms,
                   before_ml=before, up_to_ml=up_to)
        self.valves.open_valve(self.channel, ms)
        self._tell("valve_opened", ms=int(ms))  # the board confirmed it: the opening is certain
        self._current_start = self.clock.now()
        self._current_ms = ms
        self._deadline = self._current_start + ms / 1000.0

    def _finish(self, open_ms: int) -> None:
        delivered = self.model.delivered_ml(self._dose_fill, open_ms / 1000.0)
        self.fill_ml = max(self._dose_fill - delivered, 0.0)
        self.last_volume_ml = delivered
        self.last_open_ms = open_ms
        self._busy = False
        self._deadline = None
        self._plan = []
