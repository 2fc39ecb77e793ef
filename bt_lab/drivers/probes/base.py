"""pH and temperature probes: the one interface (``Probe``), its readings and its errors.

The interface (``Probe``, with ``PhProbe`` and ``TemperatureProbe``)
-------------------------------------------------------------------
A measurement over Bluetooth takes about a sample period (typically 1 s), so a probe is read
in two steps that never block:

- ``request()`` asks for one fresh measurement (a second ``request()`` while one is pending
  does nothing);
- ``poll()`` returns ``None`` while it is pending, then the ``Reading`` once, and ``None``
  again until the next ``request()``; it raises ``ProbeError`` when the measurement failed
  (lost connection, dropout, timeout);
- ``cancel()`` forgets a pending request.

A ``Reading`` carries its value, its unit (``"pH"`` or ``"degC"``) and a time in seconds of the
injected clock: when a simulated probe measured, when a Go Direct sample reached the host. ``read()`` is a
blocking convenience for scripts and the command line (request, then poll until done or ``timeout_s``);
behaviour-tree leaves use ``request``/``poll``.

Time comes from an injected clock: any object with ``now() -> float`` seconds. Where none is
given, ``bt_lab.clock.WallClock`` is used.

The real drivers are one module each beside this one (``godirect``); ``bt_lab.drivers.probes.make_probe``
picks one from its table. The simulated probes are ``bt_lab.sim.probes``.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass

__all__ = ["PROBE_UNITS", "PhProbe", "Probe", "ProbeError", "ProbeNotInLiquid", "Reading", "TemperatureProbe"]


class ProbeError(RuntimeError):
    """A probe gave no reading: not connected, a lost link, a dropout, or a timeout."""


class ProbeNotInLiquid(ProbeError):
    """The probe answered, but its value means nothing: it is not in liquid (its vessel is empty)."""


@dataclass(frozen=True)
class Reading:
    """One measurement: ``value`` in ``unit`` ("pH" or "degC"), taken at clock time ``time_s``."""

    value: float
    unit: str
    time_s: float


PROBE_UNITS = {"ph": "pH", "temperature": "degC"}


class Probe(ABC):
    """A probe that measures one quantity; see the module docstring for the request/poll rules."""

    kind: str = ""
    unit: str = ""

    @abstractmethod
    def request(self) -> None:
        """Start one measurement (no-op while one is pending). Never blocks."""

    @abstractmethod
    def poll(self) -> Reading | None:
        """The finished ``Reading`` once, else ``None``. Raises ``ProbeError`` on failure."""

    @abstractmethod
    def cancel(self) -> None:
        """Drop a pending request, if any."""

    def next_deadline(self) -> float | None:
        """Clock time at which a pending request should be answered (for a runner that jumps its clock),
        or None when nothing is pending or the probe cannot tell."""
        return None

    def read(self, timeout_s: float = 10.0) -> float:
        """Blocking: one fresh value, waiting at most ``timeout_s`` of wall time. Not for leaves."""
        self.request()
        deadline = time.monotonic() + timeout_s
        while True:
            reading = self.poll()
            if reading is not None:
                return reading.value
            if time.monotonic() > deadline:
                self.cancel()
                raise ProbeError(f"{self.kind} probe gave no reading within {timeout_s:g} s")
            time.sleep(0.01)

    def open(self, timeout_s: float = 60.0) -> None:  # noqa: B027 - a default: a probe with nothing to connect
        """Connect to the device (a real probe's driver; ``bt_lab.run.bench`` opens each one it makes)."""

    def close(self) -> None:  # noqa: B027 - a default: a probe with nothing to release keeps it
        """Release the device. Safe to call twice."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class PhProbe(Probe):
    """A pH probe: readings in pH units."""

    kind = "ph"
    unit = "pH"


class TemperatureProbe(Probe):
    """A temperature probe: readings in degC."""

    kind = "temperature"
    unit = "degC"
