"""Simulated pH and temperature probes, bound to a chemistry model, with noise and faults.

A simulated probe reads a *truth*: a callable with no arguments that returns the true value
now (for example ``flask.ph`` of a ``TitrationFlask`` or ``mantle.temperature_c`` of a
``HeatingMantle``). It adds Gaussian noise from a seedable generator, and answers a
``request()`` after ``latency_s`` seconds of the injected clock, as a BLE probe takes about a
sample period. The value is sampled when ``poll()`` first finds the latency elapsed, and the
reading is stamped with that clock time.

Faults, for fault-injection tests:

- ``inject_dropout(count)``: the next ``count`` measurements fail with ``ProbeError``
  (``count=None``: every one until ``clear_faults()``), as when the BLE link drops;
- ``inject_stuck(value)``: the probe keeps reporting ``value`` (a probe out of the solution
  or a frozen firmware), until ``clear_faults()``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from bt_lab.clock import WallClock
from bt_lab.drivers.probes.base import (
    PROBE_UNITS,
    PhProbe,
    Probe,
    ProbeError,
    Reading,
    TemperatureProbe,
)


class SimulatedProbe(Probe):
    """A probe that reads ``truth()`` with noise ``noise_sd`` (in the probe's unit)."""

    def __init__(
        self,
        truth: Callable[[], float],
        kind: str,
        clock=None,
        noise_sd: float = 0.0,
        latency_s: float = 0.0,
        seed: int | None = None,
        resolution: float | None = None,
    ):
        if kind not in PROBE_UNITS:
            raise ValueError(f"probe kind must be one of {sorted(PROBE_UNITS)}, got {kind!r}")
        if noise_sd < 0 or latency_s < 0:
            raise ValueError("noise_sd and latency_s must be >= 0")
        self.kind = kind
        self.unit = PROBE_UNITS[kind]
        self._truth = truth
        self._clock = clock if clock is not None else WallClock()
        self.noise_sd = float(noise_sd)
        self.latency_s = float(latency_s)
        self.resolution = resolution
        self._rng = np.random.default_rng(seed)
        self._requested_at: float | None = None
        self._dropouts_left: int | None = 0  # None: drop every measurement
        self._stuck_value: float | None = None
        self.measurements = 0  # finished or failed measurements, for tests and the journal

    # -- faults

    def inject_dropout(self, count: int | None = 1) -> None:
        """Make the next ``count`` measurements fail (``None``: all of them, until cleared)."""
        if count is not None and count < 0:
            raise ValueError("dropout count must be >= 0 or None")
        self._dropouts_left = count

    def inject_stuck(self, value: float) -> None:
        """Report ``value`` (without noise) from now on, until ``clear_faults()``."""
        self._stuck_value = float(value)

    def clear_faults(self) -> None:
        self._dropouts_left = 0
        self._stuck_value = None

    # -- measuring

    def _measure(self) -> Reading:
        self.measurements += 1
        if self._dropouts_left is None or self._dropouts_left > 0:
            if self._dropouts_left is not None:
                self._dropouts_left -= 1
            raise ProbeError(f"{self.kind} probe: no reading (link dropout)")
        if self._stuck_value is not None:
            value = self._stuck_value
        else:
            value = float(self._truth()) + (self._rng.normal(0.0, self.noise_sd) if self.noise_sd else 0.0)
        if self.resolution:
            value = round(value / self.resolution) * self.resolution
        return Reading(value, self.unit, self._clock.now())

    def request(self) -> None:
        if self._requested_at is None:
            self._requested_at = self._clock.now()

    def poll(self) -> Reading | None:
        if self._requested_at is None:
            return None
        if self._clock.now() < self._requested_at + self.latency_s:  # the sum next_deadline gives the runner
            return None
        self._requested_at = None
        return self._measure()

    def cancel(self) -> None:
        self._requested_at = None

    def next_deadline(self) -> float | None:
        """When a pending request will be answered (clock time), or None."""
        return None if self._requested_at is None else self._requested_at + self.latency_s

    def read(self, timeout_s: float = 10.0) -> float:
        """One value now, without the latency (a simulated clock may not move while we wait)."""
        self._requested_at = None
        return self._measure().value


class SimulatedPhProbe(SimulatedProbe, PhProbe):
    """A simulated Go Direct pH probe: 0.02 pH noise, 1 s per measurement, 0.01 pH resolution."""

    def __init__(self, truth, clock=None, noise_sd=0.02, latency_s=1.0, seed=None, resolution=0.01):
        super().__init__(truth, "ph", clock, noise_sd, latency_s, seed, resolution)


class SimulatedTemperatureProbe(SimulatedProbe, TemperatureProbe):
    """A simulated temperature probe: 0.1 degC noise, 0.5 s per measurement, 0.01 degC resolution."""

    def __init__(self, truth, clock=None, noise_sd=0.1, latency_s=0.5, seed=None, resolution=0.01):
        super().__init__(truth, "temperature", clock, noise_sd, latency_s, seed, resolution)
