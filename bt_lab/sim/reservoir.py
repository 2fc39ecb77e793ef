"""Gravity-fed reagent reservoirs: how much flows while a valve is open.

Model (Torricelli, straight-walled reservoir):

    Q(V) = Q_ref * sqrt((V + H) / (V_ref + H))      for V > 0, else 0

- V is the liquid volume above the outlet in mL (the lab file's ``reservoir.volume``);
  with straight walls the head above the outlet is proportional to V.
- Q_ref is the true flow in mL/s at fill V_ref.
- H ("head_ml") is extra head below the reservoir floor (a drop tube down to the
  valve), written as the reservoir volume of the same height; H = 0 puts the valve at
  the outlet, and the flow then falls to zero with the fill.
- ``dead_volume_ml`` sits below the outlet and is never delivered; it only counts
  towards the capacity.

With u = sqrt(V + H) the model gives du/dt = -c/2, c = Q_ref / sqrt(V_ref + H), so an
opening of t seconds is integrated exactly:  V(t) = (sqrt(V0 + H) - c t / 2)^2 - H,
clipped at V = 0 (the reservoir has run dry).

The true parameters of a simulated reservoir may differ a little from the lab file's
calibration (``GravityReservoir.from_calibration(..., flow_error=0.02)``), so that the
driver's compensation is tested against a model it does not know exactly.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

from bt_lab.clock import Clock, WallClock

__all__ = ["GravityReservoir", "drain_volume_ml"]


def drain_volume_ml(volume_ml: float, seconds: float, flow_ml_per_s: float, at_volume_ml: float,
                    head_ml: float = 0.0) -> float:
    """The fill (mL above the outlet) left after the valve stood open ``seconds``."""
    if seconds <= 0 or volume_ml <= 0:
        return max(volume_ml, 0.0)
    c = flow_ml_per_s / math.sqrt(at_volume_ml + head_ml)
    u = math.sqrt(volume_ml + head_ml) - 0.5 * c * seconds
    if u <= math.sqrt(head_ml):
        return 0.0
    return max(u * u - head_ml, 0.0)


class GravityReservoir:
    """One reagent reservoir feeding one valve by gravity.

    Args:
        volume_ml: the fill above the outlet now.
        flow_ml_per_s, at_volume_ml: the *true* flow at a given fill.
        capacity_ml: the most it holds (dead volume included); None for no limit.
        head_ml: head below the reservoir floor, as reservoir volume (see module doc).
        dead_volume_ml: liquid below the outlet, never delivered.
        clock: ``now()`` in seconds, to read the fill while a valve is open.

    Feed it valve events with ``valve_changed(on, at)``, or subscribe ``listener(channel)``
    to an ArduinoEmulator's ``on_change``.  Thread-safe (the emulator calls from its thread).
    """

    def __init__(self, volume_ml: float, flow_ml_per_s: float, at_volume_ml: float, *,
                 capacity_ml: float | None = None, head_ml: float = 0.0, dead_volume_ml: float = 0.0,
                 clock: Clock | None = None):
        if flow_ml_per_s <= 0 or at_volume_ml <= 0:
            raise ValueError("flow_ml_per_s and at_volume_ml must be positive")
        if volume_ml < 0 or head_ml < 0 or dead_volume_ml < 0:
            raise ValueError("volumes must not be negative")
        if capacity_ml is not None and volume_ml + dead_volume_ml > capacity_ml:
            raise ValueError(f"{volume_ml} mL + {dead_volume_ml} mL dead volume exceeds the capacity {capacity_ml} mL")
        self.flow_ml_per_s = float(flow_ml_per_s)
        self.at_volume_ml = float(at_volume_ml)
        self.capacity_ml = capacity_ml
        self.head_ml = float(head_ml)
        self.dead_volume_ml = float(dead_volume_ml)
        self.clock = clock if clock is not None else WallClock()
        self.delivered_ml = 0.0      # everything that has left through the valve
        self.open_seconds = 0.0      # total time the valve stood open
        self._volume = float(volume_ml)  # at self._since
        self._open = False
        self._since = 0.0
        self._taken = 0.0
        self._lock = threading.Lock()

    @classmethod
    def from_calibration(cls, flow_ml_per_s: float, at_volume_ml: float, volume_ml: float, *,
                         flow_error: float = 0.0, head_ml: float = 0.0, **kwargs) -> GravityReservoir:
        """A reservoir whose true flow is the calibrated one times (1 + flow_error)."""
        return cls(volume_ml, flow_ml_per_s * (1.0 + flow_error), at_volume_ml, head_ml=head_ml, **kwargs)

    def flow_at(self, volume_ml: float) -> float:
        """The true flow in mL/s at a fill of ``volume_ml`` above the outlet."""
        if volume_ml <= 0:
            return 0.0
        return self.flow_ml_per_s * math.sqrt((volume_ml + self.head_ml) / (self.at_volume_ml + self.head_ml))

    @property
    def is_open(self) -> bool:
        return self._open

    def volume_at(self, at: float) -> float:
        """The fill above the outlet at clock time ``at`` (not before the last event)."""
        with self._lock:
            return self._volume_at(at)

    @property
    def volume_ml(self) -> float:
        """The fill above the outlet now."""
        return self.volume_at(self.clock.now())

    def _volume_at(self, at: float) -> float:
        if not self._open:
            return self._volume
        return drain_volume_ml(self._volume, at - self._since, self.flow_ml_per_s, self.at_volume_ml, self.head_ml)

    def valve_changed(self, on: bool, at: float) -> None:
        """The valve opened (``on``) or closed at clock time ``at``."""
        with self._lock:
            if self._open:
                at = max(at, self._since)
                left = self._volume_at(at)
                self.delivered_ml += self._volume - left
                self.open_seconds += at - self._since
                self._volume = left
            self._open = bool(on)
            self._since = at

    def listener(self, channel: int) -> Callable[[str, int, bool, float], None]:
        """A callback for ``ArduinoEmulator.on_change`` that follows valve ``channel``."""

        def on_change(kind: str, ch: int, on: bool, at: float) -> None:
            if kind == "valve" and ch == channel:
                self.valve_changed(on, at)

        return on_change

    def take_delivered(self) -> float:
        """mL delivered (by closed openings) since the last call: what reached the vessel."""
        with self._lock:
            new = self.delivered_ml - self._taken
            self._taken = self.delivered_ml
            return new

    def refill(self, volume_ml: float) -> None:
        """Sets the fill above the outlet (a person topped it up)."""
        with self._lock:
            if self.capacity_ml is not None and volume_ml + self.dead_volume_ml > self.capacity_ml:
                raise ValueError(f"{volume_ml} mL does not fit in {self.capacity_ml} mL")
            if self._open:
                raise RuntimeError("refilling while the valve is open")
            self._volume = float(volume_ml)
