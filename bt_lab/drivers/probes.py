"""pH and temperature probes: one interface, a real Vernier Go Direct driver, and the errors.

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
injected clock: when a simulated probe measured, when a Go Direct sample reached the host. ``read()`` is a blocking convenience for scripts and
the command line (request, then poll until done or ``timeout_s``); behaviour-tree leaves use
``request``/``poll``.

Time comes from an injected clock: any object with ``now() -> float`` seconds. Where none is
given, ``bt_lab.clock.WallClock`` is used.

The real probe (``GoDirectProbe``)
----------------------------------
Through Vernier's ``godirect`` package (``pip install 'bt-lab[godirect]'``), over BLE or USB.
The package is imported only when a probe is opened. One thread (``godirect_link.GoDirectLink``)
owns godirect's asyncio loop and every device, so several probes run together; ``open()``
connects (a BLE scan takes seconds: call it before the protocol starts), ``request()`` then
waits for the first sample the host receives after it. A Go Direct reading's ``time_s`` is the
clock time the host received it (see ``GoDirectProbe``).
"""

from __future__ import annotations

import logging
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Optional

from bt_lab.clock import WallClock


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
    def poll(self) -> Optional[Reading]:
        """The finished ``Reading`` once, else ``None``. Raises ``ProbeError`` on failure."""

    @abstractmethod
    def cancel(self) -> None:
        """Drop a pending request, if any."""

    def next_deadline(self) -> Optional[float]:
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

    def close(self) -> None:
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


# --------------------------------------------------------------------------- Go Direct


_TEMPERATURE_TO_C = {
    "°C": lambda v: v,
    "degC": lambda v: v,
    "C": lambda v: v,
    "°F": lambda v: (v - 32.0) * 5.0 / 9.0,
    "K": lambda v: v - 273.15,
}


class GoDirectProbe(Probe):
    """A Vernier Go Direct sensor (pH or temperature) through the ``godirect`` package.

    ``device`` selects the sensor by its name or serial number, compared exactly and
    case-insensitively (``"GDX-PH 0F1002Q7"`` or ``"0F1002Q7"``); ``None`` takes the one device
    of this kind that the scan finds (a GDX-PH for pH; GDX-TMP, GDX-ST or GDX-TC for
    temperature), at any signal strength, and fails listing what was found when there is none or
    more than one. ``sensor`` is the channel number on the device; ``None`` uses the device's
    default sensor (the pH channel on a GDX-PH). ``period_s`` is the sample period; ``timeout_s``
    bounds how long a request may wait for a sample (clock seconds). Temperatures in degF or K
    are converted to degC. ``name`` is the probe's name in the lab file, for messages.

    Every call into ``godirect`` runs on one ``GoDirectLink`` thread (by default the process's
    shared one), which owns the vendor's asyncio loop and all devices; see
    ``bt_lab.drivers.godirect_link``. A ``Reading``'s ``time_s`` is the clock time at which the
    host received the sample (godirect does not pass on the sensor's timestamps): the sensor took
    it up to one ``period_s`` plus the BLE latency earlier, and never before the request.
    """

    def __init__(
        self,
        kind: str = "ph",
        device: Optional[str] = None,
        sensor: Optional[int] = None,
        use_ble: bool = True,
        use_usb: bool = True,
        period_s: float = 1.0,
        timeout_s: float = 10.0,
        clock=None,
        name: Optional[str] = None,
        link=None,
    ):
        if kind not in PROBE_UNITS:
            raise ValueError(f"probe kind must be one of {sorted(PROBE_UNITS)}, got {kind!r}")
        if period_s <= 0 or timeout_s <= 0:
            raise ValueError("period_s and timeout_s must be > 0")
        self.kind = kind
        self.unit = PROBE_UNITS[kind]
        self.device_selector = device
        self.sensor_number = sensor
        self.use_ble = use_ble
        self.use_usb = use_usb
        self.period_s = period_s
        self.timeout_s = timeout_s
        self.name = name or kind
        self._clock = clock if clock is not None else WallClock()
        self._given_link = link
        self._link = None
        self._handle: Optional[int] = None
        self._future = None
        self._requested_at: Optional[float] = None

    # -- connection

    @property
    def is_open(self) -> bool:
        return self._handle is not None

    @property
    def device_name(self) -> Optional[str]:
        """The connected device's name ("GDX-PH 0F1002Q7"), or None when not open."""
        if self._link is None or self._handle is None:
            return None
        return self._link.device_name(self._handle)

    def _what(self) -> str:
        return f"probe '{self.name}'" + (f" [{self.device_selector}]" if self.device_selector else "")

    def open(self, timeout_s: float = 60.0) -> None:
        """Scan, connect and start measurements on the link's thread; blocks for the BLE scan
        (seconds: call it before the protocol starts). Raises ``ProbeError`` naming the probe."""
        if self.is_open:
            return
        from bt_lab.drivers.godirect_link import GoDirectLink

        link = self._given_link if self._given_link is not None else GoDirectLink.shared()
        future = link.open_device(what=self._what(), kind=self.kind, selector=self.device_selector,
                                  sensor=self.sensor_number, period_s=self.period_s, use_ble=self.use_ble,
                                  use_usb=self.use_usb, clock=self._clock, convert=self._converter)
        try:
            handle = future.result(timeout=timeout_s)
        except ProbeError:
            self._release(link)
            raise
        except Exception as exc:  # a timeout, or a vendor error that slipped past the link
            future.cancel()
            self._release(link)
            raise ProbeError(f"{self._what()}: Go Direct open failed: {type(exc).__name__}: {exc}") from exc
        self._link, self._handle = link, handle

    def _release(self, link) -> None:
        if self._given_link is None:
            link.release()

    def _converter(self, sensor):
        if self.kind != "temperature":
            return lambda v: v
        units = str(getattr(sensor, "sensor_units", "°C")).strip()
        return _TEMPERATURE_TO_C.get(units, lambda v: v)

    def close(self) -> None:
        if self._handle is None:
            return
        link, handle = self._link, self._handle
        self._link = self._handle = self._future = None
        self._requested_at = None
        try:
            link.close_device(handle).result(timeout=max(self.period_s * 4, 5.0))
        except Exception as exc:  # closing goes on: the link's end closes it anyway
            logging.getLogger(__name__).warning("%s: close: %s", self._what(), exc)
        finally:
            self._release(link)

    # -- request / poll

    def request(self) -> None:
        if not self.is_open:
            raise ProbeError(f"Go Direct {self.kind} probe {self.name!r} is not open: call open() first")
        if self._future is None:
            self._requested_at = self._clock.now()
            self._future = self._link.sample(self._handle, self._requested_at)

    def poll(self) -> Optional[Reading]:
        future = self._future
        if future is None:
            return None
        if future.done():
            self._future = self._requested_at = None
            try:
                sample = future.result()
            except ProbeError:
                raise
            except Exception as exc:
                raise ProbeError(f"{self._what()}: {type(exc).__name__}: {exc}") from exc
            return Reading(sample.value, self.unit, sample.time_s)
        if self._clock.now() - self._requested_at > self.timeout_s:
            future.cancel()
            self._future = self._requested_at = None
            raise ProbeError(f"Go Direct {self.kind} probe {self.name!r} sent no sample within {self.timeout_s:g} s")
        return None

    def cancel(self) -> None:
        if self._future is not None:
            self._future.cancel()
        self._future = self._requested_at = None

    def next_deadline(self) -> Optional[float]:
        """When the next sample after a pending request is due (clock time), or None."""
        return None if self._requested_at is None else self._requested_at + self.period_s


class GoDirectPhProbe(GoDirectProbe, PhProbe):
    """A Go Direct pH sensor (GDX-PH)."""

    def __init__(self, **kwargs):
        super().__init__(kind="ph", **kwargs)


class GoDirectTemperatureProbe(GoDirectProbe, TemperatureProbe):
    """A Go Direct temperature probe (GDX-TMP)."""

    def __init__(self, **kwargs):
        super().__init__(kind="temperature", **kwargs)
