"""Go Direct probes against a stand-in ``godirect`` that keeps the vendor's single-loop rule.

godirect 1.2.1 (over bleak) captures ``asyncio.get_event_loop()`` of the scanning thread in every
BLE device object and runs that loop with ``run_until_complete`` for every open, read and close.
The stand-in below does exactly that with a real asyncio loop, so two probes read from two threads
fail here as they fail on the bench ("This event loop is already running"). The adapter code under
test is the real one (``GoDirectProbe`` and ``GoDirectLink``).
"""

import asyncio
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
import types
from pathlib import Path

import pytest

from bt_lab.clock import SimulatedClock
from bt_lab.drivers.godirect_link import GoDirectLink
from bt_lab.drivers.probes.base import ProbeError
from bt_lab.drivers.probes.godirect import GoDirectPhProbe, GoDirectTemperatureProbe


class BleakError(Exception):
    """bleak.exc.BleakError's stand-in."""


class StandInSensor:
    def __init__(self, number, description, units):
        self.sensor_number = number
        self.sensor_description = description
        self.sensor_units = units
        self.values = []
        self.enabled = False

    def clear(self):
        self.values = []


class StandInDevice:
    """A GoDirectDeviceBleak: bound to the event loop of the thread that scanned for it."""

    def __init__(self, spec, state):
        self._loop = asyncio.get_event_loop()  # what godirect's GoDirectDeviceBleak.__init__ does
        self._state = state
        self.spec = spec
        self.name = spec["name"]
        self.serial_number = ""  # known only after open(), as with BLE advertisements
        self.type = "BLE"
        self.rssi = spec.get("rssi", -60)
        self._sensors = {1: StandInSensor(1, spec.get("description", "pH"), spec.get("units", "pH"))}
        self._next_due = None
        self._period_s = 1.0
        self.reads = 0
        state["devices"].append(self)

    def _run_loop(self, seconds):
        self._state["threads"].add(threading.get_ident())
        self._loop.run_until_complete(asyncio.sleep(seconds))

    def open(self, auto_start=False):
        self._run_loop(0.005 + self.spec.get("open_delay_s", 0.0))
        self._state["opens"] = self._state.get("opens", 0) + 1
        if self.spec.get("open_raises"):
            raise self.spec["open_raises"]
        if self.spec.get("reopen_raises") and self._state["opens"] > 1:
            raise self.spec["reopen_raises"]
        self.serial_number = self.name.split(" ")[-1]
        return True

    def enable_default_sensors(self):
        self._sensors[1].enabled = True

    def enable_sensors(self, numbers):
        for n in numbers:
            if n in self._sensors:
                self._sensors[n].enabled = True

    def get_enabled_sensors(self):
        return [s for s in self._sensors.values() if s.enabled]

    def start(self, period=None):
        self._run_loop(0.005)
        if self.spec.get("start_fails"):
            return False
        self._period_s = (period or 1000) / 1000.0
        self._next_due = time.monotonic() + self._period_s
        self._state["started"].add(self.name)
        return True

    def read(self, timeout=5000):
        """godirect's _read: try the notification queue, else run the loop for 10 ms, up to timeout."""
        for _ in range(max(int(timeout / 10), 0)):
            if self.spec.get("read_raises") and self.reads >= self.spec.get("fail_after", 0):
                raise self.spec["read_raises"]
            if self.reads == self.spec.get("drop_once_at") and not self.spec.get("dropped"):
                self.spec["dropped"] = True
                raise BleakError("Characteristic notification stopped: device disconnected")
            if self._next_due is not None and time.monotonic() >= self._next_due and not self.spec.get("silent"):
                self._next_due += self._period_s
                self.reads += 1
                for s in self.get_enabled_sensors():
                    s.values.append(self.spec["values"][min(self.reads - 1, len(self.spec["values"]) - 1)])
                self._run_loop(0)
                return True
            self._run_loop(0.01)
        return False

    def stop(self):
        self._run_loop(0.002)
        self._state["stopped"].add(self.name)
        return True

    def close(self):
        self._run_loop(0.002)
        self._state["closed"].append(self.name)


def stand_in_godirect(specs, scan_raises=None, init_raises=None):
    module = types.ModuleType("godirect")
    state = {"quit": 0, "devices": [], "threads": set(), "started": set(), "stopped": set(), "closed": [],
             "scans": 0}

    class GoDirect:
        BLE_AUTO_CONNECT_RSSI_THRESHOLD = -50

        def __init__(self, use_ble=True, use_usb=True):
            if init_raises is not None:
                raise init_raises
            self._loop = None

        def list_devices(self):
            state["scans"] += 1
            if scan_raises is not None:
                raise scan_raises
            loop = asyncio.get_event_loop()  # the bleak backend's scan runs the caller's loop
            state["threads"].add(threading.get_ident())
            loop.run_until_complete(asyncio.sleep(0.01))
            return [StandInDevice(spec, state) for spec in specs]

        def get_device(self, threshold=None):
            threshold = self.BLE_AUTO_CONNECT_RSSI_THRESHOLD if threshold is None else threshold
            devices = self.list_devices()
            best = max(devices, key=lambda d: d.rssi, default=None)
            return best if best is not None and best.rssi > threshold else None

        def quit(self):
            state["quit"] += 1

    module.GoDirect = GoDirect
    module.state = state
    return module


PH = {"name": "GDX-PH 0F1002Q7", "values": [4.01, 4.02, 4.03, 7.5], "rssi": -72}
TMP = {"name": "GDX-TMP 1A2B3C", "values": [25.0, 25.5, 26.0], "units": "°C", "description": "Temperature",
       "rssi": -80}


@pytest.fixture
def godirect(monkeypatch):
    def install(specs, **kwargs):
        module = stand_in_godirect(specs, **kwargs)
        monkeypatch.setitem(sys.modules, "godirect", module)
        return module

    yield install
    assert not any(t.name.startswith("godirect") for t in threading.enumerate() if t.is_alive()), \
        "a Go Direct thread outlived its probes"


def reading_of(probe, timeout_s=3.0):
    probe.request()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        reading = probe.poll()
        if reading is not None:
            return reading
        time.sleep(0.002)
    raise AssertionError(f"no reading from {probe.name}")


def test_two_probes_read_together_through_one_event_loop_thread(godirect):
    module = godirect([PH, TMP])
    ph = GoDirectPhProbe(device="GDX-PH 0F1002Q7", period_s=0.05, name="ph")
    thermometer = GoDirectTemperatureProbe(device="1A2B3C", period_s=0.05, name="thermometer")
    ph.open()
    thermometer.open()
    try:
        assert ph.device_name == "GDX-PH 0F1002Q7" and thermometer.device_name == "GDX-TMP 1A2B3C"
        values = {"ph": [], "thermometer": []}
        deadline = time.monotonic() + 0.6
        while time.monotonic() < deadline:  # both probes, interleaved, as the runner reads them
            for probe in (ph, thermometer):
                probe.request()
            for probe in (ph, thermometer):
                reading = probe.poll()
                while reading is None:
                    time.sleep(0.002)
                    reading = probe.poll()
                values[probe.name].append(reading.value)
        assert len(values["ph"]) >= 3 and len(values["thermometer"]) >= 3
        assert set(values["ph"]) <= {4.01, 4.02, 4.03, 7.5} and values["ph"][-1] == 7.5
        assert set(values["thermometer"]) <= {25.0, 25.5, 26.0}
        assert len(module.state["threads"]) == 1  # every vendor call ran on the link's thread
        assert module.state["scans"] == 1  # the second probe reused the first one's scan
    finally:
        ph.close()
        assert thermometer.read(timeout_s=2.0) == 26.0  # the other probe keeps reading
        thermometer.close()
    assert module.state["quit"] == 1
    assert sorted(module.state["closed"]) == ["GDX-PH 0F1002Q7", "GDX-TMP 1A2B3C"]
    assert module.state["stopped"] == {"GDX-PH 0F1002Q7", "GDX-TMP 1A2B3C"}


def test_without_a_name_the_one_device_of_the_kind_is_taken_at_any_signal(godirect):
    godirect([TMP, PH])  # -72 and -80 dBm: below godirect's -50 dBm auto-connect threshold
    with GoDirectPhProbe(period_s=0.05) as ph, GoDirectTemperatureProbe(period_s=0.05) as thermometer:
        ph.open()
        thermometer.open()
        assert ph.device_name == "GDX-PH 0F1002Q7" and thermometer.device_name == "GDX-TMP 1A2B3C"
        assert reading_of(ph).unit == "pH"


def test_a_name_that_matches_nothing_or_several_lists_what_was_found(godirect):
    second = dict(PH, name="GDX-PH 0F2003X1")
    module = godirect([PH, second, TMP])
    with pytest.raises(ProbeError) as info:
        GoDirectPhProbe(name="ph").open()
    message = str(info.value)
    assert "probe 'ph'" in message and "several ph Go Direct devices" in message
    assert "GDX-PH 0F1002Q7" in message and "GDX-PH 0F2003X1" in message and "GDX-TMP 1A2B3C" in message
    with pytest.raises(ProbeError, match=r"no Go Direct device matches '0F' by name or serial \(found: GDX-PH"):
        GoDirectPhProbe(device="0F", name="ph").open()  # a part of a serial is not a serial
    with pytest.raises(ProbeError, match="-72 dBm"):
        GoDirectPhProbe(device="nope").open()
    with GoDirectPhProbe(device="gdx-ph 0f2003x1", period_s=0.05) as probe:  # case does not matter
        probe.open()
        assert probe.device_name == "GDX-PH 0F2003X1"
    assert module.state["quit"] >= 1


@pytest.mark.parametrize("fault, expected", [
    ({"scan_raises": FileNotFoundError(2, "No such file or directory: 'bluetoothctl'")},
     r"probe 'ph': scanning for Go Direct devices failed: FileNotFoundError"),
    ({"init_raises": BleakError("No Bluetooth adapters found.")},
     r"probe 'ph': Go Direct could not start .*BleakError: No Bluetooth adapters found"),
    ({"spec": dict(PH, open_raises=BleakError("Device with address AA:BB was not found."))},
     r"probe 'ph' \(Go Direct GDX-PH 0F1002Q7 \(BLE, -72 dBm\)\): could not connect: BleakError"),
    ({"spec": dict(PH, start_fails=True)},
     r"probe 'ph' \(Go Direct GDX-PH 0F1002Q7.*refused to start measurements"),
])
def test_every_vendor_error_is_a_probe_error_naming_the_device_and_quit_runs(godirect, fault, expected):
    spec = fault.pop("spec", PH)
    module = godirect([spec], **fault)
    probe = GoDirectPhProbe(name="ph")
    with pytest.raises(ProbeError, match=expected):
        probe.open()
    assert not probe.is_open
    assert module.state["quit"] == (0 if "init_raises" in fault else 1)  # quit() on every GoDirect made
    if spec.get("start_fails"):
        assert module.state["closed"] == ["GDX-PH 0F1002Q7"]  # an opened device is closed again
    with pytest.raises(ProbeError, match="not open"):
        probe.request()


def test_a_lost_link_fails_the_pending_reading_with_the_device_name(godirect):
    module = godirect([dict(PH, read_raises=BleakError("Not connected"), fail_after=2)])
    with GoDirectPhProbe(period_s=0.03, name="ph") as probe:
        probe.open()
        reading_of(probe)
        with pytest.raises(ProbeError, match=r"probe 'ph' \(Go Direct GDX-PH 0F1002Q7.*read failed: BleakError: Not"):
            for _ in range(20):
                reading_of(probe)
    assert module.state["quit"] == 1


def wait_lost(probe, timeout_s=3.0):
    entry = probe._link._devices[probe._handle]
    deadline = time.monotonic() + timeout_s
    while entry.failure is None and time.monotonic() < deadline:
        time.sleep(0.005)
    assert entry.failure is not None, "the stand-in never dropped the link"
    return entry.failure


def test_a_dropout_is_reconnected_by_the_next_request(godirect):
    module = godirect([dict(PH, drop_once_at=1)])
    with GoDirectPhProbe(period_s=0.03, name="ph") as probe:
        probe.open()
        assert "read failed: BleakError: Characteristic notification stopped" in wait_lost(probe)
        assert module.state["opens"] == 1
        assert reading_of(probe).value in (4.02, 4.03, 7.5)  # the request reconnects first, then reads
        assert module.state["opens"] == 2 and probe._link.reconnects(probe._handle) == 1
    assert len(module.state["threads"]) == 1 and module.state["quit"] == 1


def test_a_failed_reconnect_fails_the_request_and_the_next_one_tries_again(godirect):
    module = godirect([dict(PH, drop_once_at=1, reopen_raises=BleakError("Device was not found"))])
    with GoDirectPhProbe(period_s=0.03, name="ph") as probe:
        probe.open()
        wait_lost(probe)
        for opens in (2, 3):
            with pytest.raises(ProbeError, match=r"probe 'ph' \(Go Direct GDX-PH 0F1002Q7.*read failed: .*"
                                                 r"reconnecting failed: BleakError: Device was not found"):
                reading_of(probe)
            assert module.state["opens"] == opens  # one reconnect per request
    assert module.state["quit"] == 1


def test_time_s_is_the_clock_time_the_host_received_the_sample(godirect):
    godirect([PH])

    clock = SimulatedClock(100.0)
    with GoDirectPhProbe(period_s=0.05, clock=clock) as probe:
        probe.open()
        clock.advance_to(200.0)
        reading = reading_of(probe)
        assert reading.time_s == 200.0  # received after the request, never stamped before it
        clock.advance_to(300.0)
        assert reading_of(probe).time_s == 300.0  # the 200.0 sample does not answer a later request


def test_the_shared_link_stops_when_its_last_probe_closes(godirect):
    godirect([PH])
    probe = GoDirectPhProbe(period_s=0.05)
    probe.open()
    link = GoDirectLink._shared
    assert link is not None and link.running
    probe.close()
    assert GoDirectLink._shared is None and not link.running


def test_a_probe_that_never_answers_times_out_without_blocking_or_spinning_the_runner(godirect):
    godirect([dict(PH, silent=True)])  # connected, streaming, but no sample ever arrives

    clock = SimulatedClock()
    with GoDirectPhProbe(period_s=1.0, timeout_s=10.0, clock=clock, name="ph") as probe:
        probe.open()
        probe.request()
        assert probe.poll() is None  # pending: poll answers at once
        assert probe.next_deadline() == 1.0  # the sample is due one period after the request
        for now in (1.0, 1.5, 4.0, 9.99):  # late: the runner must not be told to tick at once, forever
            clock.advance_to(now)
            assert probe.poll() is None
            due = probe.next_deadline()
            assert now < due <= 10.0, (now, due)  # a later look, and never past the timeout
        clock.advance_to(10.01)
        with pytest.raises(ProbeError, match="'ph' sent no sample within 10 s"):
            probe.poll()
        assert probe.next_deadline() is None


def test_a_process_that_exits_without_closing_its_probes_still_disconnects_them(tmp_path):
    # On Linux BlueZ keeps a BLE connection that the process never closed: the probe stops
    # advertising and the next run's scan cannot find it. The link's own thread is a daemon, so
    # only an exit hook can stop it in time.
    script = tmp_path / "leave_open.py"
    script.write_text(textwrap.dedent(f"""
        import atexit, sys
        seen = {{}}  # registered first, so it runs last, after bt-lab's own exit hooks
        atexit.register(lambda: print("at exit:", sorted(seen["state"]["closed"]), seen["state"]["quit"]))
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_godirect import PH, TMP, stand_in_godirect
        module = stand_in_godirect([PH, TMP])
        seen["state"] = module.state
        sys.modules["godirect"] = module
        from bt_lab.drivers.probes.godirect import GoDirectPhProbe, GoDirectTemperatureProbe
        ph = GoDirectPhProbe(period_s=0.05, name="ph")
        ph.open()
        GoDirectTemperatureProbe(period_s=0.05, name="thermometer").open()
        print("read", ph.read(timeout_s=5.0))
        # no close(): a script that forgot, or one that ended with an exception
    """))
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "read 4.0" in r.stdout
    assert "at exit: ['GDX-PH 0F1002Q7', 'GDX-TMP 1A2B3C'] 1" in r.stdout, r.stdout + r.stderr


def test_ctrl_c_while_a_probe_opens_leaves_no_device_connected(godirect):
    module = godirect([dict(PH, open_delay_s=0.5)])
    probe = GoDirectPhProbe(period_s=0.05, name="ph")
    timer = threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGINT))  # Ctrl-C during the connect
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            probe.open()
    finally:
        timer.cancel()
    assert not probe.is_open
    deadline = time.monotonic() + 5.0
    while module.state["quit"] == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert module.state["opens"] == 1 and module.state["closed"] == ["GDX-PH 0F1002Q7"]  # opened, then closed
    assert module.state["quit"] == 1 and GoDirectLink._shared is None


def test_ctrl_c_while_a_second_probe_opens_closes_that_device_and_the_first_reads_on(godirect):
    module = godirect([TMP, dict(PH, open_delay_s=0.5)])
    thermometer = GoDirectTemperatureProbe(period_s=0.05, name="thermometer")
    thermometer.open()
    try:
        probe = GoDirectPhProbe(period_s=0.05, name="ph")
        timer = threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGINT))
        timer.start()
        try:
            with pytest.raises(KeyboardInterrupt):
                probe.open()
        finally:
            timer.cancel()
        deadline = time.monotonic() + 5.0
        while "GDX-PH 0F1002Q7" not in module.state["closed"] and time.monotonic() < deadline:
            time.sleep(0.01)
        assert module.state["closed"] == ["GDX-PH 0F1002Q7"]  # the link finished connecting, then closed it
        assert thermometer.read(timeout_s=2.0) in (25.0, 25.5, 26.0)
    finally:
        thermometer.close()
    assert module.state["quit"] == 1


@pytest.mark.filterwarnings("ignore:coroutine 'sleep' was never awaited")  # the refused run's coroutine
def test_the_stand_in_keeps_godirects_single_loop_rule():
    # What the old code did (each probe read from its own thread) fails on the stand-in, as on the
    # bench: both devices hold the scanning thread's loop, and one thread is running it.
    module = stand_in_godirect([PH, TMP])
    loop = asyncio.new_event_loop()
    asyncio.set_event_loop(loop)
    try:
        ph, thermometer = module.GoDirect().list_devices()
        errors = []
        busy = threading.Thread(target=ph._run_loop, args=(0.4,))  # a long read of one probe
        busy.start()
        time.sleep(0.1)

        def second():
            try:
                thermometer.open()
            except RuntimeError as exc:
                errors.append(str(exc))

        other = threading.Thread(target=second)
        other.start()
        other.join()
        busy.join()
        assert errors == ["This event loop is already running"]
    finally:
        asyncio.set_event_loop(None)
        loop.close()


@pytest.mark.parametrize("probe_class, device, units", [
    (GoDirectTemperatureProbe, "GDX-PH 0F1002Q7", "pH"),  # a copy-pasted device name in the lab file
    (GoDirectPhProbe, "1A2B3C", "°C"),
])
def test_a_probe_on_a_device_that_measures_something_else_is_refused(godirect, probe_class, device, units):
    # Read anyway, a pH of 4.01 would be logged as 4.01 degC (or a temperature as a pH).
    module = godirect([PH, TMP])
    probe = probe_class(device=device, period_s=0.05, name="probe")
    with pytest.raises(ProbeError, match=rf"probe 'probe'.*measures {units}, not a"):
        probe.open()
    assert not probe.is_open and module.state["closed"] == [next(d.name for d in module.state["devices"]
                                                                 if device in d.name)]
    assert module.state["quit"] == 1
    with GoDirectTemperatureProbe(device="1A2B3C", period_s=0.05) as thermometer:  # the right one reads
        thermometer.open()
        assert reading_of(thermometer).unit == "degC"


def test_a_thermometer_in_fahrenheit_spelt_as_the_device_spells_it_reads_in_degc(godirect):
    godirect([dict(TMP, units="ºF", values=[77.0])])  # U+00BA, as some firmware writes the degree sign
    with GoDirectTemperatureProbe(period_s=0.05) as thermometer:
        thermometer.open()
        assert reading_of(thermometer).value == pytest.approx(25.0)
