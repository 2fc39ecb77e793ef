"""One thread that owns Vernier's ``godirect`` package: its asyncio event loop and every device on it.

Why a thread of its own
-----------------------
``godirect`` (1.2.x, over ``bleak``) is synchronous on the outside and asyncio inside: each BLE device
object captures ``asyncio.get_event_loop()`` of the thread that scanned for it, and every ``open``,
``read``, ``write`` and ``close`` calls ``loop.run_until_complete`` on that loop. Two probes read from
two threads therefore run one loop twice at once ("RuntimeError: This event loop is already
running"), and a device found by a thread without a loop cannot be used at all.

``GoDirectLink`` keeps the vendor's rule: one thread creates the loop, creates the ``GoDirect``
objects, scans, opens, reads, stops and closes every device, and finally calls ``quit()``. Nothing
else ever calls into ``godirect``. Between jobs the thread reads each streaming device in turn for a
short slice; while any device's read runs the loop, the notifications of all devices queue up, so no
sample is lost. Callers get ``concurrent.futures.Future`` objects:

- ``open_device(...)`` resolves to a handle (or fails with ``ProbeError``);
- ``sample(handle, after)`` resolves to the first ``Sample`` the host received at or after clock
  time ``after``;
- ``close_device(handle)`` resolves when the device is stopped and closed.

Every exception the vendor stack raises (``BleakError``, ``FileNotFoundError`` when there is no
Bluetooth adapter, ``OSError`` from hidapi, ...) becomes a ``ProbeError`` that names the probe and
the device. ``quit()`` runs on every ``GoDirect`` object when the link stops, whatever happened
before. ``GoDirectLink.shared()`` is the process's one link, reference-counted: it stops when its
last probe is closed.

Time
----
godirect hands out sample values without the sensor's own timestamps (it drops the device's
start-time packets). A ``Sample``'s ``time_s`` is therefore the probe's injected clock when the host
received it; the sensor measured it up to one sample period plus the BLE latency earlier.
"""

from __future__ import annotations

import asyncio
import atexit
import importlib
import logging
import queue
import threading
import weakref
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger(__name__)

__all__ = ["GoDirectLink", "Sample", "KIND_PREFIXES", "describe_device"]


#: every link whose thread was started; stopped at interpreter exit (see ``_stop_all_at_exit``)
_started_links: weakref.WeakSet[GoDirectLink] = weakref.WeakSet()


@atexit.register
def _stop_all_at_exit() -> None:
    """A process that ends without closing its probes still stops, closes and ``quit()``s every
    device: the link's thread is a daemon and would die mid-connection, and BlueZ keeps a BLE
    connection its client never closed (the probe stops advertising; the next scan misses it).
    atexit runs before daemon threads are stopped."""
    for link in list(_started_links):
        try:
            link.stop(timeout_s=5.0)
        except Exception as exc:  # noqa: BLE001 - exiting: log, and stop the others
            log.warning("stopping the Go Direct link at exit failed: %s", exc)


def _error(message: str) -> Exception:
    from bt_lab.drivers.probes.base import ProbeError

    return ProbeError(message)


#: Go Direct order-code prefixes of the sensors of each probe kind (names read "GDX-PH 0F1002Q7")
KIND_PREFIXES = {"ph": ("GDX-PH",), "temperature": ("GDX-TMP", "GDX-ST", "GDX-TC")}


@dataclass(frozen=True)
class Sample:
    """One value of a device's enabled sensor, received at clock time ``time_s``; ``index`` counts
    the samples of this device since it started (0 first)."""

    value: float
    time_s: float
    index: int


def describe_device(device) -> str:
    """``"GDX-PH 0F1002Q7 (BLE, -61 dBm)"`` from whatever a godirect device object knows."""
    name = str(getattr(device, "name", "") or "?")
    serial = str(getattr(device, "serial_number", "") or "")
    if serial and serial not in name:
        name = f"{name} serial {serial}"
    extra = [str(t) for t in (getattr(device, "type", None),) if t]
    rssi = getattr(device, "rssi", None)
    if rssi not in (None, ""):
        extra.append(f"{rssi} dBm")
    return f"{name} ({', '.join(extra)})" if extra else name


def _keys(device) -> set[str]:
    """The strings a user may name a device by: its name, its serial, the serial part of its name."""
    name = str(getattr(device, "name", "") or "").strip()
    serial = str(getattr(device, "serial_number", "") or "").strip()
    keys = {k.upper() for k in (name, serial) if k}
    if " " in name:
        keys.add(name.rsplit(" ", 1)[1].upper())
    return keys


def _is_kind(device, kind: str) -> bool:
    name = str(getattr(device, "name", "") or "").upper()
    return any(name.startswith(p) for p in KIND_PREFIXES.get(kind, ()))


@dataclass
class _Device:
    handle: int
    what: str  # "probe 'ph'" for messages
    clock: Any
    kind: str
    device: Any = None
    gd: Any = None
    sensor: Any = None
    convert: Callable[[float], float] = lambda v: v
    count: int = 0
    latest: Sample | None = None
    failure: str | None = None
    reconnecting: bool = False
    reconnects: int = 0
    sensor_number: int | None = None
    period_s: float = 1.0
    waiting: list = field(default_factory=list)  # [(after, Future)]

    @property
    def label(self) -> str:
        return f"{self.what} (Go Direct {describe_device(self.device)})" if self.device is not None \
            else self.what


class GoDirectLink:
    """The thread that owns godirect's event loop and every Go Direct device; see the module docstring.

    ``read_slice_ms`` is how long one turn reads one device before the next one's turn (godirect
    polls its queue every 10 ms). ``module`` is the imported ``godirect`` package (imported on
    first use when None).
    """

    _shared: GoDirectLink | None = None
    _shared_users = 0
    _shared_lock = threading.Lock()

    def __init__(self, read_slice_ms: int = 50, module=None):
        self.read_slice_ms = int(read_slice_ms)
        self._module = module
        self._jobs: queue.Queue[tuple[Callable, tuple, Future]] = queue.Queue()
        self._lock = threading.Lock()
        self._devices: dict[int, _Device] = {}
        self._next_handle = 1
        self._gds: dict[tuple[bool, bool], Any] = {}
        self._scans: dict[tuple[bool, bool], list] = {}
        self._thread: threading.Thread | None = None
        self._stopping = False
        self.loop: asyncio.AbstractEventLoop | None = None
        self.thread_ident: int | None = None

    # ------------------------------------------------------------------ shared instance

    @classmethod
    def shared(cls) -> GoDirectLink:
        """The process's one link; call ``release()`` once per ``shared()``."""
        with cls._shared_lock:
            if cls._shared is None or cls._shared._stopping:
                cls._shared = cls()
            cls._shared_users += 1
            return cls._shared

    def release(self) -> None:
        """One user less; the shared link stops (closing everything, quit()) when none is left."""
        cls = type(self)
        with cls._shared_lock:
            if cls._shared is not self:
                return
            cls._shared_users -= 1
            if cls._shared_users > 0:
                return
            cls._shared = None
            cls._shared_users = 0
        self.stop()

    # ------------------------------------------------------------------ life cycle

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _start(self) -> None:
        with self._lock:
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="godirect-link", daemon=True)
                self._thread.start()
                _started_links.add(self)

    def stop(self, timeout_s: float = 10.0) -> None:
        """Closes every device, calls ``quit()`` on every GoDirect object and ends the thread."""
        with self._lock:
            self._stopping = True
            thread = self._thread
        if thread is None:
            return
        self._jobs.put((lambda: None, (), Future()))  # wake the thread
        thread.join(timeout=timeout_s)

    def submit(self, fn: Callable, *args) -> Future:
        """Runs ``fn(*args)`` on the link's thread (between device reads); returns its future, which
        holds what ``fn`` returned or raised (the link's own jobs raise only ``ProbeError``)."""
        future: Future = Future()
        if self._stopping:
            future.set_exception(_error("the Go Direct link is closed"))
            return future
        self._start()
        self._jobs.put((fn, args, future))
        return future

    # ------------------------------------------------------------------ public jobs

    def open_device(self, *, what: str, kind: str, selector: str | None, sensor: int | None,
                    period_s: float, use_ble: bool, use_usb: bool, clock,
                    convert: Callable[[Any], Callable[[float], float]] | None = None) -> Future:
        """Finds, opens and starts one device; resolves to its handle.

        ``selector`` is a device name ("GDX-PH 0F1002Q7") or serial ("0F1002Q7"), compared
        exactly (case-insensitive); ``None`` takes the one device of this ``kind`` found, and
        fails listing every device found when there is none or more than one. ``convert`` gets
        the enabled sensor and returns a value converter (units), or raises ``ValueError`` for a
        sensor that does not measure this kind (the device is closed again).
        """
        with self._lock:
            handle = self._next_handle
            self._next_handle += 1
        entry = _Device(handle=handle, what=what, clock=clock, kind=kind)
        return self.submit(self._open, entry, selector, sensor, period_s, use_ble, use_usb, convert)

    def sample(self, handle: int, after: float) -> Future:
        """A future of the first sample received at or after clock time ``after``. On a device whose
        link was lost, the request first reconnects it (once per request; the future fails when that
        fails), so a retried measurement can ride out a Bluetooth dropout."""
        future: Future = Future()
        reconnect = False
        with self._lock:
            entry = self._devices.get(handle)
            if entry is None:
                future.set_exception(_error("Go Direct device is not open"))
            elif entry.latest is not None and entry.latest.time_s >= after and entry.failure is None:
                future.set_result(entry.latest)
            else:
                entry.waiting.append((after, future))
                reconnect = entry.failure is not None and not entry.reconnecting
                entry.reconnecting = entry.reconnecting or reconnect
        if reconnect:
            self.submit(self._reconnect, handle)
        return future

    def close_device(self, handle: int) -> Future:
        """Stops and closes one device (vendor errors are logged, never raised: closing must finish)."""
        return self.submit(self._close, handle)

    def device_name(self, handle: int) -> str | None:
        with self._lock:
            entry = self._devices.get(handle)
            return None if entry is None or entry.device is None else str(getattr(entry.device, "name", ""))

    # ------------------------------------------------------------------ the thread

    def _run(self) -> None:
        self.thread_ident = threading.get_ident()
        self.loop = asyncio.new_event_loop()
        asyncio.set_event_loop(self.loop)  # godirect's devices capture this loop when scanned
        try:
            while True:
                with self._lock:
                    idle = not any(e.failure is None and e.sensor is not None for e in self._devices.values())
                    stopping = self._stopping
                if stopping and self._jobs.empty():
                    break
                self._run_jobs(block=idle)
                with self._lock:  # after the jobs: a device they closed is not read again
                    streaming = [e for e in self._devices.values() if e.failure is None and e.sensor is not None]
                for entry in streaming:
                    self._read_once(entry)
        finally:
            self._shutdown()

    def _run_jobs(self, block: bool) -> None:
        try:
            job = self._jobs.get(timeout=0.5) if block else self._jobs.get_nowait()
        except queue.Empty:
            return
        while True:
            fn, args, future = job
            if future.set_running_or_notify_cancel():
                try:
                    future.set_result(fn(*args))
                except BaseException as exc:  # noqa: BLE001 - handed to the caller
                    future.set_exception(exc)
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                return

    def _read_once(self, entry: _Device) -> None:
        try:
            ok = entry.device.read(timeout=self.read_slice_ms)
        except Exception as exc:  # the BLE/USB stack raises many kinds; all mean the link is lost
            self._fail(entry, f"{entry.label}: read failed: {type(exc).__name__}: {exc}")
            return
        if not ok:
            return  # nothing in this slice
        values = list(entry.sensor.values)
        entry.sensor.clear()
        if not values:
            return
        try:
            value = float(entry.convert(float(values[-1])))
        except (TypeError, ValueError) as exc:
            self._fail(entry, f"{entry.label}: unreadable value {values[-1]!r}: {exc}")
            return
        with self._lock:
            entry.count += len(values)
            sample = Sample(value, float(entry.clock.now()), entry.count - 1)
            entry.latest = sample
            ready = [f for a, f in entry.waiting if sample.time_s >= a]
            entry.waiting = [(a, f) for a, f in entry.waiting if sample.time_s < a]
        for future in ready:
            if not future.done():
                future.set_result(sample)

    def _fail(self, entry: _Device, message: str) -> None:
        log.warning("%s", message)
        with self._lock:
            entry.failure = message
            waiting, entry.waiting = entry.waiting, []
        for _, future in waiting:
            if not future.done():
                future.set_exception(_error(message))

    def _gd(self, use_ble: bool, use_usb: bool, what: str):
        key = (bool(use_ble), bool(use_usb))
        if key not in self._gds:
            module = self._module
            if module is None:
                try:
                    module = importlib.import_module("godirect")
                except ImportError as exc:
                    raise _error(
                        f"{what}: the Vernier Go Direct driver needs the 'godirect' package, which is not installed: "
                        "pip install 'bt-lab[godirect]' (or backend: sim in the lab file, which simulates every "
                        "device)") from exc
                self._module = module
            try:
                self._gds[key] = module.GoDirect(use_ble=key[0], use_usb=key[1])
            except Exception as exc:
                raise _error(f"{what}: Go Direct could not start ({'BLE' if key[0] else ''}"
                             f"{'+' if all(key) else ''}{'USB' if key[1] else ''}): "
                             f"{type(exc).__name__}: {exc}") from exc
        return self._gds[key]

    def _scan(self, gd, key, what: str, fresh: bool) -> list:
        if fresh or key not in self._scans:
            try:
                self._scans[key] = list(gd.list_devices() or [])
            except Exception as exc:
                raise _error(f"{what}: scanning for Go Direct devices failed: {type(exc).__name__}: {exc}"
                             " (is Bluetooth on and the adapter present?)") from exc
        return self._scans[key]

    def _select(self, found: list, kind: str, selector: str | None, what: str) -> tuple[Any, str]:
        """``(device, "")`` for the one device that matches, else ``(None, why)`` listing what was found."""
        with self._lock:
            claimed = {id(e.device) for e in self._devices.values() if e.device is not None}
        free = [d for d in found if id(d) not in claimed]
        if selector is not None:
            wanted = str(selector).strip().upper()
            matches = [d for d in free if wanted in _keys(d)]
        else:
            matches = [d for d in free if _is_kind(d, kind)]
        if len(matches) == 1:
            return matches[0], ""
        seen = "; ".join(describe_device(d) + (" (in use)" if id(d) in claimed else "") for d in found) \
            or "no device"
        if selector is not None and not matches:
            return None, f"{what}: no Go Direct device matches {selector!r} by name or serial (found: {seen})"
        if selector is not None:
            return None, f"{what}: {selector!r} matches several Go Direct devices (found: {seen})"
        if not found:
            return None, f"{what}: no Go Direct device found over BLE or USB: is it on, charged and in range?"
        if not matches:
            return None, (f"{what}: no {kind} Go Direct device ({'/'.join(KIND_PREFIXES[kind])}) found "
                          f"(found: {seen}); is it on and in range?")
        return None, (f"{what}: several {kind} Go Direct devices found ({seen}); "
                      "name one by its name or serial number (godirect: {device: ...} in the lab file)")

    def _open(self, entry: _Device, selector, sensor, period_s, use_ble, use_usb, convert) -> int:
        key = (bool(use_ble), bool(use_usb))
        gd = self._gd(use_ble, use_usb, entry.what)
        chosen, why = self._select(self._scan(gd, key, entry.what, fresh=False), entry.kind, selector, entry.what)
        if chosen is None:  # not in the scan another probe made: look again once
            chosen, why = self._select(self._scan(gd, key, entry.what, fresh=True), entry.kind, selector, entry.what)
            if chosen is None:
                raise _error(why)
        entry.device, entry.gd = chosen, gd
        label = entry.label
        opened = False
        try:
            try:
                opened = bool(chosen.open(auto_start=False))
            except Exception as exc:
                raise _error(f"{label}: could not connect: {type(exc).__name__}: {exc}") from exc
            if not opened:
                raise _error(f"{label}: could not connect (the device refused or is out of range)")
            try:
                if sensor is None:
                    chosen.enable_default_sensors()
                else:
                    chosen.enable_sensors([int(sensor)])
                sensors = list(chosen.get_enabled_sensors() or [])
            except Exception as exc:
                raise _error(f"{label}: could not enable its sensor: {type(exc).__name__}: {exc}") from exc
            if not sensors:
                raise _error(f"{label}: sensor {sensor if sensor is not None else '(default)'} is not available")
            converter = None
            if convert is not None:
                try:  # refuses a sensor that measures something else (a thermometer on a GDX-PH)
                    converter = convert(sensors[0])
                except ValueError as exc:
                    raise _error(f"{label}: {exc}") from exc
            try:
                started = chosen.start(period=int(round(period_s * 1000)))
            except Exception as exc:
                raise _error(f"{label}: could not start measurements: {type(exc).__name__}: {exc}") from exc
            if not started:
                raise _error(f"{label}: refused to start measurements")
        except Exception:
            if opened:
                self._quietly(chosen.close, f"{label}: close")
            entry.device = entry.gd = None
            raise
        entry.sensor = sensors[0]
        entry.sensor_number, entry.period_s = sensor, period_s
        if converter is not None:
            entry.convert = converter
        with self._lock:
            self._devices[entry.handle] = entry
        return entry.handle

    def _reconnect(self, handle: int) -> None:
        """Stops, closes and re-opens a device whose link was lost; fails its waiting futures if that fails."""
        with self._lock:
            entry = self._devices.get(handle)
        if entry is None:
            return
        label = entry.label
        self._quietly(entry.device.stop, f"{label}: stop")
        self._quietly(entry.device.close, f"{label}: close")
        try:
            if not entry.device.open(auto_start=False):
                raise RuntimeError("the device refused or is out of range")
            if entry.sensor_number is None:
                entry.device.enable_default_sensors()
            else:
                entry.device.enable_sensors([int(entry.sensor_number)])
            sensors = list(entry.device.get_enabled_sensors() or [])
            if not sensors or not entry.device.start(period=int(round(entry.period_s * 1000))):
                raise RuntimeError("it refused to start measurements")
        except Exception as exc:
            message = f"{entry.failure}; reconnecting failed: {type(exc).__name__}: {exc}"
            with self._lock:
                entry.reconnecting = False
                waiting, entry.waiting = entry.waiting, []
            for _, future in waiting:
                if not future.done():
                    future.set_exception(_error(message))
            return
        log.warning("%s: reconnected after: %s", label, entry.failure)
        with self._lock:
            entry.sensor = sensors[0]
            entry.failure = None
            entry.reconnecting = False
            entry.reconnects += 1

    def reconnects(self, handle: int) -> int:
        """How often the link re-opened this device after losing it."""
        with self._lock:
            entry = self._devices.get(handle)
            return 0 if entry is None else entry.reconnects

    def _close(self, handle: int) -> None:
        with self._lock:
            entry = self._devices.pop(handle, None)
        if entry is None:
            return
        waiting, entry.waiting = entry.waiting, []
        for _, future in waiting:
            future.cancel()
        self._quietly(entry.device.stop, f"{entry.label}: stop")
        self._quietly(entry.device.close, f"{entry.label}: close")

    @staticmethod
    def _quietly(fn: Callable, what: str) -> None:
        try:
            fn()
        except Exception as exc:  # closing must go on
            log.warning("%s failed: %s: %s", what, type(exc).__name__, exc)

    def _shutdown(self) -> None:
        with self._lock:
            self._stopping = True
            handles = list(self._devices)
        for handle in handles:
            self._close(handle)
        while True:  # fail whatever was still queued
            try:
                _, _, future = self._jobs.get_nowait()
            except queue.Empty:
                break
            if future.set_running_or_notify_cancel():
                future.set_exception(_error("the Go Direct link is closed"))
        for gd in self._gds.values():
            self._quietly(gd.quit, "Go Direct quit()")
        self._gds.clear()
        if self.loop is not None:
            self._quietly(self.loop.close, "closing the Go Direct event loop")
