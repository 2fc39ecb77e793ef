"""Host driver for the bt_lab_io firmware (Arduino UNO R4 + L293D shield) over serial.

The wire protocol is in docs/firmware.md.  In short, a request is one ASCII line

    <seq> <CMD>[ <arg>]...*<CC>\\n

where CC is the CRC-8/SMBUS of everything before ``*`` as two upper-case hex digits, and
the device answers every line with ``<seq> OK <CMD> ...*CC`` or ``<seq> ERR <reason>*CC``
(``-`` instead of seq when it could not trust the request).

Conventions:
- channels count from 0; valve opening times are whole milliseconds;
- the firmware closes a valve by itself when its time is up, so a lost host never leaves
  a valve open, and it turns everything off after ``watchdog_s`` of host silence;
- timeouts here are wall-clock seconds (``time.monotonic``): they bound real serial I/O,
  not simulated time.

Every call makes at most ``1 + retries`` attempts and returns within about
``(1 + retries) * timeout_s``.  A retry re-sends the same seq; the firmware replays its
previous answer to a repeated seq instead of acting twice, so a retry never doubles an
opening.  A vanished port is reopened on the next attempt (reconnect); a silent board is
not: opening the port of a classic Uno resets it (DTR), so the driver waits ``boot_wait_s``
after every opening and then retries its handshake on the port it has open.
"""

from __future__ import annotations

import logging
import random
import threading
import time
from dataclasses import dataclass

import serial

__all__ = [
    "Arduino",
    "ArduinoError",
    "ArduinoRefused",
    "ArduinoTimeout",
    "ArduinoDisconnected",
    "ArduinoProtocolError",
    "crc8",
    "frame_request",
    "parse_reply",
    "parse_status",
    "Reply",
]

log = logging.getLogger(__name__)

class ArduinoError(Exception):
    """Base class of everything the Arduino driver raises."""


class ArduinoTimeout(ArduinoError):
    """The device did not answer in time (after all retries)."""


class ArduinoDisconnected(ArduinoError):
    """The serial port is gone or cannot be opened."""


class ArduinoBooting(ArduinoError):
    """The port was lost and reopened, which reset the board (a classic Uno): its bootloader is running.
    Raised at once, never waited for in the caller's thread; the port stays open, and a request after
    ``boot_wait_s`` handshakes with the restarted board (which, reset, has everything off)."""


class ArduinoProtocolError(ArduinoError):
    """The device answered something this driver cannot accept."""


class ArduinoRefused(ArduinoError):
    """The device refused a request; ``reason`` is the firmware's word for why."""

    def __init__(self, reason: str, request: str):
        self.reason = reason
        self.request = request
        super().__init__(f"Arduino refused {request!r}: {reason}")


def crc8(data: bytes) -> int:
    """CRC-8/SMBUS (poly 0x07, init 0, no reflection); crc8(b"123456789") == 0xF4."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def frame_request(seq: int, command: str, *args: int) -> bytes:
    """The request line for ``command`` with integer ``args``, checksum and newline."""
    body = " ".join([str(seq), command, *(str(int(a)) for a in args)]).encode("ascii")
    return body + b"*%02X\n" % crc8(body)


@dataclass(frozen=True)
class Reply:
    """One reply line: ``seq`` (None for "-"), ``ok``, and the words after OK/ERR."""

    seq: int | None
    ok: bool
    words: tuple[str, ...]

    @property
    def reason(self) -> str:
        return self.words[0] if self.words else "unknown"


def parse_reply(line: bytes) -> Reply:
    """Parses one reply line (with or without its newline); raises ArduinoProtocolError."""
    line = line.rstrip(b"\r\n")
    if len(line) < 4 or line[-3:-2] != b"*":
        raise ArduinoProtocolError(f"reply without checksum: {line!r}")
    body, tail = line[:-3], line[-2:]
    try:
        crc = int(tail, 16)
    except ValueError:
        raise ArduinoProtocolError(f"reply with malformed checksum: {line!r}") from None
    if crc8(body) != crc:
        raise ArduinoProtocolError(f"reply with wrong checksum: {line!r}")
    try:
        words = body.decode("ascii").split(" ")
    except UnicodeDecodeError:
        raise ArduinoProtocolError(f"reply with non-ASCII bytes: {line!r}") from None
    if len(words) < 2 or words[1] not in ("OK", "ERR"):
        raise ArduinoProtocolError(f"malformed reply: {line!r}")
    if words[0] == "-":
        seq = None
    elif words[0].isdigit():
        seq = int(words[0])
    else:
        raise ArduinoProtocolError(f"reply with malformed seq: {line!r}")
    return Reply(seq=seq, ok=words[1] == "OK", words=tuple(words[2:]))


def parse_status(words: tuple[str, ...] | list[str]) -> dict:
    """Turns the words of ``OK STATUS ...`` into the dict that ``Arduino.status`` returns.

    Keys: ``valves`` and ``relays`` (lists of bool, channel 0 first), ``valve_ms_left``
    (ms until each valve closes, 0 when closed), ``watchdog_s``, ``valve_cap_ms``,
    ``watchdog_trips``.
    """
    if not words or words[0] != "STATUS":
        raise ArduinoProtocolError(f"not a status reply: {' '.join(words)!r}")
    fields = {}
    for word in words[1:]:
        key, sep, value = word.partition("=")
        if not sep:
            raise ArduinoProtocolError(f"malformed status field {word!r}")
        fields[key] = value
    try:
        valves = [c == "1" for c in fields["V"]]
        relays = [c == "1" for c in fields["R"]]
        left = [int(x) for x in fields["LEFT"].split(",")]
        status = {
            "valves": valves,
            "relays": relays,
            "valve_ms_left": left,
            "watchdog_s": int(fields["WD"]) / 1000.0,
            "valve_cap_ms": int(fields["CAP"]),
            "watchdog_trips": int(fields["TRIPS"]),
        }
    except (KeyError, ValueError) as exc:
        raise ArduinoProtocolError(f"malformed status reply: {' '.join(words)!r}") from exc
    if set(fields["V"] + fields["R"]) - {"0", "1"} or len(left) != len(valves):
        raise ArduinoProtocolError(f"malformed status reply: {' '.join(words)!r}")
    return status


class _LineDamaged(Exception):
    """The device answered "-" ERR: our line did not arrive intact; safe to resend."""

    def __init__(self, reason: str):
        self.reason = reason


class Arduino:
    """The bt_lab_io firmware on a serial port.

    Args:
        port: device path (``/dev/ttyACM0``, a pty, or a stable symlink to either).
        baud: serial speed; ignored by USB CDC and ptys, but must match a real UART.
        timeout_s: wall seconds to wait for each answer.
        retries: extra attempts after a timeout, a damaged line or a lost port.
        watchdog_s: if given, configured on the device at every (re)connect; otherwise
            the device's own setting is used.
        heartbeat: send ``HB`` from a background thread whenever the host has been
            quiet for ``heartbeat_s`` (default: a quarter of the watchdog), so that the
            firmware's watchdog fires only when this process is gone or stuck.
        connect: open the port now (default); otherwise on first use.
        boot_wait_s: wall seconds to wait after opening the port, before the handshake,
            while a board that opening resets (a classic Uno: DTR auto-reset) runs its
            bootloader (1-2 s); bytes it sent meanwhile are dropped.  0 for an UNO R4.

    All methods are thread-safe; each holds the port for one round trip (~1 ms on a pty).
    """

    def __init__(
        self,
        port: str,
        baud: int = 115200,
        *,
        timeout_s: float = 0.5,
        retries: int = 2,
        watchdog_s: float | None = None,
        heartbeat: bool = True,
        heartbeat_s: float | None = None,
        connect: bool = True,
        boot_wait_s: float = 0.0,
    ):
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be positive, got {timeout_s}")
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        if boot_wait_s < 0:
            raise ValueError(f"boot_wait_s must be >= 0, got {boot_wait_s}")
        self.port = port
        self.baud = baud
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.watchdog_s = watchdog_s
        self.boot_wait_s = float(boot_wait_s)
        self.reconnects = 0  # how often the port was reopened after being lost
        self.opens = 0  # how often the port was opened (each one resets a classic Uno)
        self.protocol_version: str | None = None  # from PONG, learned at connect
        self.n_valves = 0
        self.n_relays = 0
        self.valve_cap_ms = 0
        self._heartbeat_s = heartbeat_s
        self._lock = threading.RLock()
        self._serial: serial.Serial | None = None
        self._buffer = bytearray()
        self._seq = random.randrange(65536)  # unlike the last session's, so no false replay
        self._last_exchange = time.monotonic()
        self._closed = False
        self._ready = False  # the handshake on the open port succeeded
        self._opened_once = False
        self._boot_until: float | None = None  # time.monotonic() when the bootloader of an opening ends
        self._stop = threading.Event()
        self._heartbeat_thread: threading.Thread | None = None
        if connect:
            with self._lock:
                self._connect()
        if heartbeat:
            self._heartbeat_thread = threading.Thread(
                target=self._heartbeat_loop, name=f"arduino-heartbeat {port}", daemon=True
            )
            self._heartbeat_thread.start()

    # ------------------------------------------------------------------ public API

    def ping(self) -> bool:
        """True when the device answers; False when it is silent or gone."""
        try:
            words = self._request("PING")
        except (ArduinoTimeout, ArduinoDisconnected):
            return False
        return bool(words) and words[0] == "PONG"

    def heartbeat(self) -> None:
        """Tells the firmware the host is alive (any request does)."""
        self._request("HB")

    def set_relay(self, channel: int, on: bool) -> None:
        """Switches relay ``channel`` on or off."""
        self._request("RELAY", _channel(channel), 1 if on else 0)

    def open_valve(self, channel: int, ms: int) -> None:
        """Opens valve ``channel`` for ``ms`` milliseconds, timed by the firmware.

        ``ms`` above ``valve_cap_ms`` is refused by the device (ArduinoRefused
        "out_of_range"); ``ms = 0`` closes the valve.  Opening an open valve re-arms it
        for ``ms`` from now.
        """
        if isinstance(ms, bool) or int(ms) != ms or ms < 0:
            raise ValueError(f"valve opening must be a whole number of ms >= 0, got {ms!r}")
        self._request("VALVE", _channel(channel), int(ms))

    def close_valve(self, channel: int) -> None:
        """Closes valve ``channel`` now."""
        self._request("VALVE", _channel(channel), 0)

    def all_off(self) -> None:
        """Closes every valve and switches every relay off."""
        self._request("OFF")

    def set_watchdog(self, seconds: float) -> None:
        """Sets the firmware's host-silence limit (0.1 s .. 60 s)."""
        self._request("WDOG", int(round(seconds * 1000)))
        self.watchdog_s = seconds

    def status(self) -> dict:
        """The device's state; see ``parse_status`` for the keys."""
        return parse_status(self._request("STATUS"))

    def close(self, safe: bool = True) -> None:
        """Stops the heartbeat, turns everything off (if ``safe``, best effort), closes."""
        self._stop.set()
        if self._heartbeat_thread is not None:
            self._heartbeat_thread.join(timeout=2 * self.timeout_s + 1.0)
        with self._lock:
            if safe and not self._closed:
                try:
                    self._request("OFF")
                except ArduinoError as exc:
                    log.warning("could not switch the Arduino off on close: %s", exc)
            self._closed = True
            self._drop_port()

    def __enter__(self) -> Arduino:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ machinery

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) % 65536
        return self._seq

    def _request(self, command: str, *args: int) -> tuple[str, ...]:
        """One request with retries and reconnects; returns the words after OK."""
        with self._lock:
            if self._closed:
                raise ArduinoDisconnected(f"Arduino on {self.port} is closed")
            seq = self._next_seq()
            line = frame_request(seq, command, *args)
            text = line.decode("ascii").rstrip("\n")
            error: ArduinoError | None = None
            for attempt in range(1 + self.retries):
                try:
                    self._ensure_open()
                    reply = self._exchange(line, seq)
                except ArduinoDisconnected as exc:
                    self._drop_port()
                    error = exc
                    if attempt < self.retries:
                        time.sleep(min(0.05, self.timeout_s))  # let a restarting device settle
                    continue
                except ArduinoTimeout as exc:
                    log.debug("no answer to %r (attempt %d)", text, attempt + 1)
                    error = exc
                    continue
                except _LineDamaged as exc:
                    error = ArduinoRefused(exc.reason, text)
                    continue
                if not reply.ok:
                    raise ArduinoRefused(reply.reason, text)
                expected = {"PING": "PONG", "STATUS": "STATUS"}.get(command)
                if expected is None and reply.words != (command, *(str(int(a)) for a in args)):
                    raise ArduinoProtocolError(f"device confirmed {reply.words!r} to {text!r}")
                if expected is not None and (not reply.words or reply.words[0] != expected):
                    raise ArduinoProtocolError(f"device answered {reply.words!r} to {text!r}")
                return reply.words
            assert error is not None
            raise error

    def _connect(self) -> None:
        """The first connect, with the same ``1 + retries`` attempts as a request."""
        error: ArduinoError | None = None
        for attempt in range(1 + self.retries):
            try:
                self._ensure_open()
                return
            except (ArduinoTimeout, ArduinoDisconnected) as exc:
                error = exc
                if isinstance(exc, ArduinoDisconnected) and attempt < self.retries:
                    time.sleep(min(0.05, self.timeout_s))
        self._drop_port()
        assert error is not None
        raise error

    def _ensure_open(self) -> None:
        if self._serial is None:
            try:
                port = serial.Serial(self.port, self.baud, timeout=0.02, write_timeout=self.timeout_s,
                                     exclusive=True)
            except (serial.SerialException, OSError, ValueError) as exc:
                raise ArduinoDisconnected(f"cannot open {self.port}: {exc}") from exc
            self._serial = port
            self._ready = False
            self._buffer.clear()
            self.opens += 1
            if self.boot_wait_s > 0:
                self._boot_until = time.monotonic() + self.boot_wait_s
        if self._boot_until is not None:
            left = self._boot_until - time.monotonic()
            if left > 0 and self._opened_once:
                # A reconnect, reached from whatever thread made the request (a leaf's, in the tick): never
                # sleep here. The port stays open (reopening would reset the board again).
                raise ArduinoBooting(f"the board on {self.port} is booting after a reconnect (reopening the "
                                     f"port reset it; {left:.1f} s of boot_wait left)")
            if left > 0:  # the first connect, at bench open: wait the bootloader out
                log.debug("waiting %.1f s for the board on %s to boot", left, self.port)
                time.sleep(left)
            self._boot_until = None
            try:
                self._serial.reset_input_buffer()  # whatever the bootloader or a reset left on the line
            except (serial.SerialException, OSError) as exc:
                self._drop_port()
                raise ArduinoDisconnected(f"lost {self.port}: {exc}") from exc
        if self._ready:
            return
        try:
            self._handshake()
        except ArduinoTimeout:
            raise  # a silent board keeps its port: re-opening would reset a classic Uno again
        except ArduinoError:
            self._drop_port()
            raise
        self._ready = True
        if self._opened_once:
            self.reconnects += 1
            log.warning("reconnected to the Arduino on %s", self.port)
        self._opened_once = True

    def _handshake(self) -> None:
        """Ends any half line on the device, checks it speaks our protocol, learns its size."""
        self._write(b"\n")
        seq = self._next_seq()
        deadline = time.monotonic() + self.timeout_s
        self._write(frame_request(seq, "PING"))
        reply: Reply | None = None
        while reply is None:
            try:
                reply = self._read_reply(seq, deadline)
            except _LineDamaged:  # an answer to garbage that was on the line before us
                continue
        if not reply.ok or reply.words[:1] != ("PONG",):
            raise ArduinoProtocolError(f"{self.port} does not speak the bt_lab_io protocol")
        self.protocol_version = reply.words[1] if len(reply.words) > 1 else None
        if self.watchdog_s is not None:
            seq = self._next_seq()
            reply = self._exchange(frame_request(seq, "WDOG", int(round(self.watchdog_s * 1000))), seq)
            if not reply.ok:
                raise ArduinoRefused(reply.reason, f"WDOG {self.watchdog_s} s")
        seq = self._next_seq()
        status = parse_status(self._exchange(frame_request(seq, "STATUS"), seq).words)
        self.n_valves = len(status["valves"])
        self.n_relays = len(status["relays"])
        self.valve_cap_ms = status["valve_cap_ms"]
        if self._heartbeat_s is None:
            self._heartbeat_s = status["watchdog_s"] / 4.0

    def _exchange(self, line: bytes, seq: int) -> Reply:
        self._write(line)
        return self._read_reply(seq, time.monotonic() + self.timeout_s)

    def _write(self, data: bytes) -> None:
        assert self._serial is not None
        try:
            self._serial.write(data)
        except serial.SerialTimeoutException as exc:
            raise ArduinoTimeout(f"writing to {self.port} timed out") from exc
        except (serial.SerialException, OSError) as exc:
            raise ArduinoDisconnected(f"lost {self.port}: {exc}") from exc

    def _read_reply(self, seq: int, deadline: float) -> Reply:
        """Reads lines until the reply to ``seq``; drops stale and damaged lines."""
        assert self._serial is not None
        while True:
            newline = self._buffer.find(b"\n")
            if newline >= 0:
                raw = bytes(self._buffer[: newline + 1])
                del self._buffer[: newline + 1]
                try:
                    reply = parse_reply(raw)
                except ArduinoProtocolError as exc:
                    log.debug("dropping unreadable line: %s", exc)
                    continue
                if reply.seq == seq:
                    self._last_exchange = time.monotonic()
                    return reply
                if reply.seq is None and not reply.ok:
                    raise _LineDamaged(reply.reason)
                continue  # a late answer to an earlier attempt
            if time.monotonic() >= deadline:
                raise ArduinoTimeout(f"no answer from {self.port} within {self.timeout_s} s")
            try:
                chunk = self._serial.read(max(1, self._serial.in_waiting))
            except (serial.SerialException, OSError) as exc:
                raise ArduinoDisconnected(f"lost {self.port}: {exc}") from exc
            self._buffer += chunk
            if len(self._buffer) > 4096:  # a babbling device: keep the tail only
                del self._buffer[:-512]

    def _drop_port(self) -> None:
        if self._serial is not None:
            try:
                self._serial.close()
            except (serial.SerialException, OSError):
                pass
        self._serial = None
        self._ready = False
        self._boot_until = None
        self._buffer.clear()

    def _heartbeat_loop(self) -> None:
        while not self._stop.wait(min(self._heartbeat_s or 0.5, 0.5) / 2):
            interval = self._heartbeat_s or 0.5
            if time.monotonic() - self._last_exchange < interval:
                continue
            try:
                self.heartbeat()
            except ArduinoError as exc:
                log.debug("heartbeat failed: %s", exc)
                self._last_exchange = time.monotonic()  # do not spin on a dead port


def _channel(channel: int) -> int:
    if isinstance(channel, bool) or int(channel) != channel or channel < 0:
        raise ValueError(f"channel must be a whole number >= 0, got {channel!r}")
    return int(channel)
