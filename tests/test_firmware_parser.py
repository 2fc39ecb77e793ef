"""The firmware's protocol code on the host: the C++ harness, the compiled core via ctypes,
and the Python port held to byte-identical behaviour."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bt_lab.drivers.arduino import crc8, frame_request
from bt_lab.sim import arduino as sim_arduino
from bt_lab.sim.arduino import FIRMWARE_SOURCE_DIR, CompiledCore, PythonCore, build_firmware_core, make_core

HARNESS = FIRMWARE_SOURCE_DIR.parent / "tests" / "test_btio.cpp"
needs_gxx = pytest.mark.skipif(shutil.which("g++") is None, reason="g++ is not installed: the firmware code cannot be compiled here")


@pytest.fixture(scope="module")
def library() -> Path:
    if shutil.which("g++") is None:
        pytest.skip("g++ is not installed: the firmware code cannot be compiled here")
    return build_firmware_core()


def new_core(kind: str, library: Path | None = None, **kw):
    args = dict(n_valves=6, n_relays=2, valve_cap_ms=10000, watchdog_ms=2000) | kw
    if kind == "compiled":
        return CompiledCore(library, **args)
    return PythonCore(**args)


@pytest.fixture(params=["compiled", "python"])
def core_kind(request, library):
    return request.param


def feed(core, data: bytes, valve_ms: int = 1000, host_ms: int = 1000) -> bytes:
    return b"".join(core.feed(b, valve_ms, host_ms) for b in data)


def framed(body: str) -> bytes:
    raw = body.encode()
    return raw + b"*%02X" % crc8(raw)


def reply(body: str) -> bytes:
    return framed(body) + b"\n"


@needs_gxx
def test_cpp_harness_passes(tmp_path):
    exe = tmp_path / "test_btio"
    build = subprocess.run(
        ["g++", "-std=c++11", "-Wall", "-Wextra", "-Werror", f"-I{FIRMWARE_SOURCE_DIR}", str(HARNESS),
         str(FIRMWARE_SOURCE_DIR / "btio_protocol.cpp"), str(FIRMWARE_SOURCE_DIR / "btio_device.cpp"), "-o", str(exe)],
        capture_output=True, text=True,
    )
    assert build.returncode == 0, build.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=30)
    assert run.returncode == 0, run.stdout
    assert ", 0 failed" in run.stdout


@needs_gxx
def test_sketch_drives_the_shift_register(tmp_path):
    """bt_lab_io.ino itself, on a host stub of the Arduino API: start-up order, bit map, timing."""
    tests = FIRMWARE_SOURCE_DIR.parent / "tests"
    exe = tmp_path / "test_sketch"
    build = subprocess.run(
        ["g++", "-std=c++17", "-Wall", "-Wextra", f"-I{tests / 'arduino_stub'}", f"-I{FIRMWARE_SOURCE_DIR}",
         str(tests / "test_sketch.cpp"), str(FIRMWARE_SOURCE_DIR / "btio_protocol.cpp"),
         str(FIRMWARE_SOURCE_DIR / "btio_device.cpp"), "-o", str(exe)],
        capture_output=True, text=True,
    )
    assert build.returncode == 0, build.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=30)
    assert run.returncode == 0, run.stdout
    assert "0 failed" in run.stdout


def test_crc8_check_value(library):
    assert crc8(b"123456789") == 0xF4
    compiled = new_core("compiled", library)
    for data in (b"", b"123456789", b"17 VALVE 3 250", bytes(range(256))):
        assert compiled.crc8(data) == crc8(data)


VECTORS = [
    (framed("1 PING") + b"\n", reply("1 OK PONG 1")),
    (framed("2 HB") + b"\r\n", reply("2 OK HB")),
    (framed("3 VALVE 5 10000") + b"\n", reply("3 OK VALVE 5 10000")),
    (framed("4 VALVE 6 10") + b"\n", reply("4 ERR bad_channel")),
    (framed("5 VALVE 0 10001") + b"\n", reply("5 ERR out_of_range")),
    (framed("6 RELAY 1 1") + b"\n", reply("6 OK RELAY 1 1")),
    (framed("7 RELAY 1 2") + b"\n", reply("7 ERR out_of_range")),
    (framed("8 WDOG 60001") + b"\n", reply("8 ERR out_of_range")),
    (framed("9 WDOG 100") + b"\n", reply("9 OK WDOG 100")),
    (framed("10 OFF") + b"\n", reply("10 OK OFF")),
    (framed("11 STATUS") + b"\n", reply("11 OK STATUS V=000000 R=00 LEFT=0,0,0,0,0,0 WD=2000 CAP=10000 TRIPS=0")),
    (framed("12 ping") + b"\n", reply("12 ERR bad_command")),
    (framed("13  PING") + b"\n", reply("13 ERR bad_command")),
    (framed("14 PING 1") + b"\n", reply("14 ERR bad_args")),
    (framed("15 VALVE 1 007") + b"\n", reply("15 ERR bad_args")),
    (framed("16 VALVE 1 2 3") + b"\n", reply("16 ERR bad_args")),
    (framed("16 VALVE 1 2 3 4") + b"\n", reply("16 ERR bad_args")),
    (framed("017 PING") + b"\n", reply("- ERR bad_seq")),
    (framed("70000 PING") + b"\n", reply("- ERR bad_seq")),
    (framed("18") + b"\n", reply("18 ERR bad_command")),
    (b"*00\n", reply("- ERR bad_seq")),
    (b"18 PING\n", reply("- ERR no_checksum")),
    (b"18 PING*4\n", reply("- ERR no_checksum")),
    (b"18 PING*zz\n", reply("- ERR bad_checksum")),
    (framed("19 PING").lower() + b"\n", reply("- ERR bad_checksum")),
    (framed("19 VALVE 0 10")[:-2] + b"00\n", reply("- ERR bad_checksum")),
    (b"\x0019 PING*00\n", reply("- ERR bad_byte")),
    (b"19 PI\rNG*00\n", reply("- ERR bad_byte")),
    (b"\xff\xfe\n", reply("- ERR bad_byte")),
    (b"9" * 49 + b"\n", reply("- ERR too_long")),
    (b"\x00" * 500 + b"\n", reply("- ERR too_long")),
    (b"\n\n\r\n", b""),
]


@pytest.mark.parametrize("line,expected", VECTORS, ids=[repr(v[0][:24]) for v in VECTORS])
def test_reply_vectors(core_kind, library, line, expected):
    core = new_core(core_kind, library)
    assert feed(core, line) == expected
    # the device still answers afterwards
    assert feed(core, framed("42 PING") + b"\n") == reply("42 OK PONG 1")


def test_line_at_the_length_limit_is_accepted(core_kind, library):
    core = new_core(core_kind, library)
    assert len(framed("65535 VALVE 5 10000")) < 48  # the longest useful request fits
    line48 = framed("1 PING " + "1" * (48 - 3 - len("1 PING ")))
    assert len(line48) == 48
    assert feed(core, line48 + b"\n") == reply("1 ERR bad_args")  # parsed, not "too_long"
    line49 = framed("1 PING " + "1" * (49 - 3 - len("1 PING ")))
    assert feed(core, line49 + b"\n") == reply("- ERR too_long")


def test_driver_framing_is_what_the_firmware_reads(core_kind, library):
    core = new_core(core_kind, library)
    assert feed(core, frame_request(65535, "VALVE", 5, 10000)) == reply("65535 OK VALVE 5 10000")
    assert core.valves == 1 << 5


def test_a_repeated_seq_is_replayed_not_executed(core_kind, library):
    core = new_core(core_kind, library)
    line = frame_request(7, "VALVE", 0, 500)
    assert feed(core, line, valve_ms=1000) == reply("7 OK VALVE 0 500")
    assert feed(core, line, valve_ms=1400) == reply("7 OK VALVE 0 500")
    assert core.deadline(0) == 1500  # not re-armed by the retry
    feed(core, frame_request(8, "VALVE", 0, 500), valve_ms=1400)
    assert core.deadline(0) == 1900


def test_valve_times_out_on_the_valve_clock(core_kind, library):
    core = new_core(core_kind, library)
    feed(core, frame_request(1, "VALVE", 2, 250), valve_ms=0, host_ms=0)
    core.tick(249, 0)
    assert core.valves == 0b100
    core.tick(250, 0)
    assert core.valves == 0


def test_watchdog_runs_on_the_host_clock(core_kind, library):
    core = new_core(core_kind, library, watchdog_ms=300)
    feed(core, frame_request(1, "RELAY", 0, 1), valve_ms=0, host_ms=0)
    core.tick(10_000_000, 300)  # the valve clock jumped hours ahead: not host silence
    assert core.relays == 1 and core.trips == 0
    core.tick(10_000_000, 301)
    assert core.relays == 0 and core.trips == 1


def test_valve_deadline_survives_counter_wrap(core_kind, library):
    core = new_core(core_kind, library)
    start = 2**32 - 50
    feed(core, frame_request(1, "VALVE", 0, 100), valve_ms=start, host_ms=start)
    core.tick((start + 99) % 2**32, (start + 99) % 2**32)
    assert core.valves == 1
    core.tick((start + 100) % 2**32, (start + 100) % 2**32)
    assert core.valves == 0


commands = st.sampled_from(["PING", "HB", "STATUS", "VALVE", "RELAY", "OFF", "WDOG", "NOPE"])
numbers = st.integers(0, 70000)


@st.composite
def request_or_noise(draw):
    """Mostly well-formed requests, some damaged, some pure noise."""
    kind = draw(st.integers(0, 9))
    if kind <= 5:
        args = draw(st.lists(numbers, max_size=3))
        line = frame_request(draw(numbers), draw(commands), *args)
        if kind == 5 and len(line) > 4:  # flip one bit somewhere
            i = draw(st.integers(0, len(line) - 2))
            line = line[:i] + bytes([line[i] ^ (1 << draw(st.integers(0, 7)))]) + line[i + 1:]
        return line
    return draw(st.binary(max_size=80)) + draw(st.sampled_from([b"\n", b"", b"\r\n"]))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(stream=st.lists(request_or_noise(), max_size=12), steps=st.lists(st.integers(0, 3000), min_size=12, max_size=12))
def test_python_port_matches_compiled_firmware(library, stream, steps):
    compiled = new_core("compiled", library, watchdog_ms=500)
    port = new_core("python", watchdog_ms=500)
    t = 0
    for chunk, dt in zip(stream, steps):
        t += dt
        assert feed(compiled, chunk, t, t) == feed(port, chunk, t, t)
        compiled.tick(t, t)
        port.tick(t, t)
        assert (compiled.valves, compiled.relays, compiled.trips) == (port.valves, port.relays, port.trips)
    # whatever came before, a newline (ending any half line) and a request get an answer
    assert feed(compiled, b"\n" + frame_request(2, "PING"), t, t).endswith(reply("2 OK PONG 1"))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(noise=st.binary(max_size=300))
def test_noise_without_a_checksum_never_acts(library, noise):
    """Bytes without a valid checksum never switch anything and never wedge the device."""
    core = new_core("compiled", library)
    noise = noise.replace(b"*", b"")  # no checksum field at all: nothing may execute
    for reply_line in feed(core, noise + b"\n").splitlines():
        assert b" ERR " in reply_line
    assert core.valves == 0 and core.relays == 0
    assert feed(core, frame_request(3, "PING")) == reply("3 OK PONG 1")


def test_build_is_cached_and_keyed_by_source(tmp_path, library):
    src = tmp_path / "src"
    shutil.copytree(FIRMWARE_SOURCE_DIR, src)
    first = build_firmware_core(src, cache_dir=tmp_path / "cache")
    again = build_firmware_core(src, cache_dir=tmp_path / "cache")
    assert first == again
    mtime = first.stat().st_mtime_ns
    (src / "btio_device.cpp").write_text((src / "btio_device.cpp").read_text() + "\n// changed\n")
    changed = build_firmware_core(src, cache_dir=tmp_path / "cache")
    assert changed != first and changed.is_file()
    assert first.stat().st_mtime_ns == mtime  # the old build was not rebuilt


def test_broken_source_is_a_clear_error(tmp_path, library):
    src = tmp_path / "src"
    shutil.copytree(FIRMWARE_SOURCE_DIR, src)
    (src / "btio_device.cpp").write_text("this is not C++\n")
    with pytest.raises(sim_arduino.FirmwareBuildError, match="compiling"):
        build_firmware_core(src, cache_dir=tmp_path / "cache")


def test_falls_back_to_python_port_without_compiler(monkeypatch, caplog):
    monkeypatch.setenv("CXX_BT_LAB", "/nonexistent/g++")
    monkeypatch.delenv("BT_LAB_ARDUINO_CORE", raising=False)
    with caplog.at_level("WARNING"):
        core = make_core("auto")
    assert core.kind == "python"
    assert "Python port" in caplog.text
    with pytest.raises(FileNotFoundError):
        make_core("compiled")
