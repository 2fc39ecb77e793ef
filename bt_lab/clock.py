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

__all__ = ["Clock", "SimulatedClock", "ScaledClock", "WallClock"]


class Clock:
    """The interface: ``now()`` in seconds, ``sleep_until(t)``, and ``jumps`` (whether it can skip ahead)."""

    jumps = False

    def now(self) -> float:
        raise NotImplementedError

    def sleep_until(self, t: float) -> None:
        raise NotImplementedError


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
    """Simulated time running at ``speed`` times real time. With ``held=True`` it stands still at
    ``start`` until ``release()`` (a run holds it while the bench opens and pre-flight plans, so that
    setting up costs no lab time)."""

    def __init__(self, speed: float, start: float = 0.0, held: bool = False):
        if not speed > 0:
            raise ValueError(f"speed must be positive, got {speed}")
        self.speed = float(speed)
        self._origin = time.monotonic()
        self._start = float(start)
        self._held = held

    def release(self) -> None:
        if self._held:
            self._held = False
            self._origin = time.monotonic()

    def now(self) -> float:
        if self._held:
            return self._start
        return self._start + (time.monotonic() - self._origin) * self.speed

    def sleep_until(self, t: float) -> None:
        dt = (t - self.now()) / self.speed
        if dt > 0:
            time.sleep(dt)
