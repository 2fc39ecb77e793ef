"""pH and temperature probes: simulated ones bound to the chemistry, and the Go Direct driver
against a stand-in ``godirect`` module (the BLE sensor cannot exist on this machine)."""

import sys
import threading
import time
import types

import numpy as np
import pytest

from bt_lab.clock import SimulatedClock
from bt_lab.drivers.probes.base import PhProbe, ProbeError, Reading, TemperatureProbe
from bt_lab.drivers.probes.godirect import GoDirectPhProbe, GoDirectProbe, GoDirectTemperatureProbe
from bt_lab.sim.chemistry import HeatingMantle, TitrationFlask
from bt_lab.sim.probes import SimulatedPhProbe, SimulatedProbe, SimulatedTemperatureProbe

# --------------------------------------------------------------------------- simulated


def test_simulated_ph_probe_reads_the_flask_after_its_latency():
    clock = SimulatedClock(100.0)
    flask = TitrationFlask()
    probe = SimulatedPhProbe(flask.ph, clock, seed=1)
    assert isinstance(probe, PhProbe) and probe.unit == "pH"
    assert probe.poll() is None  # nothing requested
    probe.request()
    assert probe.poll() is None  # BLE takes a second
    clock.advance(1.0)
    reading = probe.poll()
    assert isinstance(reading, Reading)
    assert reading.unit == "pH" and reading.time_s == 101.0
    assert reading.value == pytest.approx(flask.ph(), abs=0.1)
    assert probe.poll() is None  # one reading per request
    flask.add_naoh(220.0)
    assert probe.read() > 12.0


def test_simulated_noise_is_seedable_and_of_the_stated_size():
    clock = SimulatedClock()

    def values(seed):
        probe = SimulatedProbe(lambda: 7.0, "ph", clock, noise_sd=0.05, seed=seed)
        return np.array([probe.read() for _ in range(400)])

    a, b, c = values(3), values(3), values(4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.mean() == pytest.approx(7.0, abs=0.01)
    assert a.std() == pytest.approx(0.05, rel=0.15)


def test_temperature_probe_follows_the_mantle_through_clock_jumps():
    clock = SimulatedClock()
    mantle = HeatingMantle(clock)
    probe = SimulatedTemperatureProbe(mantle.temperature_c, clock, noise_sd=0.0)
    assert isinstance(probe, TemperatureProbe) and probe.unit == "degC"
    mantle.set_relay(True)
    probe.request()
    clock.advance_to(3600.0)  # the runner jumped an hour
    reading = probe.poll()
    assert reading.time_s == 3600.0
    assert reading.value == pytest.approx(mantle.temperature_c(), abs=0.01)
    assert reading.value > 45.0


def test_injected_dropout_fails_the_next_measurements_then_recovers():
    clock = SimulatedClock()
    probe = SimulatedPhProbe(lambda: 4.0, clock, latency_s=0.0)
    probe.inject_dropout(2)
    for _ in range(2):
        probe.request()
        with pytest.raises(ProbeError, match="dropout"):
            probe.poll()
    probe.request()
    assert probe.poll().value == pytest.approx(4.0, abs=0.1)
    probe.inject_dropout(None)  # until cleared
    for _ in range(5):
        with pytest.raises(ProbeError):
            probe.read()
    probe.clear_faults()
    assert probe.read() == pytest.approx(4.0, abs=0.1)


def test_injected_stuck_value_and_cancel():
    clock = SimulatedClock()
    truth = {"ph": 3.0}
    probe = SimulatedPhProbe(lambda: truth["ph"], clock, noise_sd=0.0)
    probe.inject_stuck(6.5)
    truth["ph"] = 11.0
    assert probe.read() == 6.5
    probe.clear_faults()
    assert probe.read() == 11.0
    probe.request()
    probe.cancel()
    clock.advance(5.0)
    assert probe.poll() is None


def test_simulated_probe_rejects_bad_settings():
    with pytest.raises(ValueError):
        SimulatedProbe(lambda: 1.0, "conductivity")
    with pytest.raises(ValueError):
        SimulatedProbe(lambda: 1.0, "ph", noise_sd=-1)


# --------------------------------------------------------------------------- Go Direct


class FakeSensor:
    def __init__(self, number, description, units):
        self.sensor_number = number
        self.sensor_description = description
        self.sensor_units = units
        self.values = []
        self.enabled = False

    def clear(self):
        self.values.clear()


class FakeDevice:
    """Behaves as godirect's GoDirectDevice: read() blocks about a period, then appends values."""

    def __init__(self, name, samples, units="pH", fail_after=None):
        self.name = name
        self.serial_number = name.split(" ")[-1]
        self._samples = list(samples)
        self._sensors = {1: FakeSensor(1, "pH", units), 2: FakeSensor(2, "Temperature", "°C")}
        self.period_ms = None
        self.started = self.closed = False
        self.fail_after = fail_after
        self.reads = 0

    def open(self, auto_start=False):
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
        self.period_ms = period
        self.started = True
        return True

    def read(self, timeout=5000):
        time.sleep(0.005)
        self.reads += 1
        if self.fail_after is not None and self.reads > self.fail_after:
            raise OSError("BLE link lost")
        value = self._samples[min(self.reads - 1, len(self._samples) - 1)]
        for s in self.get_enabled_sensors():
            s.values.append(value)
        return True

    def stop(self):
        self.started = False
        return True

    def close(self):
        self.closed = True


def fake_godirect(devices):
    module = types.ModuleType("godirect")
    state = {"quit": 0, "kwargs": None}

    class GoDirect:
        def __init__(self, use_ble=True, use_usb=True):
            state["kwargs"] = (use_ble, use_usb)

        def get_device(self, threshold=-100):
            return devices[0] if devices else None

        def list_devices(self):
            return list(devices)

        def quit(self):
            state["quit"] += 1

    module.GoDirect = GoDirect
    module.state = state
    return module


def wait_reading(probe, timeout_s=2.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        reading = probe.poll()
        if reading is not None:
            return reading
        time.sleep(0.002)
    raise AssertionError("no reading")


def test_godirect_missing_package_gives_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "godirect", None)  # import godirect -> ImportError
    probe = GoDirectPhProbe()
    with pytest.raises(ProbeError, match=r"pip install 'bt-lab\[godirect\]'"):
        probe.open()
    with pytest.raises(ProbeError, match="not open"):
        probe.request()


def test_godirect_probe_streams_readings_and_closes(monkeypatch):
    device = FakeDevice("GDX-PH 0F1002Q7", samples=[4.01, 4.02, 4.03] + [7.5] * 1000)
    module = fake_godirect([device])
    monkeypatch.setitem(sys.modules, "godirect", module)
    probe = GoDirectPhProbe(period_s=0.5, use_ble=True, use_usb=False)
    probe.open()
    assert module.state["kwargs"] == (True, False)
    assert device.started and device.period_ms == 500
    reading = wait_reading_after_request(probe)
    assert reading.unit == "pH" and 4.0 <= reading.value <= 7.5
    time.sleep(0.05)
    assert wait_reading_after_request(probe).value == 7.5  # a fresh sample, not an old one
    assert probe.read(timeout_s=2.0) == 7.5
    probe.close()
    assert device.closed and not device.started and module.state["quit"] == 1
    probe.close()  # twice is fine


def wait_reading_after_request(probe):
    probe.request()
    return wait_reading(probe)


def test_godirect_selects_the_device_by_serial_and_reads_temperature(monkeypatch):
    ph = FakeDevice("GDX-PH 0F1002Q7", samples=[7.0])
    tmp = FakeDevice("GDX-TMP 1A2B3C", samples=[113.0], units="°F")
    tmp._sensors[1] = FakeSensor(1, "Temperature", "°F")
    monkeypatch.setitem(sys.modules, "godirect", fake_godirect([ph, tmp]))
    probe = GoDirectTemperatureProbe(device="1A2B3C", period_s=0.1)
    probe.open()
    try:
        value = wait_reading_after_request(probe).value
        assert value == pytest.approx(45.0)  # 113 degF
        assert probe.unit == "degC"
    finally:
        probe.close()
    with pytest.raises(ProbeError, match="no Go Direct device matches 'ZZZ'"):
        GoDirectProbe(device="ZZZ").open()


def test_godirect_lost_link_and_no_device_raise_probe_errors(monkeypatch):
    device = FakeDevice("GDX-PH 0F1002Q7", samples=[7.0], fail_after=3)
    monkeypatch.setitem(sys.modules, "godirect", fake_godirect([device]))
    probe = GoDirectPhProbe(period_s=0.1)
    probe.open()
    try:
        deadline = time.monotonic() + 2.0
        with pytest.raises(ProbeError, match="BLE link lost"):
            while time.monotonic() < deadline:
                probe.request()
                probe.poll()
                time.sleep(0.01)
    finally:
        probe.close()
    monkeypatch.setitem(sys.modules, "godirect", fake_godirect([]))
    with pytest.raises(ProbeError, match="no Go Direct device found"):
        GoDirectPhProbe().open()


def test_godirect_old_sample_does_not_answer_a_new_request(monkeypatch):
    device = FakeDevice("GDX-PH 0F1002Q7", samples=[7.0])
    real_read = device.read

    def one_sample_then_silence(timeout=5000):
        if device.reads == 0:
            return real_read(timeout)
        time.sleep(0.005)
        return False  # connected, but no more samples

    device.read = one_sample_then_silence
    monkeypatch.setitem(sys.modules, "godirect", fake_godirect([device]))
    clock = SimulatedClock(10.0)
    probe = GoDirectPhProbe(clock=clock, timeout_s=5.0)
    probe.open()
    try:
        deadline = time.monotonic() + 2.0
        while device.reads == 0 and time.monotonic() < deadline:
            time.sleep(0.002)
        time.sleep(0.02)
        clock.advance_to(11.0)  # the one sample was stamped at 10.0
        probe.request()
        assert probe.poll() is None
        clock.advance_to(16.5)
        with pytest.raises(ProbeError, match="no sample within 5 s"):
            probe.poll()
    finally:
        probe.close()
    assert not any(t.name.startswith("godirect") for t in threading.enumerate())


def test_the_probe_table_holds_every_real_driver_and_kind_a_lab_file_may_name():
    import dataclasses

    from bt_lab.config.lab import PROBE_DRIVERS as LAB_PROBE_DRIVERS
    from bt_lab.config.lab import load_lab
    from bt_lab.drivers.probes import PROBE_DRIVERS, make_probe
    from bt_lab.drivers.probes.base import PROBE_UNITS, Probe

    assert set(PROBE_DRIVERS) == set(LAB_PROBE_DRIVERS) - {"sim"}
    for driver, kinds in PROBE_DRIVERS.items():
        assert set(kinds) == set(PROBE_UNITS), driver
        assert all(issubclass(cls, Probe) and cls.kind == kind for kind, cls in kinds.items())
    lab = load_lab("devices/real_lab.example.yaml")
    for entry in lab.probes.values():
        probe = make_probe(entry, SimulatedClock())  # not opened: no scan
        assert (probe.kind, probe.name, probe.device_selector, probe.is_open) == \
            (entry.kind, entry.name, entry.device, False)
    entry = next(iter(lab.probes.values()))
    with pytest.raises(ValueError, match=rf"probe {entry.name}: driver 'sim' is not a real driver"):
        make_probe(dataclasses.replace(entry, driver="sim"), SimulatedClock())
