"""The emulated board: a real pty, the firmware's core, the two clocks, the listener hook, the CLI."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
import serial

from bt_lab.clock import SimulatedClock
from bt_lab.drivers.arduino import Arduino, frame_request, parse_reply
from bt_lab.sim.arduino import ArduinoEmulator


@pytest.fixture(params=["compiled", "python"])
def core(request):
    if request.param == "compiled":
        import shutil

        if shutil.which("g++") is None:
            pytest.skip("g++ is not installed: only the Python port can run here")
    return request.param


@pytest.fixture
def board(core):
    clock = SimulatedClock(100.0)
    emulator = ArduinoEmulator(clock=clock, watchdog_s=0.3, n_valves=4, n_relays=2, core=core)
    events = []
    emulator.on_change(lambda *e: events.append(e))
    emulator.start()
    yield emulator, clock, events
    emulator.stop()


def raw_port(emulator) -> serial.Serial:
    return serial.Serial(emulator.pty_path, 115200, timeout=1.0)


def ask(port: serial.Serial, line: bytes):
    port.write(line)
    return parse_reply(port.readline())


def wait_for(predicate, timeout=2.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


def test_core_in_use_is_reported(board, core):
    emulator, _, _ = board
    assert emulator.core_in_use == core
    assert ("compiled with g++" in emulator.core_description) == (core == "compiled")
    assert ("Python port" in emulator.core_description) == (core == "python")


def test_valve_timing_follows_the_injected_clock_even_when_it_jumps(board):
    emulator, clock, events = board
    with raw_port(emulator) as port:
        assert ask(port, frame_request(1, "VALVE", 2, 3000)).ok
        assert emulator.valves == (False, False, True, False)
        time.sleep(0.05)  # wall time passes, simulated time does not
        assert emulator.valves[2]
        clock.advance(3600.0)  # the simulated lab jumps an hour ahead
        assert wait_for(lambda: not emulator.valves[2])
    opened = [e for e in events if e[:3] == ("valve", 2, True)]
    closed = [e for e in events if e[:3] == ("valve", 2, False)]
    assert len(opened) == len(closed) == 1
    assert closed[0][3] - opened[0][3] == pytest.approx(3.0, abs=1e-9)  # the exact deadline, not "when noticed"


def test_watchdog_measures_wall_time(board):
    emulator, clock, events = board
    with raw_port(emulator) as port:
        assert ask(port, frame_request(1, "RELAY", 0, 1)).ok
        assert ask(port, frame_request(2, "VALVE", 1, 10000)).ok
        # the host keeps talking: simulated hours pass, nothing trips
        for seq in range(3, 8):
            clock.advance(1000.0)
            assert ask(port, frame_request(seq, "HB")).ok
        assert emulator.relays[0] and emulator.watchdog_trips == 0
        # the host falls silent (0.3 s watchdog) while simulated time stands still
        assert wait_for(lambda: not emulator.relays[0], timeout=3.0)
        assert emulator.valves == (False,) * 4 and emulator.watchdog_trips == 1
        status = ask(port, frame_request(9, "STATUS"))
    assert "TRIPS=1" in status.words
    assert ("relay", 0, False) in [e[:3] for e in events]


def test_stop_is_a_power_off(core):
    clock = SimulatedClock()
    emulator = ArduinoEmulator(clock=clock, core=core)
    events = []
    emulator.on_change(lambda *e: events.append(e))
    emulator.start()
    with raw_port(emulator) as port:
        ask(port, frame_request(1, "RELAY", 1, 1))
        ask(port, frame_request(2, "VALVE", 0, 5000))
    clock.advance(1.0)
    emulator.stop()
    assert emulator.valves == (False,) * 6 and emulator.relays == (False, False)
    off = {(e[0], e[1]): e[3] for e in events if not e[2]}
    assert off == {("valve", 0): 1.0, ("relay", 1): 1.0}


def test_hung_board_stops_answering_but_still_closes_valves(board):
    emulator, clock, _ = board
    with raw_port(emulator) as port:
        assert ask(port, frame_request(1, "VALVE", 0, 500)).ok
        emulator.hung = True
        port.timeout = 0.2
        port.write(frame_request(2, "PING"))
        assert port.readline() == b""
        clock.advance(0.5)
        assert wait_for(lambda: not emulator.valves[0])
        emulator.hung = False
        assert ask(port, frame_request(3, "PING")).ok


def test_link_is_repointed_on_restart(tmp_path, core):
    link = tmp_path / "ttyBTLAB"
    emulator = ArduinoEmulator(core=core, link=link)
    assert emulator.start() == str(link)
    first = os.readlink(link)
    emulator.stop()
    assert not link.exists()
    emulator.start()
    try:
        assert link.is_symlink() and os.readlink(link) == emulator.pty_path
        with Arduino(str(link), heartbeat=False) as arduino:
            assert arduino.ping()
    finally:
        emulator.stop()
    assert first.startswith("/dev/")


def test_command_line_prints_the_path_first(tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "bt_lab.sim.arduino", "--watchdog", "0.5"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), path
        with Arduino(path, heartbeat=False) as arduino:
            assert arduino.ping()
            assert arduino.status()["watchdog_s"] == 0.5
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0
    assert "arduino emulator:" in err and ("compiled with g++" in err or "Python port" in err)


def test_command_line_refuses_bad_arguments():
    run = subprocess.run([sys.executable, "-m", "bt_lab.sim.arduino", "--watchdog", "0"],
                         capture_output=True, text=True, timeout=30)
    assert run.returncode == 2
    assert "--watchdog must be between" in run.stderr
    assert "Traceback" not in run.stderr
