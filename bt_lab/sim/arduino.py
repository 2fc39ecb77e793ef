"""Emulated bt_lab_io Arduino on a pseudo-terminal.

The emulator runs the firmware's own protocol code (``devices/arduino/bt_lab_io/
btio_protocol.cpp`` and ``btio_device.cpp``): at first use they are compiled with g++
into a shared library, cached under ``$XDG_CACHE_HOME/bt-lab/firmware/<hash>/`` (keyed by
a hash of the sources, the flags and the compiler), and loaded with ctypes.  Only when no
compiler (or no firmware source) is found does it fall back to ``PythonCore``, a line-by-
line port of the same code; ``core_description`` says which one runs.

Two clocks, on purpose:
- valve openings ("VALVE c ms") are timed on the injected ``clock`` (simulated seconds),
  so that when the simulated lab jumps its clock ahead, a dispense ends at the right
  simulated instant and a reservoir model sees the exact opening time;
- the host-silence watchdog runs on wall time (``time.monotonic``), because it guards
  against the host *process* dying or hanging, which only wall time can tell.

Run ``python -m bt_lab.sim.arduino [--watchdog SECONDS]``: the first line on stdout is
the pty path to open, then it serves until interrupted.
"""

from __future__ import annotations

import argparse
import ctypes
import hashlib
import logging
import os
import pty
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path

from bt_lab.clock import Clock, WallClock
from bt_lab.drivers.arduino import crc8
from bt_lab.shipped import shipped_path

__all__ = [
    "ArduinoEmulator",
    "PythonCore",
    "CompiledCore",
    "FirmwareBuildError",
    "FIRMWARE_SOURCE_DIR",
    "build_firmware_core",
    "make_core",
    "main",
]

log = logging.getLogger(__name__)

#: The sketch folder holding the firmware's shared protocol code.
FIRMWARE_SOURCE_DIR = Path(
    os.environ.get(
        "BT_LAB_FIRMWARE_DIR",
        shipped_path("devices") / "arduino" / "bt_lab_io",
    )
)
FIRMWARE_SOURCES = ("btio_protocol.h", "btio_protocol.cpp", "btio_device.h", "btio_device.cpp")
CXX_FLAGS = ("-std=c++11", "-O2", "-shared", "-fPIC", "-Wall", "-Wextra")

#: callback(kind, channel, on, at): kind is "valve" or "relay", at in clock seconds.
ChangeListener = Callable[[str, int, bool, float], None]


class FirmwareBuildError(RuntimeError):
    """The firmware's protocol code did not compile."""


# ----------------------------------------------------------------------------- compiled core


def _compiler() -> str | None:
    cxx = os.environ.get("CXX_BT_LAB") or os.environ.get("CXX") or "g++"
    return shutil.which(cxx)


def _cache_root() -> Path:
    if os.environ.get("BT_LAB_CACHE_DIR"):
        return Path(os.environ["BT_LAB_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "bt-lab"


def build_firmware_core(source_dir: Path = FIRMWARE_SOURCE_DIR, cache_dir: Path | None = None) -> Path:
    """Compiles the firmware's protocol code into a shared library; returns its path.

    The result is cached, keyed by a hash of the sources, the flags and the compiler's
    version, so the compiler runs once per change.  Raises FileNotFoundError when there
    is no compiler or no source, FirmwareBuildError when compilation fails.
    """
    cxx = _compiler()
    if cxx is None:
        raise FileNotFoundError("no C++ compiler (g++) found on PATH")
    sources = [Path(source_dir) / name for name in FIRMWARE_SOURCES]
    missing = [str(p) for p in sources if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"firmware source missing: {', '.join(missing)}")
    version = subprocess.run([cxx, "--version"], capture_output=True, text=True).stdout
    digest = hashlib.sha256()
    for part in (cxx, version, *CXX_FLAGS):
        digest.update(part.encode() + b"\0")
    for path in sources:
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    roots = [Path(cache_dir)] if cache_dir else [_cache_root(), Path(tempfile.gettempdir()) / f"bt-lab-{os.getuid()}"]
    for root in roots:
        target_dir = root / "firmware" / digest.hexdigest()[:16]
        target = target_dir / "libbtio.so"
        if target.is_file():
            return target
        try:
            target_dir.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue  # an unwritable cache: try the next place
        fd, partial = tempfile.mkstemp(dir=target_dir, suffix=".so.partial")
        os.close(fd)
        cpp = [str(p) for p in sources if p.suffix == ".cpp"]
        result = subprocess.run([cxx, *CXX_FLAGS, "-o", partial, *cpp], capture_output=True, text=True)
        if result.returncode != 0:
            os.unlink(partial)
            raise FirmwareBuildError(f"compiling {source_dir} failed:\n{result.stderr}")
        os.replace(partial, target)  # atomic: concurrent builders never see half a file
        return target
    raise FirmwareBuildError("no writable cache directory for the compiled firmware core")


class CompiledCore:
    """The firmware's btio_device, compiled for the host and driven through ctypes.

    Times are integer milliseconds modulo 2**32, as ``millis()`` is on the board.
    """

    kind = "compiled"

    def __init__(self, library: Path, n_valves: int, n_relays: int, valve_cap_ms: int, watchdog_ms: int):
        lib = ctypes.CDLL(str(library))
        lib.btio_device_size.restype = ctypes.c_size_t
        lib.btio_device_init.argtypes = [ctypes.c_void_p, ctypes.c_uint8, ctypes.c_uint8, ctypes.c_uint16,
                                         ctypes.c_uint16]
        lib.btio_device_feed.argtypes = [
            ctypes.c_void_p, ctypes.c_uint8, ctypes.c_uint32, ctypes.c_uint32, ctypes.c_char_p, ctypes.c_size_t,
        ]
        lib.btio_device_feed.restype = ctypes.c_size_t
        lib.btio_device_tick.argtypes = [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_uint32]
        for name, restype in (("valves", ctypes.c_uint8), ("relays", ctypes.c_uint8), ("trips", ctypes.c_uint16)):
            fn = getattr(lib, f"btio_device_{name}")
            fn.argtypes = [ctypes.c_void_p]
            fn.restype = restype
        lib.btio_device_valve_deadline.argtypes = [ctypes.c_void_p, ctypes.c_uint8]
        lib.btio_device_valve_deadline.restype = ctypes.c_uint32
        lib.btio_crc8.argtypes = [ctypes.c_char_p, ctypes.c_size_t]
        lib.btio_crc8.restype = ctypes.c_uint8
        self.library = Path(library)
        self._lib = lib
        self._state = ctypes.create_string_buffer(lib.btio_device_size())
        self._reply = ctypes.create_string_buffer(256)
        lib.btio_device_init(self._state, n_valves, n_relays, valve_cap_ms, watchdog_ms)
        self.n_valves = min(max(n_valves, 1), 8)
        self.n_relays = min(max(n_relays, 1), 8)

    def feed(self, byte: int, valve_ms: int, host_ms: int) -> bytes:
        n = self._lib.btio_device_feed(
            self._state, byte, valve_ms & 0xFFFFFFFF, host_ms & 0xFFFFFFFF, self._reply, len(self._reply)
        )
        return self._reply.raw[:n]

    def tick(self, valve_ms: int, host_ms: int) -> None:
        self._lib.btio_device_tick(self._state, valve_ms & 0xFFFFFFFF, host_ms & 0xFFFFFFFF)

    @property
    def valves(self) -> int:
        return self._lib.btio_device_valves(self._state)

    @property
    def relays(self) -> int:
        return self._lib.btio_device_relays(self._state)

    @property
    def trips(self) -> int:
        return self._lib.btio_device_trips(self._state)

    def deadline(self, channel: int) -> int:
        return self._lib.btio_device_valve_deadline(self._state, channel)

    def crc8(self, data: bytes) -> int:
        return self._lib.btio_crc8(data, len(data))


# ----------------------------------------------------------------------------- python port

LINE_MAX = 48
WATCHDOG_MIN_MS, WATCHDOG_MAX_MS = 100, 60000
_COMMANDS = ("PING", "HB", "STATUS", "VALVE", "RELAY", "OFF", "WDOG")
_N_ARGS = {"PING": 0, "HB": 0, "STATUS": 0, "VALVE": 2, "RELAY": 2, "OFF": 0, "WDOG": 1}
_TRANSPORT = ("too_long", "bad_byte", "no_checksum", "bad_checksum")
_OVERFLOW, _BAD_BYTE, _CR = 1, 2, 4


def _u16(token: bytes) -> int | None:
    """Strict unsigned decimal as the firmware reads it: 1..5 digits, no leading zero."""
    if not 1 <= len(token) <= 5 or (len(token) > 1 and token[:1] == b"0"):
        return None
    if not all(0x30 <= b <= 0x39 for b in token):
        return None
    value = int(token)
    return value if value <= 65535 else None


def parse_line(line: bytes) -> tuple[str | None, int | None, int, str | None, tuple[int, ...]]:
    """Port of btio_parse_line: (error, seq, crc, command, args); error None when valid."""
    if len(line) > LINE_MAX:
        return "too_long", None, 0, None, ()
    if any(b < 0x20 or b > 0x7E for b in line):
        return "bad_byte", None, 0, None, ()
    if len(line) < 3 or line[-3:-2] != b"*":
        return "no_checksum", None, 0, None, ()
    tail = line[-2:]
    if not all(chr(b) in "0123456789ABCDEF" for b in tail):
        return "bad_checksum", None, 0, None, ()
    crc = int(tail, 16)
    body = line[:-3]
    if crc8(body) != crc:
        return "bad_checksum", None, 0, None, ()
    first, space, rest = body.partition(b" ")
    seq = _u16(first)
    if seq is None:
        return "bad_seq", None, crc, None, ()
    if not space:
        return "bad_command", seq, crc, None, ()
    tokens = rest.split(b" ")
    for i, token in enumerate(tokens):
        if i >= 3:
            return "bad_args", seq, crc, None, ()
        if not token:
            return ("bad_command" if i == 0 else "bad_args"), seq, crc, None, ()
    command = tokens[0].decode("ascii")
    if command not in _COMMANDS:
        return "bad_command", seq, crc, None, ()
    raw_args = tokens[1:]
    if len(raw_args) != _N_ARGS[command]:
        return "bad_args", seq, crc, command, ()
    args = tuple(_u16(a) for a in raw_args)
    if any(a is None for a in args):
        return "bad_args", seq, crc, command, ()
    return None, seq, crc, command, args  # type: ignore[return-value]


class PythonCore:
    """A pure-Python port of btio_device (framer, parser, executor, watchdog).

    Used only where g++ is missing; tests hold it to byte-identical replies with the
    compiled firmware code.  Same interface as CompiledCore.
    """

    kind = "python"
    fallback_reason: str | None = None  # why the compiled core could not be used, if so

    def __init__(self, n_valves: int, n_relays: int, valve_cap_ms: int, watchdog_ms: int):
        self.n_valves = min(max(n_valves, 1), 8)
        self.n_relays = min(max(n_relays, 1), 8)
        self.valve_cap_ms = valve_cap_ms or 1
        self.watchdog_ms = min(max(watchdog_ms, WATCHDOG_MIN_MS), WATCHDOG_MAX_MS)
        self.valves = 0
        self.relays = 0
        self.trips = 0
        self._deadlines = [0] * 8
        self._line = bytearray()
        self._flags = 0
        self._host_seen = 0
        self._armed = False
        self._last: tuple[int, int, bytes] | None = None  # seq, crc, reply

    def deadline(self, channel: int) -> int:
        return self._deadlines[channel] if 0 <= channel < 8 else 0

    def tick(self, valve_ms: int, host_ms: int) -> None:
        valve_ms &= 0xFFFFFFFF
        host_ms &= 0xFFFFFFFF
        for c in range(self.n_valves):
            if self.valves >> c & 1 and ((valve_ms - self._deadlines[c]) & 0xFFFFFFFF) < 0x80000000:
                self.valves &= ~(1 << c)
        if self._armed and ((host_ms - self._host_seen) & 0xFFFFFFFF) > self.watchdog_ms:
            self.valves = self.relays = 0
            self._armed = False
            self.trips = (self.trips + 1) & 0xFFFF
            self._last = None

    def feed(self, byte: int, valve_ms: int, host_ms: int) -> bytes:
        valve_ms &= 0xFFFFFFFF
        host_ms &= 0xFFFFFFFF
        frame = self._frame(byte)
        if frame is None:
            return b""
        self.tick(valve_ms, host_ms)
        if frame in ("too_long", "bad_byte"):
            return _reply(None, "ERR " + frame)
        error, seq, crc, command, args = parse_line(frame)
        if error in _TRANSPORT:
            return _reply(None, "ERR " + error)
        self._host_seen = host_ms
        self._armed = True
        if seq is None:
            return _reply(None, f"ERR {error}")  # parse_line names the error of every line without a seq
        if self._last is not None and self._last[:2] == (seq, crc):
            return self._last[2]
        if error:
            reply = _reply(seq, "ERR " + error)
        else:
            assert command is not None, "parse_line gives a command to every valid line"
            reply = self._execute(seq, command, args, valve_ms)
        self._last = (seq, crc, reply)
        return reply

    def _frame(self, byte: int):
        """Port of btio_framer_feed: None, a complete line (bytes), or an error word."""
        if byte == 0x0A:
            flags, line = self._flags, bytes(self._line)
            self._flags = 0
            self._line.clear()
            if flags & _OVERFLOW:
                return "too_long"
            if flags & _BAD_BYTE:
                return "bad_byte"
            return line or None
        if self._flags & _CR:
            self._flags = (self._flags & ~_CR) | _BAD_BYTE
        if byte == 0x0D:
            self._flags |= _CR
            return None
        if byte < 0x20 or byte > 0x7E:
            self._flags |= _BAD_BYTE
        if len(self._line) >= LINE_MAX:
            self._flags |= _OVERFLOW
            return None
        self._line.append(byte)
        return None

    def _execute(self, seq: int, command: str, args: tuple[int, ...], valve_ms: int) -> bytes:
        if command == "VALVE":
            channel, ms = args
            if channel >= self.n_valves:
                return _reply(seq, "ERR bad_channel")
            if ms > self.valve_cap_ms:
                return _reply(seq, "ERR out_of_range")
            if ms == 0:
                self.valves &= ~(1 << channel)
            else:
                self.valves |= 1 << channel
                self._deadlines[channel] = (valve_ms + ms) & 0xFFFFFFFF
        elif command == "RELAY":
            channel, state = args
            if channel >= self.n_relays:
                return _reply(seq, "ERR bad_channel")
            if state > 1:
                return _reply(seq, "ERR out_of_range")
            self.relays = self.relays | (1 << channel) if state else self.relays & ~(1 << channel)
        elif command == "WDOG":
            if not WATCHDOG_MIN_MS <= args[0] <= WATCHDOG_MAX_MS:
                return _reply(seq, "ERR out_of_range")
            self.watchdog_ms = args[0]
        elif command == "OFF":
            self.valves = self.relays = 0
        if command == "PING":
            return _reply(seq, "OK PONG 1")
        if command == "STATUS":
            bits = lambda mask, n: "".join("1" if mask >> c & 1 else "0" for c in range(n))  # noqa: E731
            left = ",".join(
                str((self._deadlines[c] - valve_ms) & 0xFFFFFFFF if self.valves >> c & 1 else 0)
                for c in range(self.n_valves)
            )
            return _reply(
                seq,
                f"OK STATUS V={bits(self.valves, self.n_valves)} R={bits(self.relays, self.n_relays)} "
                f"LEFT={left} WD={self.watchdog_ms} CAP={self.valve_cap_ms} TRIPS={self.trips}",
            )
        return _reply(seq, " ".join(["OK", command, *(str(a) for a in args)]))


def _reply(seq: int | None, text: str) -> bytes:
    body = f"{'-' if seq is None else seq} {text}".encode("ascii")
    return body + b"*%02X\n" % crc8(body)


# ----------------------------------------------------------------------------- choosing a core


def make_core(kind: str = "auto", *, n_valves: int = 6, n_relays: int = 2, valve_cap_ms: int = 10000,
              watchdog_ms: int = 2000) -> CompiledCore | PythonCore:
    """A device core: ``"compiled"`` (the firmware code via g++), ``"python"``, or ``"auto"``.

    ``auto`` compiles when it can and otherwise falls back to the Python port with a
    warning.  The environment variable ``BT_LAB_ARDUINO_CORE`` overrides ``auto``.
    """
    if kind == "auto":
        kind = os.environ.get("BT_LAB_ARDUINO_CORE", "auto")
    if kind not in ("auto", "compiled", "python"):
        raise ValueError(f"core must be auto, compiled or python, got {kind!r}")
    if kind in ("auto", "compiled"):
        try:
            library = build_firmware_core()
        except FileNotFoundError as exc:
            if kind == "compiled":
                raise
            log.warning("using the Python port of the firmware parser: %s", exc)
            core = PythonCore(n_valves, n_relays, valve_cap_ms, watchdog_ms)
            core.fallback_reason = str(exc)
            return core
        return CompiledCore(library, n_valves, n_relays, valve_cap_ms, watchdog_ms)
    return PythonCore(n_valves, n_relays, valve_cap_ms, watchdog_ms)


# ----------------------------------------------------------------------------- the emulator


class ArduinoEmulator:
    """The bt_lab_io board on a pseudo-terminal, for the simulated lab and for tests.

    Args:
        clock: object with ``now()`` in seconds; times valve openings (default: wall).
        watchdog_s: host silence (wall seconds) after which everything turns off.
        n_valves, n_relays: channel counts (1..8 each; the real board has 6 and 2).
        valve_cap_ms: longest opening one VALVE command may ask.
        core: "auto", "compiled" or "python" (see ``make_core``).
        link: optional path of a symlink to the pty, re-pointed at every start, so a
            host can reopen the same path after the emulator restarts (as a real
            board keeps its /dev/serial/by-id name).
        reset_on_open_s: emulate a classic Uno's auto-reset: every time a host opens the
            port (DTR), the board restarts (everything off, the seq memory gone) and its
            bootloader swallows every byte for this many wall seconds. ``resets`` counts
            these. None (default): an UNO R4, which opening does not reset.

    Listeners registered with ``on_change`` are called from the emulator's thread as
    ``callback(kind, channel, on, at)`` with kind "valve" or "relay" and ``at`` in clock
    seconds.  A valve that closes because its time is up reports its exact deadline,
    even when the clock jumped past it.  ``stop()`` is a power-off: whatever was on
    reports off.  ``hung`` and ``drop_replies`` inject faults for tests.
    """

    def __init__(self, clock: Clock | None = None, watchdog_s: float = 2.0, n_valves: int = 6,
                 n_relays: int = 2, valve_cap_ms: int = 10000, core: str = "auto",
                 link: str | os.PathLike | None = None, poll_s: float = 0.002,
                 reset_on_open_s: float | None = None):
        self.clock = clock if clock is not None else WallClock()
        self.watchdog_s = float(watchdog_s)
        self.n_valves = int(n_valves)
        self.n_relays = int(n_relays)
        self.valve_cap_ms = int(valve_cap_ms)
        self.core_kind = core
        self.link = Path(link) if link is not None else None
        self.pty_path: str | None = None
        self._poll_s = poll_s
        self._listeners: list[ChangeListener] = []
        self._lock = threading.RLock()
        self._core: CompiledCore | PythonCore | None = None  # made by start(), again at each reset
        self._master: int | None = None
        self._slave: int | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._shown = (0, 0)
        self._t0 = 0.0
        self._wall0 = 0.0
        self.bytes_in = 0
        self.lines_out = 0
        self.reset_on_open_s = reset_on_open_s
        #: how often a host's opening of the port reset the board (with ``reset_on_open_s``)
        self.resets = 0
        self._host_present = False
        self._booting_until = 0.0
        #: fault injection: a hung board reads and ignores every byte (outputs stay timed)
        self.hung = False
        #: fault injection: this many next replies are lost on the way to the host
        self.drop_replies = 0

    # -- observable state

    @property
    def running(self) -> bool:
        return self._thread is not None

    @property
    def path(self) -> str | None:
        """The path a host should open: the link if there is one, else the pty."""
        return str(self.link) if self.link is not None and self.running else self.pty_path

    @property
    def valves(self) -> tuple[bool, ...]:
        return tuple(bool(self._shown[0] >> c & 1) for c in range(self.n_valves))

    @property
    def relays(self) -> tuple[bool, ...]:
        return tuple(bool(self._shown[1] >> c & 1) for c in range(self.n_relays))

    @property
    def watchdog_trips(self) -> int:
        return self._core.trips if self._core is not None else 0

    @property
    def core_in_use(self) -> str | None:
        """"compiled" or "python" once started; None before."""
        return self._core.kind if self._core is not None else None

    @property
    def core_description(self) -> str:
        """One line saying which parser runs, for logs and the command line."""
        core = self._core
        if core is None:
            return "not started"
        if isinstance(core, CompiledCore):
            return f"firmware protocol code compiled with g++ ({core.library})"
        return "pure-Python port of the firmware protocol code" + (
            f" ({core.fallback_reason})" if core.fallback_reason else "")

    def on_change(self, callback: ChangeListener) -> ChangeListener:
        """Registers ``callback(kind, channel, on, at)``; returns it."""
        self._listeners.append(callback)
        return callback

    # -- life cycle

    def start(self) -> str:
        """Powers the board on behind a fresh pty; returns the path to open (see ``path``)."""
        if self.running:
            raise RuntimeError("emulator already running")
        self._core = make_core(self.core_kind, n_valves=self.n_valves, n_relays=self.n_relays,
                               valve_cap_ms=self.valve_cap_ms, watchdog_ms=int(round(self.watchdog_s * 1000)))
        master, slave = pty.openpty()
        tty.setraw(slave)  # no echo, no line discipline: bytes pass as the UART sends them
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.pty_path = os.ttyname(slave)
        self._shown = (0, 0)
        self._t0 = self.clock.now()
        self._wall0 = time.monotonic()
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + f".{os.getpid()}.tmp")
            if tmp.is_symlink() or tmp.exists():
                tmp.unlink()
            os.symlink(self.pty_path, tmp)
            os.replace(tmp, self.link)
        if self.reset_on_open_s is not None:
            # Only a host's fd keeps the slave open now, so the master sees each open and close (POLLHUP).
            os.close(slave)
            self._slave = None
            self._host_present = False
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name=f"arduino-emulator {self.pty_path}", daemon=True)
        self._thread.start()
        return self.path  # type: ignore[return-value]

    def stop(self) -> None:
        """Powers the board off: the pty goes away, every output reports off."""
        if not self.running:
            return
        self._stop.set()
        assert self._thread is not None
        self._thread.join()
        self._thread = None
        with self._lock:
            at = self._t0 + self._valve_ms() / 1000.0
            events = self._diff((0, 0), at)
        self._dispatch(events)
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None
        if self.link is not None and self.link.is_symlink() and os.readlink(self.link) == self.pty_path:
            self.link.unlink()

    def __enter__(self) -> ArduinoEmulator:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def tick(self) -> None:
        """Applies time now: closes valves whose time is up, fires the watchdog."""
        with self._lock:
            events = self._tick_locked()
        self._dispatch(events)

    # -- machinery

    def _valve_ms(self) -> int:
        return int(round((self.clock.now() - self._t0) * 1000.0))

    def _host_ms(self) -> int:
        return int((time.monotonic() - self._wall0) * 1000.0)

    def _tick_locked(self) -> list:
        core = self._core
        assert core is not None, "the board is powered (start())"
        now_ms = self._valve_ms()
        before = core.valves
        deadlines = {c: self._unwrap(core.deadline(c), now_ms) for c in range(self.n_valves) if before >> c & 1}
        core.tick(now_ms, self._host_ms())
        events = []
        for c, deadline_ms in deadlines.items():
            if not core.valves >> c & 1 and deadline_ms <= now_ms:
                events.append(("valve", c, False, self._t0 + deadline_ms / 1000.0))
        self._shown = (self._shown[0] & ~sum(1 << e[1] for e in events), self._shown[1])
        events += self._diff((core.valves, core.relays), self._t0 + now_ms / 1000.0)
        return events

    @staticmethod
    def _unwrap(deadline: int, now_ms: int) -> int:
        diff = ((deadline - now_ms + 0x80000000) & 0xFFFFFFFF) - 0x80000000
        return now_ms + diff

    def _diff(self, new: tuple[int, int], at: float) -> list:
        events = []
        for kind, index, n in (("valve", 0, self.n_valves), ("relay", 1, self.n_relays)):
            changed = self._shown[index] ^ new[index]
            for c in range(n):
                if changed >> c & 1:
                    events.append((kind, c, bool(new[index] >> c & 1), at))
        self._shown = new
        return events

    def _dispatch(self, events: list) -> None:
        for event in events:
            for listener in list(self._listeners):
                try:
                    listener(*event)
                except Exception:  # a broken listener must not kill the board
                    log.exception("arduino emulator listener failed")

    def _handle(self, data: bytes) -> None:
        if self.hung:
            return
        replies = []
        for byte in data:
            with self._lock:
                events = []
                if byte == 0x0A:  # a line ends: apply time first, so expiries keep their deadline
                    events = self._tick_locked()
                core = self._core
                assert core is not None, "the board is powered (start())"
                now_ms = self._valve_ms()
                reply = core.feed(byte, now_ms, self._host_ms())
                events += self._diff((core.valves, core.relays), self._t0 + now_ms / 1000.0)
            self._dispatch(events)
            if reply and self.drop_replies > 0:
                self.drop_replies -= 1
            elif reply:
                replies.append(reply)
        if replies:
            self._write(b"".join(replies))
            self.lines_out += len(replies)

    def _write(self, data: bytes) -> None:
        # Like a UART nobody reads: wait briefly, then drop, but never stop serving.
        master = self._master
        assert master is not None, "the serving thread ends before the pty closes"
        give_up = time.monotonic() + 0.05
        while data and not self._stop.is_set() and time.monotonic() < give_up:
            try:
                data = data[os.write(master, data):]
            except BlockingIOError:
                select.select([], [master], [], self._poll_s)
            except OSError:
                return

    def _watch_host(self, poller) -> None:
        """With ``reset_on_open_s``: a host opening the port resets the board (DTR auto-reset)."""
        present = not any(ev & select.POLLHUP for _, ev in poller.poll(0))
        if present and not self._host_present:
            with self._lock:
                self._core = make_core(self.core_kind, n_valves=self.n_valves, n_relays=self.n_relays,
                                       valve_cap_ms=self.valve_cap_ms,
                                       watchdog_ms=int(round(self.watchdog_s * 1000)))
                events = self._diff((0, 0), self._t0 + self._valve_ms() / 1000.0)
                self.resets += 1
                assert self.reset_on_open_s is not None, "watched only with reset_on_open_s"
                self._booting_until = time.monotonic() + float(self.reset_on_open_s)
            self._dispatch(events)
        self._host_present = present

    def _serve(self) -> None:
        master = self._master
        assert master is not None, "start() opened the pty"
        poller = None
        if self.reset_on_open_s is not None:
            poller = select.poll()
            poller.register(master, select.POLLIN | select.POLLHUP)
        while not self._stop.is_set():
            if poller is not None:
                self._watch_host(poller)
            readable, _, _ = select.select([master], [], [], self._poll_s)
            if readable:
                try:
                    data = os.read(master, 4096)
                except (BlockingIOError, InterruptedError):
                    data = b""
                except OSError:  # no host on the other side at the moment
                    data = b""
                    time.sleep(self._poll_s)
                if data and time.monotonic() < self._booting_until:
                    data = b""  # the bootloader swallows it
                if data:
                    self.bytes_in += len(data)
                    self._handle(data)
            self.tick()


# ----------------------------------------------------------------------------- command line


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m bt_lab.sim.arduino",
        description="Emulate the bt_lab_io Arduino on a pseudo-terminal. The first line on "
                    "stdout is the device path; stop with Ctrl-C.",
    )
    parser.add_argument("--watchdog", type=float, default=2.0, metavar="SECONDS",
                        help="host silence before everything turns off (default 2)")
    parser.add_argument("--valves", type=int, default=6, help="valve channels (default 6)")
    parser.add_argument("--relays", type=int, default=2, help="relay channels (default 2)")
    parser.add_argument("--cap-ms", type=int, default=10000, help="longest single opening (default 10000)")
    parser.add_argument("--link", help="also make this symlink to the pty (stable across restarts)")
    parser.add_argument("--core", choices=("auto", "compiled", "python"), default="auto")
    parser.add_argument("--verbose", action="store_true", help="print every valve/relay change to stderr")
    args = parser.parse_args(argv)
    if not 0.1 <= args.watchdog <= 60:
        parser.error("--watchdog must be between 0.1 and 60 seconds")
    if not (1 <= args.valves <= 8 and 1 <= args.relays <= 8):
        parser.error("--valves and --relays must be between 1 and 8")
    if not 1 <= args.cap_ms <= 65535:
        parser.error("--cap-ms must be between 1 and 65535")
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    emulator = ArduinoEmulator(watchdog_s=args.watchdog, n_valves=args.valves, n_relays=args.relays,
                               valve_cap_ms=args.cap_ms, core=args.core, link=args.link)
    try:
        path = emulator.start()
    except (FirmwareBuildError, FileNotFoundError, OSError) as exc:
        print(f"arduino emulator: {exc}", file=sys.stderr)
        return 1
    print(path, flush=True)
    print(f"arduino emulator: {emulator.core_description}; watchdog {args.watchdog} s", file=sys.stderr, flush=True)
    if args.verbose:
        emulator.on_change(lambda kind, ch, on, at: print(f"{at:12.3f} {kind} {ch} {'on' if on else 'off'}",
                                                          file=sys.stderr, flush=True))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        while not stop.wait(0.2):
            pass
    finally:
        emulator.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
