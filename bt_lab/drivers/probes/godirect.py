"""The Vernier Go Direct probes (pH, temperature).

Through Vernier's ``godirect`` package (``pip install 'bt-lab[godirect]'``), over BLE or USB.
The package is imported only when a probe is opened. One thread (``godirect_link.GoDirectLink``)
owns godirect's asyncio loop and every device, so several probes run together; ``open()``
connects (a BLE scan takes seconds: call it before the protocol starts), ``request()`` then
waits for the first sample the host receives after it. A Go Direct reading's ``time_s`` is the
clock time the host received it (see ``GoDirectProbe``).
"""

from __future__ import annotations

import logging
from concurrent.futures import Future
from typing import TYPE_CHECKING

from bt_lab.clock import WallClock

from .base import PROBE_UNITS, PhProbe, Probe, ProbeError, Reading, TemperatureProbe

if TYPE_CHECKING:
    from bt_lab.drivers.godirect_link import GoDirectLink

__all__ = ["GoDirectPhProbe", "GoDirectProbe", "GoDirectTemperatureProbe"]


_TEMPERATURE_TO_C = {
    "°C": lambda v: v,
    "degC": lambda v: v,
    "C": lambda v: v,
    "°F": lambda v: (v - 32.0) * 5.0 / 9.0,
    "K": lambda v: v - 273.15,
}
_UNIT_SPELLINGS = {"c": "°C", "celsius": "°C", "f": "°F", "fahrenheit": "°F", "k": "K", "kelvin": "K"}


def _temperature_unit(units: str) -> str | None:
    """A key of ``_TEMPERATURE_TO_C`` for a device's unit text ("°C", "ºC", "deg C", "K"...), else None."""
    word = units.lower().replace("°", "").replace("º", "").replace("deg", "").replace(" ", "")
    return _UNIT_SPELLINGS.get(word)


class GoDirectProbe(Probe):
    """A Vernier Go Direct sensor (pH or temperature) through the ``godirect`` package.

    ``device`` selects the sensor by its name or serial number, compared exactly and
    case-insensitively (``"GDX-PH 0F1002Q7"`` or ``"0F1002Q7"``); ``None`` takes the one device
    of this kind that the scan finds (a GDX-PH for pH; GDX-TMP, GDX-ST or GDX-TC for
    temperature), at any signal strength, and fails listing what was found when there is none or
    more than one. ``sensor`` is the channel number on the device; ``None`` uses the device's
    default sensor (the pH channel on a GDX-PH). ``period_s`` is the sample period; ``timeout_s``
    bounds how long a request may wait for a sample (clock seconds). Temperatures in degF or K
    are converted to degC; a sensor whose units do not fit ``kind`` (pH on a temperature probe)
    is refused on opening. ``name`` is the probe's name in the lab file, for messages.

    Every call into ``godirect`` runs on one ``GoDirectLink`` thread (by default the process's
    shared one), which owns the vendor's asyncio loop and all devices; see
    ``bt_lab.drivers.godirect_link``. A ``Reading``'s ``time_s`` is the clock time at which the
    host received the sample (godirect does not pass on the sensor's timestamps): the sensor took
    it up to one ``period_s`` plus the BLE latency earlier, and never before the request.
    """

    def __init__(
        self,
        kind: str = "ph",
        device: str | None = None,
        sensor: int | None = None,
        use_ble: bool = True,
        use_usb: bool = True,
        period_s: float = 1.0,
        timeout_s: float = 10.0,
        clock=None,
        name: str | None = None,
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
        self._link: GoDirectLink | None = None
        self._handle: int | None = None
        self._future: Future | None = None
        self._requested_at: float | None = None

    # -- connection

    @property
    def is_open(self) -> bool:
        return self._handle is not None

    @property
    def device_name(self) -> str | None:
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
        except BaseException as exc:  # a timeout, Ctrl-C, or a vendor error that slipped past the link
            if not future.cancel():  # the link is connecting now: close the device it will have opened
                future.add_done_callback(lambda f: f.exception() is None and link.close_device(f.result()))
            self._release(link)
            if not isinstance(exc, Exception):
                raise
            raise ProbeError(f"{self._what()}: Go Direct open failed: {type(exc).__name__}: {exc}") from exc
        self._link, self._handle = link, handle

    def _release(self, link) -> None:
        if self._given_link is None:
            link.release()

    def _converter(self, sensor):
        """The value converter for the enabled ``sensor``; ``ValueError`` when its units say it
        measures something else (a temperature probe named after a GDX-PH would log pH as degC).
        A sensor that states no units is taken as it is."""
        units = str(getattr(sensor, "sensor_units", "") or "").strip()
        what = f"sensor {getattr(sensor, 'sensor_number', '?')} ({getattr(sensor, 'sensor_description', '?')})"
        if self.kind == "ph":
            if units and units.replace(" ", "").lower() != "ph":
                raise ValueError(f"{what} measures {units}, not a pH: is this the pH sensor's name or serial?")
            return lambda v: v
        if not units:
            return lambda v: v
        unit = _temperature_unit(units)
        if unit is None:
            raise ValueError(f"{what} measures {units}, not a temperature (°C, °F or K): is this the "
                             "thermometer's name or serial?")
        return _TEMPERATURE_TO_C[unit]

    def close(self) -> None:
        if self._handle is None or self._link is None:  # the two are set together in open()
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
        link, handle = self._link, self._handle
        if not self.is_open or link is None or handle is None:
            raise ProbeError(f"Go Direct {self.kind} probe {self.name!r} is not open: call open() first")
        if self._future is None:
            self._requested_at = self._clock.now()
            self._future = link.sample(handle, self._requested_at)

    def poll(self) -> Reading | None:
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
        requested_at = self._requested_at
        assert requested_at is not None, "set with the future in request()"
        if self._clock.now() - requested_at > self.timeout_s:
            future.cancel()
            self._future = self._requested_at = None
            raise ProbeError(f"Go Direct {self.kind} probe {self.name!r} sent no sample within {self.timeout_s:g} s")
        return None

    def cancel(self) -> None:
        if self._future is not None:
            self._future.cancel()
        self._future = self._requested_at = None

    #: how often (clock seconds) a late sample is looked for once its period has passed
    LATE_POLL_S = 0.05

    def next_deadline(self) -> float | None:
        """When the next sample after a pending request is due (clock time), or None. Once that has
        passed with no sample (BLE latency, a dropout), every ``LATE_POLL_S`` until the timeout, so
        a runner on a wall clock naps between looks instead of ticking as fast as it can."""
        if self._requested_at is None:
            return None
        due = self._requested_at + self.period_s
        now = self._clock.now()
        if due > now:
            return due
        return min(now + self.LATE_POLL_S, self._requested_at + self.timeout_s)


class GoDirectPhProbe(GoDirectProbe, PhProbe):
    """A Go Direct pH sensor (GDX-PH)."""

    def __init__(self, **kwargs):
        super().__init__(kind="ph", **kwargs)


class GoDirectTemperatureProbe(GoDirectProbe, TemperatureProbe):
    """A Go Direct temperature probe (GDX-TMP)."""

    def __init__(self, **kwargs):
        super().__init__(kind="temperature", **kwargs)
