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

A ``Reading`` carries its value, its unit (``"pH"`` or ``"degC"``) and the clock time it was
taken, in seconds of the probe's clock. ``read()`` is a blocking convenience for scripts and
the command line (request, then poll until done or ``timeout_s``); behaviour-tree leaves use
``request``/``poll``.

Time comes from an injected clock: any object with ``now() -> float`` seconds. Where none is
given, ``bt_lab.clock.WallClock`` is used.

The real probe (``GoDirectProbe``)
----------------------------------
Through Vernier's ``godirect`` package (``pip install 'bt-lab[godirect]'``), over BLE or USB.
The package is imported only when a probe is opened. ``open()`` connects (a BLE scan takes
seconds: call it before the protocol starts) and starts a background thread that reads the
sensor's stream; ``request()`` then waits for the first sample taken after it.
"""

from __future__ import annotations

import importlib
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Optional

from bt_lab.clock import WallClock


class ProbeError(RuntimeError):
    """A probe gave no reading: not connected, a lost link, a dropout, or a timeout."""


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


def _import_godirect():
    try:
        return importlib.import_module("godirect")
    except ImportError as exc:
        raise ProbeError(
            "the Vernier Go Direct driver needs the 'godirect' package, which is not installed: "
            "pip install 'bt-lab[godirect]' (or use driver: sim in the lab file)"
        ) from exc


_TEMPERATURE_TO_C = {
    "°C": lambda v: v,
    "degC": lambda v: v,
    "C": lambda v: v,
    "°F": lambda v: (v - 32.0) * 5.0 / 9.0,
    "K": lambda v: v - 273.15,
}


class GoDirectProbe(Probe):
    """A Vernier Go Direct sensor (pH or temperature) through the ``godirect`` package.

    ``device`` selects the sensor by name or serial number (e.g. ``"GDX-PH 0F1002Q7"`` or
    ``"0F1002Q7"``); ``None`` takes the nearest BLE device or the first USB one. ``sensor`` is
    the channel number on the device; ``None`` uses the device's default sensor (the pH channel
    on a GDX-PH). ``period_s`` is the sample period; ``timeout_s`` bounds how long a request
    may wait for a sample (clock seconds). Temperatures in degF or K are converted to degC.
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
        self._clock = clock if clock is not None else WallClock()
        self._lock = threading.Lock()
        self._godirect = None
        self._device = None
        self._sensor = None
        self._thread: Optional[threading.Thread] = None
        self._stop = threading.Event()
        self._latest: Optional[Reading] = None
        self._failure: Optional[str] = None
        self._requested_at: Optional[float] = None

    # -- connection

    @property
    def is_open(self) -> bool:
        return self._device is not None

    def _select_device(self, gd):
        if self.device_selector is None:
            device = gd.get_device()
            if device is None:
                raise ProbeError("no Go Direct device found over BLE or USB: is it on and in range?")
            return device
        devices = gd.list_devices() or []
        wanted = str(self.device_selector)
        for device in devices:
            names = {str(getattr(device, "name", "")), str(getattr(device, "serial_number", ""))}
            if wanted in names or any(wanted and wanted in n for n in names):
                return device
        seen = ", ".join(str(getattr(d, "name", d)) for d in devices) or "none"
        raise ProbeError(f"no Go Direct device matches {wanted!r} (found: {seen})")

    def open(self) -> None:
        """Connect, start measurements and the reader thread. Blocks for the BLE scan."""
        if self.is_open:
            return
        module = _import_godirect()
        gd = module.GoDirect(use_ble=self.use_ble, use_usb=self.use_usb)
        try:
            device = self._select_device(gd)
            if not device.open(auto_start=False):
                raise ProbeError(f"could not open Go Direct device {getattr(device, 'name', device)}")
            if self.sensor_number is None:
                device.enable_default_sensors()
            else:
                device.enable_sensors([int(self.sensor_number)])
            sensors = device.get_enabled_sensors()
            if not sensors:
                device.close()
                raise ProbeError(f"Go Direct device {device.name}: sensor {self.sensor_number} is not available")
            if not device.start(period=int(round(self.period_s * 1000))):
                device.close()
                raise ProbeError(f"Go Direct device {device.name} refused to start measurements")
        except ProbeError:
            gd.quit()
            raise
        self._godirect, self._device, self._sensor = gd, device, sensors[0]
        self._stop.clear()
        self._failure = None
        self._thread = threading.Thread(target=self._reader, name=f"godirect-{self.kind}", daemon=True)
        self._thread.start()

    def _convert(self, value: float) -> float:
        if self.kind != "temperature":
            return value
        units = str(getattr(self._sensor, "sensor_units", "°C")).strip()
        return _TEMPERATURE_TO_C.get(units, lambda v: v)(value)

    def _reader(self) -> None:
        timeout_ms = int(max(self.period_s * 3, 1.0) * 1000)
        while not self._stop.is_set():
            try:
                ok = self._device.read(timeout=timeout_ms)
            except Exception as exc:  # the BLE/USB stack raises many kinds; all mean "link lost"
                with self._lock:
                    self._failure = f"Go Direct read failed: {exc}"
                return
            if self._stop.is_set():
                return
            if not ok:
                continue  # a missed sample; the request's timeout decides whether it matters
            values = list(self._sensor.values)
            self._sensor.clear()
            if not values:
                continue
            reading = Reading(self._convert(float(values[-1])), self.unit, self._clock.now())
            with self._lock:
                self._latest = reading

    def close(self) -> None:
        if self._device is None:
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=max(self.period_s * 4, 2.0))
        try:
            self._device.stop()
            self._device.close()
        finally:
            self._godirect.quit()
            self._device = self._sensor = self._godirect = self._thread = None
            self._requested_at = None

    # -- request / poll

    def request(self) -> None:
        if not self.is_open:
            raise ProbeError(f"Go Direct {self.kind} probe is not open: call open() first")
        if self._requested_at is None:
            self._requested_at = self._clock.now()

    def poll(self) -> Optional[Reading]:
        if self._requested_at is None:
            return None
        with self._lock:
            failure, latest = self._failure, self._latest
        if failure is not None:
            self._requested_at = None
            raise ProbeError(failure)
        if latest is not None and latest.time_s >= self._requested_at:
            self._requested_at = None
            return latest
        if self._clock.now() - self._requested_at > self.timeout_s:
            self._requested_at = None
            raise ProbeError(f"Go Direct {self.kind} probe sent no sample within {self.timeout_s:g} s")
        return None

    def cancel(self) -> None:
        self._requested_at = None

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
