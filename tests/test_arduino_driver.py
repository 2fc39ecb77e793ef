"""The real Arduino driver over real pyserial, against the emulator on a pty."""

from __future__ import annotations

import os
import pty
import threading
import time
import tty

import pytest
import serial

from bt_lab.clock import SimulatedClock
from bt_lab.drivers.arduino import (
    Arduino,
    ArduinoBooting,
    ArduinoDisconnected,
    ArduinoProtocolError,
    ArduinoRefused,
    ArduinoTimeout,
    crc8,
    frame_request,
    parse_reply,
    parse_status,
)
from bt_lab.sim.arduino import ArduinoEmulator


@pytest.fixture
def emulator():
    emu = ArduinoEmulator(clock=SimulatedClock(), watchdog_s=2.0)
    emu.start()
    yield emu
    emu.stop()


@pytest.fixture
def arduino(emulator):
    with Arduino(emulator.path, timeout_s=0.3, heartbeat=False) as a:
        yield a


def test_framing_and_reply_parsing():
    assert frame_request(12, "VALVE", 3, 250) == b"12 VALVE 3 250*%02X\n" % crc8(b"12 VALVE 3 250")
    good = b"12 OK VALVE 3 250*%02X\n" % crc8(b"12 OK VALVE 3 250")
    assert parse_reply(good).words == ("VALVE", "3", "250")
    refused = b"- ERR bad_checksum*%02X\n" % crc8(b"- ERR bad_checksum")
    r = parse_reply(refused)
    assert r.seq is None and not r.ok and r.reason == "bad_checksum"
    for bad in (good[:-4] + b"00\n", b"12 OK PONG\n", b"12 MAYBE*%02X" % crc8(b"12 MAYBE"), b"\xff\xfe*00"):
        with pytest.raises(ArduinoProtocolError):
            parse_reply(bad)
    with pytest.raises(ArduinoProtocolError, match="malformed status"):
        parse_status(("STATUS", "V=01", "R=2"))


def test_commands_round_trip(arduino, emulator):
    assert arduino.ping()
    assert (arduino.n_valves, arduino.n_relays, arduino.valve_cap_ms) == (6, 2, 10000)
    arduino.set_relay(1, True)
    arduino.open_valve(4, 1500)
    status = arduino.status()
    assert status["relays"] == [False, True]
    assert status["valves"] == [False, False, False, False, True, False]
    assert status["valve_ms_left"][4] == 1500  # the simulated clock stands still
    assert emulator.relays == (False, True) and emulator.valves[4]
    arduino.close_valve(4)
    arduino.set_relay(1, False)
    assert not any(arduino.status()["valves"] + arduino.status()["relays"])


def test_refusals_carry_the_reason(arduino):
    with pytest.raises(ArduinoRefused) as info:
        arduino.open_valve(6, 100)
    assert info.value.reason == "bad_channel"
    with pytest.raises(ArduinoRefused) as info:
        arduino.open_valve(0, 10001)
    assert info.value.reason == "out_of_range"
    with pytest.raises(ArduinoRefused, match="out_of_range"):
        arduino.set_watchdog(0.05)
    with pytest.raises(ValueError):
        arduino.open_valve(0, 12.5)
    with pytest.raises(ValueError):
        arduino.set_relay(-1, True)
    assert arduino.ping()  # still talking


def test_garbage_on_the_line_is_refused_and_device_keeps_answering(emulator):
    with serial.Serial(emulator.pty_path, 115200, timeout=1.0) as port:
        def send(data: bytes):
            port.write(data)
            return parse_reply(port.readline())

        assert send(b"\x13\x37 hello world \x00\xff\n").reason == "bad_byte"
        assert send(b"VALVE 0 100\n").reason == "no_checksum"
        assert send(b"A" * 5000 + b"\n").reason == "too_long"
        damaged = bytearray(frame_request(5, "VALVE", 0, 9000))
        damaged[8] ^= 0x04  # one bit flipped: "VALVE 4 9000" under the old checksum
        assert send(bytes(damaged)).reason == "bad_checksum"
        assert emulator.valves == (False,) * 6  # nothing damaged was executed
        reply = send(frame_request(6, "PING"))
        assert reply.ok and reply.seq == 6
    with Arduino(emulator.path, heartbeat=False) as arduino:
        arduino.open_valve(0, 100)
        assert arduino.status()["valves"][0]


def test_half_line_left_by_someone_else_does_not_break_connect(emulator):
    with serial.Serial(emulator.pty_path, 115200) as port:
        port.write(b"17 VALVE 0 50")  # no newline: the board waits for the rest
        time.sleep(0.05)
    with Arduino(emulator.path, heartbeat=False) as arduino:
        assert arduino.ping()
    assert emulator.valves == (False,) * 6


def test_silent_device_times_out():
    master, slave = pty.openpty()
    tty.setraw(slave)
    try:
        path = os.ttyname(slave)
        with pytest.raises(ArduinoTimeout, match="no answer"):
            Arduino(path, timeout_s=0.1, retries=1, heartbeat=False)
    finally:
        os.close(master)
        os.close(slave)


def test_hung_device_timeout_and_ping_false(emulator):
    arduino = Arduino(emulator.path, timeout_s=0.1, retries=1, heartbeat=False)
    try:
        emulator.hung = True
        assert arduino.ping() is False
        with pytest.raises(ArduinoTimeout):
            arduino.set_relay(0, True)
        emulator.hung = False
        assert arduino.ping()  # late replies to the timed-out requests are skipped
        assert arduino.status()["relays"] == [False, False]
    finally:
        arduino.close()


def test_lost_reply_is_retried_without_acting_twice():
    clock = type("Wall", (), {"now": staticmethod(time.monotonic)})()
    emu = ArduinoEmulator(clock=clock)
    events = []
    emu.on_change(lambda *e: events.append(e))
    emu.start()
    try:
        with Arduino(emu.path, timeout_s=0.2, retries=2, heartbeat=False) as arduino:
            emu.drop_replies = 1
            arduino.open_valve(0, 300)  # first answer lost: the driver re-sends the same seq
            assert emu.drop_replies == 0
            time.sleep(0.6)
            assert not arduino.status()["valves"][0]
    finally:
        emu.stop()
    valve0 = [e for e in events if e[:2] == ("valve", 0)]
    assert [e[2] for e in valve0] == [True, False]
    # re-executing the retry would have re-armed the valve: open >= 0.3 s + 0.2 s timeout
    assert valve0[1][3] - valve0[0][3] == pytest.approx(0.3, abs=1e-6)


def test_reconnects_after_the_board_restarts(tmp_path):
    link = tmp_path / "ttyBTLAB"
    emu = ArduinoEmulator(watchdog_s=2.0, link=link)
    emu.start()
    arduino = Arduino(str(link), timeout_s=0.2, retries=1, watchdog_s=1.5, heartbeat=False)
    try:
        assert arduino.status()["watchdog_s"] == 1.5
        arduino.set_relay(0, True)
        emu.stop()  # unplugged
        assert arduino.ping() is False
        with pytest.raises(ArduinoDisconnected):
            arduino.status()
        emu.start()  # plugged back in: a fresh board, everything off, default watchdog
        assert arduino.ping()
        assert arduino.reconnects == 1
        status = arduino.status()
        assert status["watchdog_s"] == 1.5  # re-configured at reconnect
        assert status["relays"] == [False, False]
    finally:
        arduino.close()
        emu.stop()


def test_watchdog_fires_when_host_is_silent():
    emu = ArduinoEmulator(clock=SimulatedClock(), watchdog_s=0.3)
    emu.start()
    try:
        arduino = Arduino(emu.path, heartbeat=False)
        arduino.set_relay(0, True)
        arduino.open_valve(1, 10000)
        time.sleep(0.6)  # twice the watchdog, no traffic
        status = arduino.status()
        assert status["relays"] == [False, False] and not any(status["valves"])
        assert status["watchdog_trips"] == 1
        arduino.close()
    finally:
        emu.stop()


def test_heartbeat_keeps_the_board_alive():
    emu = ArduinoEmulator(clock=SimulatedClock(), watchdog_s=0.3)
    emu.start()
    try:
        with Arduino(emu.path) as arduino:  # heartbeat every watchdog/4
            arduino.set_relay(0, True)
            time.sleep(0.9)
            status = arduino.status()
            assert status["relays"][0] and status["watchdog_trips"] == 0
    finally:
        emu.stop()


def test_close_leaves_the_board_safe(emulator):
    arduino = Arduino(emulator.path, heartbeat=False)
    arduino.set_relay(0, True)
    arduino.open_valve(2, 5000)
    arduino.close()
    assert emulator.relays == (False, False) and emulator.valves == (False,) * 6
    with pytest.raises(ArduinoDisconnected, match="closed"):
        arduino.status()


def test_unopenable_port_is_a_clear_error(tmp_path):
    with pytest.raises(ArduinoDisconnected, match="cannot open"):
        Arduino(str(tmp_path / "no-such-tty"), heartbeat=False)


def test_driver_is_thread_safe(arduino):
    errors = []

    def hammer(channel):
        try:
            for _ in range(50):
                arduino.set_relay(channel, True)
                arduino.status()
                arduino.set_relay(channel, False)
        except Exception as exc:  # pragma: no cover - the assertion below reports it
            errors.append(exc)

    threads = [threading.Thread(target=hammer, args=(c,)) for c in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert arduino.status()["relays"] == [False, False]


# --------------------------------------------------------------------------- a classic Uno resets on open


@pytest.fixture
def classic_uno():
    """A board that opening the port resets (DTR), whose bootloader then swallows bytes for 1.2 s."""
    emu = ArduinoEmulator(clock=SimulatedClock(), watchdog_s=2.0, reset_on_open_s=1.2)
    emu.start()
    yield emu
    emu.stop()


def test_the_emulated_classic_uno_resets_each_time_the_port_opens(classic_uno):
    for expected in (1, 2):
        with serial.Serial(classic_uno.path, timeout=0.05) as port:
            deadline = time.monotonic() + 1.0
            while classic_uno.resets < expected and time.monotonic() < deadline:
                time.sleep(0.005)
            assert classic_uno.resets == expected
            port.write(frame_request(1, "PING"))
            assert port.read(64) == b""  # the bootloader is running
        time.sleep(0.05)


def test_the_driver_waits_out_the_bootloader_and_opens_the_port_once(classic_uno):
    started = time.monotonic()
    with Arduino(classic_uno.path, timeout_s=0.5, heartbeat=False, boot_wait_s=1.5) as board:
        assert time.monotonic() - started >= 1.5
        assert board.ping() and board.protocol_version == "1"
        board.set_relay(0, True)
        assert classic_uno.relays[0]
        assert board.opens == 1 and classic_uno.resets == 1 and board.reconnects == 0


def test_a_silent_board_is_retried_on_the_open_port_not_reopened(classic_uno):
    # No boot wait, and the 0.5 s handshake is shorter than the 1.2 s bootloader: the first attempt
    # times out. The next attempts must handshake again on the same port; re-opening it would reset
    # the board again and never reach the sketch.
    with Arduino(classic_uno.path, timeout_s=0.5, retries=3, heartbeat=False) as board:
        assert board.ping()
        assert board.opens == 1 and classic_uno.resets == 1
    silent = ArduinoEmulator(clock=SimulatedClock(), reset_on_open_s=30.0)
    silent.start()
    try:
        with pytest.raises(ArduinoTimeout):
            Arduino(silent.path, timeout_s=0.2, retries=2, heartbeat=False)
        assert silent.resets == 1  # three handshakes, one opening
    finally:
        silent.stop()


def test_a_reconnect_to_a_classic_uno_never_blocks_the_caller_for_the_boot_wait(tmp_path):
    """A request made during a run (the tick's thread) that finds the port gone reopens it, which resets a
    classic Uno: it raises ``ArduinoBooting`` at once instead of sleeping ``boot_wait_s`` there, and keeps
    the port open (reopening would reset the board again). Once the bootloader is over the next request
    handshakes and succeeds. Only the first connect (at bench open) waits the boot out."""
    link = tmp_path / "ttyBTLAB"
    emu = ArduinoEmulator(clock=SimulatedClock(), watchdog_s=2.0, link=link, reset_on_open_s=0.6)
    emu.start()
    started = time.monotonic()
    arduino = Arduino(str(link), timeout_s=0.3, retries=1, heartbeat=False, boot_wait_s=0.8)
    try:
        assert time.monotonic() - started >= 0.8  # the first connect waits the bootloader out
        arduino.set_relay(0, True)
        emu.stop()  # unplugged
        emu.start()  # plugged back in
        t0 = time.monotonic()
        with pytest.raises(ArduinoBooting, match=r"booting after a reconnect"):
            arduino.set_relay(1, True)
        assert time.monotonic() - t0 < 0.5  # not the 0.8 s boot wait
        t0 = time.monotonic()
        with pytest.raises(ArduinoBooting):
            arduino.status()
        assert time.monotonic() - t0 < 0.1 and arduino.opens == 2  # the port stays open
        time.sleep(0.85)
        assert arduino.status()["relays"] == [False, False]  # the reset board: everything off
        assert arduino.reconnects == 1 and arduino.opens == 2 and emu.resets == 2
    finally:
        arduino.close()
        emu.stop()
