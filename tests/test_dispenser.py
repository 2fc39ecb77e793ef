"""Dispensers: the flow models, the reservoir model, and compensation on the full stack
(Dispenser -> Arduino driver -> pyserial -> pty -> emulated firmware -> reservoir model).

Tolerance for the compensated 25 x 4 mL titration.  The firmware times each opening on
the simulated clock to 1 ms, which is 0.0008 mL at 0.8 mL/s (0.02 % of 4 mL); serial
latency does not enter because the board, not the host, ends the opening.  What is left
is the calibration error eps (the true flow is (1 + eps) times the lab file's): it scales
every dose by about (1 + eps), and because the true fill then falls a little faster than
the tracked one, later doses move by a further ~eps * (dV / 2 V) < 0.15 % here.  So each
dose must be within (|eps| + 0.5 %) of 4 mL.  An uncompensated constant-flow driver is
13 % short by the last dose (sqrt(300 / 400) = 0.87), far outside that band.
"""

from __future__ import annotations

import math
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bt_lab.clock import SimulatedClock
from bt_lab.drivers.arduino import Arduino
from bt_lab.drivers.dispenser import (
    Calibration,
    ConstantFlow,
    DispenseError,
    Dispenser,
    DispenseRefused,
    GravityFeed,
    calibration_from_weighing,
    split_opening,
)
from bt_lab.sim.arduino import ArduinoEmulator
from bt_lab.sim.reservoir import GravityReservoir, drain_volume_ml

CAL = Calibration(flow_ml_per_s=0.80, at_volume_ml=400.0)


class Bench:
    """One dispenser on channel 0 of an emulated board, its reservoir on the same clock."""

    def __init__(self, *, flow_error=0.0, fill_ml=400.0, head_ml=0.0, watchdog_s=2.0, heartbeat=True,
                 valve_cap_ms=10000):
        self.clock = SimulatedClock(1000.0)
        self.emulator = ArduinoEmulator(clock=self.clock, watchdog_s=watchdog_s, valve_cap_ms=valve_cap_ms)
        self.reservoir = GravityReservoir.from_calibration(
            CAL.flow_ml_per_s, CAL.at_volume_ml, fill_ml, flow_error=flow_error, head_ml=head_ml,
            capacity_ml=500.0, dead_volume_ml=20.0, clock=self.clock,
        )
        self.events = []
        self.emulator.on_change(self.reservoir.listener(0))
        self.emulator.on_change(lambda *e: self.events.append(e))
        self.emulator.start()
        self.arduino = Arduino(self.emulator.path, heartbeat=heartbeat)

    def dispenser(self, flow=CAL, fill_ml=400.0) -> Dispenser:
        return Dispenser(self.arduino, 0, flow, fill_ml, clock=self.clock, name="NaOH")

    def dose(self, dispenser: Dispenser, volume_ml: float) -> float:
        """Runs one dose as the runner would (jumping the clock) and returns what arrived."""
        dispenser.start(volume_ml)
        while not dispenser.poll():
            self.clock.advance_to(dispenser.next_deadline())
        return self.reservoir.take_delivered()

    def close(self):
        self.arduino.close()
        self.emulator.stop()


@pytest.fixture
def bench_factory():
    benches = []

    def make(**kw):
        benches.append(Bench(**kw))
        return benches[-1]

    yield make
    for b in benches:
        b.close()


# ----------------------------------------------------------------------------- models


@given(fill=st.floats(1.0, 500.0), fraction=st.floats(0.001, 1.0))
def test_gravity_feed_time_and_volume_are_inverse(fill, fraction):
    model = GravityFeed(CAL)
    volume = fill * fraction
    t = model.open_time_s(fill, volume)
    assert model.delivered_ml(fill, t) == pytest.approx(volume, rel=1e-9, abs=1e-9)


def test_gravity_feed_matches_the_calibration_for_small_doses():
    model = GravityFeed(CAL)
    assert model.open_time_s(400.0, 0.01) == pytest.approx(0.01 / 0.80, rel=1e-4)
    assert model.flow_ml_per_s(100.0) == pytest.approx(0.40)  # a quarter of the head: half the flow
    assert model.open_time_s(300.0, 4.0) > ConstantFlow(CAL).open_time_s(300.0, 4.0) * 1.14


def test_calibration_from_one_weighed_opening_recovers_the_flow():
    true = GravityReservoir(400.0, 0.83, 400.0)
    true.valve_changed(True, 0.0)
    true.valve_changed(False, 10.0)
    cal = calibration_from_weighing(true.delivered_ml, 10.0, 400.0)
    assert cal.flow_ml_per_s == pytest.approx(0.83, rel=1e-12)
    assert true.delivered_ml / 10.0 == pytest.approx(0.83, rel=0.006)  # the simple V / t is close too
    with pytest.raises(ValueError, match="between 0 and the fill"):
        calibration_from_weighing(500.0, 10.0, 400.0)


@pytest.mark.parametrize("head_ml", [0.0, 80.0])
def test_reservoir_closed_form_matches_integration(head_ml):
    res = GravityReservoir(350.0, 0.8, 400.0, head_ml=head_ml)
    v, dt = 350.0, 1e-3
    for _ in range(60_000):  # 60 s, midpoint steps
        v -= dt * res.flow_at(v - 0.5 * dt * res.flow_at(v))
    assert drain_volume_ml(350.0, 60.0, 0.8, 400.0, head_ml) == pytest.approx(v, abs=1e-6)


def test_reservoir_runs_dry_and_stops():
    res = GravityReservoir(2.0, 0.8, 400.0)
    res.valve_changed(True, 0.0)
    res.valve_changed(False, 3600.0)
    assert res.volume_at(3600.0) == 0.0
    assert res.delivered_ml == pytest.approx(2.0)
    with pytest.raises(ValueError, match="capacity"):
        GravityReservoir(490.0, 0.8, 400.0, capacity_ml=500.0, dead_volume_ml=20.0)


@given(total=st.integers(0, 10**6), cap=st.integers(1000, 65535))
def test_split_opening_respects_the_cap(total, cap):
    parts = split_opening(total, cap)
    assert sum(parts) == total
    assert all(1 <= p <= cap for p in parts)
    assert len(parts) == -(-total // cap)
    assert not parts or max(parts) - min(parts) <= 1


def test_split_opening_small_cases():
    assert split_opening(0, 10) == []
    assert split_opening(25, 10) == [9, 8, 8]
    assert split_opening(3, 1) == [1, 1, 1]


# ----------------------------------------------------------------------------- full stack


@pytest.mark.parametrize("flow_error", [0.0, 0.02, -0.02])
def test_compensated_titration_stays_within_tolerance(bench_factory, flow_error):
    bench = bench_factory(flow_error=flow_error)
    dispenser = bench.dispenser()
    tolerance = abs(flow_error) + 0.005
    doses = [bench.dose(dispenser, 4.0) for _ in range(25)]
    for i, d in enumerate(doses):
        assert abs(d / 4.0 - 1.0) <= tolerance, f"dose {i + 1}: {d:.4f} mL"
    assert abs(sum(doses) / 100.0 - 1.0) <= tolerance
    # the tracked fill follows the true one
    assert dispenser.fill_ml == pytest.approx(bench.reservoir.volume_ml, abs=100 * abs(flow_error) + 0.05)
    # the openings grew as the head fell: that is the compensation
    opens = [b[3] - a[3] for a, b in zip(bench.events[::2], bench.events[1::2])]
    assert len(opens) == 25 and opens[-1] > opens[0] * 1.14


def test_uncompensated_constant_flow_drifts(bench_factory):
    bench = bench_factory()
    drifting = bench.dispenser(flow=ConstantFlow(CAL))
    doses = [bench.dose(drifting, 4.0) for _ in range(25)]
    assert all(b < a for a, b in zip(doses, doses[1:]))  # every dose smaller than the last
    assert doses[0] == pytest.approx(3.99, abs=0.01)
    assert doses[-1] < 4.0 * 0.90  # 10 % short, far outside the compensated band
    assert sum(doses) < 95.0
    # and it believes it delivered 100 mL
    assert drifting.fill_ml == pytest.approx(300.0)
    assert bench.reservoir.volume_ml > 305.0


def test_long_dose_is_split_at_the_firmware_cap(bench_factory):
    bench = bench_factory()
    dispenser = bench.dispenser()
    delivered = bench.dose(dispenser, 100.0)  # ~134 s of opening, cap 10 s
    assert delivered == pytest.approx(100.0, rel=0.005)
    opened = [e for e in bench.events if e[2]]
    closed = [e for e in bench.events if not e[2]]
    assert len(opened) == len(closed) == 14
    spans = [c[3] - o[3] for o, c in zip(opened, closed)]
    assert max(spans) <= 10.0 + 1e-9
    # back to back: each opening starts when the previous one ends
    assert all(o[3] == pytest.approx(c[3], abs=1e-9) for c, o in zip(closed, opened[1:]))
    assert sum(spans) == pytest.approx(dispenser.last_open_ms / 1000.0, abs=1e-6)


def test_refuses_what_it_cannot_deliver(bench_factory):
    bench = bench_factory(fill_ml=10.0)
    dispenser = bench.dispenser(fill_ml=10.0)
    for bad in (12.0, 0.0, -1.0, math.nan, 1e-5):  # 1e-5 mL: under 1 ms of flow
        with pytest.raises(DispenseRefused):
            dispenser.start(bad)
    assert bench.events == [] and dispenser.fill_ml == 10.0
    with pytest.raises(DispenseRefused, match="only 10.00 mL left"):
        dispenser.start(10.5)
    dispenser.start(1.0)
    with pytest.raises(DispenseRefused, match="already running"):
        dispenser.start(1.0)
    dispenser.cancel()


def test_cancel_closes_the_valve_and_accounts_for_the_volume(bench_factory):
    bench = bench_factory()
    dispenser = bench.dispenser()
    dispenser.start(10.0)  # ~12.6 s: two openings
    assert not dispenser.poll()
    bench.clock.advance_to(dispenser.next_deadline())
    assert not dispenser.poll()  # the second opening starts
    bench.clock.advance_to(bench.clock.now() + 1.0)
    estimate = dispenser.cancel()
    assert not bench.emulator.valves[0]
    assert not dispenser.busy and dispenser.poll()
    delivered = bench.reservoir.take_delivered()
    assert 0.0 < estimate < 10.0
    assert estimate == pytest.approx(delivered, rel=1e-3)
    assert dispenser.fill_ml == pytest.approx(400.0 - estimate)


def test_watchdog_during_a_dose_is_reported(bench_factory):
    bench = bench_factory(watchdog_s=0.3, heartbeat=False)
    dispenser = bench.dispenser()
    dispenser.start(4.0)
    time.sleep(0.6)  # the host falls silent: the board closes everything
    assert not bench.emulator.valves[0]
    bench.clock.advance_to(dispenser.next_deadline())
    with pytest.raises(DispenseError, match="watchdog"):
        dispenser.poll()
    assert not dispenser.busy


def test_accepts_the_lab_files_calibration(bench_factory):
    from bt_lab.config.lab import Calibration as LabCalibration

    bench = bench_factory()
    dispenser = Dispenser(bench.arduino, 0, LabCalibration(0.80, 400.0), 400.0, clock=bench.clock)
    assert isinstance(dispenser.model, GravityFeed)
    assert bench.dose(dispenser, 4.0) == pytest.approx(4.0, rel=0.005)


class _WeldedValve:
    """The real board behind it, but its channel 0 reports open after every opening's end (a valve
    that did not close: a hardware fault the emulated firmware cannot have)."""

    def __init__(self, arduino):
        self.arduino = arduino

    def __getattr__(self, name):
        return getattr(self.arduino, name)

    def status(self):
        s = dict(self.arduino.status())
        s["valves"] = (True,) + tuple(s["valves"][1:])
        s["valve_ms_left"] = (0,) + tuple(s["valve_ms_left"][1:])
        return s


def test_a_valve_still_open_after_its_end_counts_the_whole_time_it_was_open(bench_factory):
    """(review 9) the host closing a valve that stayed open counted only the planned opening: the
    overrun (at least settle_s of flow) was lost from the ledger."""
    bench = bench_factory()
    dispenser = Dispenser(_WeldedValve(bench.arduino), 0, CAL, 400.0, clock=bench.clock, name="NaOH")
    seen = []
    dispenser.on_valve = lambda event, **f: seen.append((event, dict(f, at=bench.clock.now())))
    planned_s = dispenser.open_time_s(4.0)
    dispenser.start(4.0)
    with pytest.raises(DispenseError, match="still open"):
        while not dispenser.poll():
            bench.clock.advance_to(max(dispenser.next_deadline(), bench.clock.now() + 0.1))
    opened = [f["at"] for e, f in seen if e == "valve_opened"][0]  # (after the board confirmed it)
    open_s = [f["at"] for e, f in seen if e == "valve_closed"][-1] - opened
    assert open_s > planned_s + dispenser.settle_s
    closed = [f for e, f in seen if e == "valve_closed"][-1]
    # at least what the valve's whole open time delivers (the flow model over that time)
    assert closed["delivered_ml"] >= dispenser.model.delivered_ml(400.0, open_s) - 1e-6
    assert dispenser.last_volume_ml == closed["delivered_ml"] > 4.0
    assert dispenser.fill_ml == pytest.approx(400.0 - closed["delivered_ml"])
