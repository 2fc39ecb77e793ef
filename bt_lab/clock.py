"""One clock for a run: leaves, decorators, simulators and the journal all read time from it.

Every clock has ``now() -> float`` (seconds since the run's start). Three kinds:

- ``SimulatedClock``: time moves only when the runner moves it. While every running leaf only waits,
  the runner jumps it to the next deadline, so a 5-hour protocol runs in seconds and tests are exact.
- ``ScaledClock``: simulated time running at ``speed`` times wall time (``bt-lab run --speed``), for
  watching a run and for tests that interrupt one.
- ``WallClock``: real time (``--realtime``, and real hardware).

``sleep_until(t)`` lets the runner wait: a simulated clock jumps, the others sleep in real time.
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod

__all__ = ["Clock", "SimulatedClock", "ScaledClock", "WallClock", "hms"]


class Clock(ABC):
    """The interface: ``now()`` in seconds, ``sleep_until(t)``, ``jumps`` (whether it can skip ahead: its
    ``sleep_until`` returns at once, the clock moved to ``t``) and ``speed`` (lab seconds per wall second
    while it sleeps in real time)."""

    jumps: bool = False
    speed: float = 1.0

    @abstractmethod
    def now(self) -> float: ...

    @abstractmethod
    def sleep_until(self, t: float) -> None: ...


class SimulatedClock(Clock):
    """Simulated time that moves only by ``advance``/``advance_to``/``sleep_until``. Thread-safe to read."""

    jumps = True

    def __init__(self, start: float = 0.0):
        self._t = float(start)
        self._lock = threading.Lock()

    def now(self) -> float:
        return self._t

    def advance_to(self, t: float) -> None:
        with self._lock:
            if t > self._t:
                self._t = float(t)

    def advance(self, dt: float) -> None:
        self.advance_to(self._t + max(0.0, dt))

    def sleep_until(self, t: float) -> None:
        self.advance_to(t)


class WallClock(Clock):
    """Real time since the clock was made (monotonic), optionally starting at ``start`` seconds."""

    def __init__(self, start: float = 0.0):
        self._origin = time.monotonic() - start

    def now(self) -> float:
        return time.monotonic() - self._origin

    def sleep_until(self, t: float) -> None:
        dt = t - self.now()
        if dt > 0:
            time.sleep(dt)


class ScaledClock(Clock):
    """Simulated time running at ``speed`` times real time, on the runner's sleep schedule.

    Lab time passes only while the runner sleeps: ``sleep_until(t)`` sleeps ``(t - now) / speed`` of wall
    time, during which ``now()`` runs at ``speed`` (other threads see it move), and ends at exactly ``t``.
    Between sleeps (the runner ticking, a leaf planning, a camera frame) the clock stands, so compute time
    is never lab time: at ``--speed 600`` a tick's 5 ms would otherwise be 3 s of the protocol's time.
    A sleep that overruns (the machine was busy) still ends at ``t``, never later.

    With ``held=True`` the clock stands at ``start`` until ``release()``: the bench opening and pre-flight
    cost no lab time (a held clock's ``sleep_until`` does not move it either)."""

    def __init__(self, speed: float, start: float = 0.0, held: bool = False):
        if not speed > 0:
            raise ValueError(f"speed must be positive, got {speed}")
        self.speed = float(speed)
        self._t = float(start)  # the time between sleeps
        self._held = held
        self._sleep: tuple[float, float] | None = None  # (wall time it started, its target) while sleeping
        self._lock = threading.Lock()

    def release(self) -> None:
        self._held = False

    def now(self) -> float:
        with self._lock:
            if self._sleep is None:
                return self._t
            wall0, target = self._sleep
            return min(self._t + (time.monotonic() - wall0) * self.speed, target)

    def sleep_until(self, t: float) -> None:
        with self._lock:
            if t <= self._t:
                return
            # held, or another thread's sleep moves the clock: wait the wall time, move nothing
            moves = not self._held and self._sleep is None
            wait = (t - self._t) / self.speed
            if moves:
                self._sleep = (time.monotonic(), float(t))
        try:
            time.sleep(wait)
        finally:
            if moves:
                with self._lock:
                    self._t = max(self._t, float(t))
                    self._sleep = None


def hms(t: float) -> str:
    """``H:MM:SS.s`` of a clock time or a duration (s), to the tenth; a negative one gets a ``-``."""
    sign = "-" if t < 0 else ""
    t = round(abs(float(t)), 1)
    return f"{sign}{int(t // 3600):d}:{int(t % 3600 // 60):02d}:{t % 60:04.1f}"
