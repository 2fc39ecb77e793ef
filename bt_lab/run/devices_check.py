"""Devices before a run: ``bt-lab devices check --lab LAB`` and the settings a run journals.

``check_devices(lab)`` opens each device the lab file describes (a simulated lab's bench as a run
opens it; a real lab's devices one by one), reads it once, closes it safely, and returns one
``DeviceCheck`` per device:

| device | read |
| --- | --- |
| the Arduino | its firmware's protocol version (``PING``), then ``STATUS``: channels, watchdog, trips |
| each probe | one reading (``request``/``poll``), value and unit |
| the camera | one frame: its size and its mean colour (BGR), and its brightness |
| the robot | its joint positions |

A device that cannot be opened or read is a FAIL row with its error, and the check goes on with
the next one. A probe that answers but is not in liquid (a simulated flask that is still empty) is
OK: the device is reachable.
``record_device_settings(bench, recorder)`` writes the camera's settings (warm-up, locked exposure
and white balance, as read back) and each Go Direct probe's device to the run's journal.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass

from . import events as ev

__all__ = ["DeviceCheck", "check_devices", "format_table", "record_device_settings", "restore_camera_reference",
           "main_devices"]


@dataclass(frozen=True)
class DeviceCheck:
    """One row of the table: ``status`` is "OK" or "FAIL"; ``reading`` what the device said (or why not)."""

    name: str
    driver: str
    status: str
    reading: str

    @property
    def ok(self) -> bool:
        return self.status == "OK"


def _row(name: str, driver: str, read: Callable[[], str]) -> DeviceCheck:
    try:
        return DeviceCheck(name, driver, "OK", read())
    except Exception as exc:  # every device's own error class: reported, and the check goes on
        return DeviceCheck(name, driver, "FAIL", f"{type(exc).__name__}: {exc}")


def _read_arduino(arduino, lab=None) -> str:
    if arduino is None:
        raise RuntimeError("no Arduino on this bench")
    if not arduino.ping():
        raise RuntimeError("the board does not answer PING")
    version = getattr(arduino, "protocol_version", None)
    status = arduino.status()
    text = (f"firmware btio v{version if version is not None else '?'}; {len(status['valves'])} valves, "
            f"{len(status['relays'])} relays, watchdog {status['watchdog_s']:g} s, "
            f"trips {status['watchdog_trips']}")
    if lab is not None:  # every valve and relay the lab wires must exist on this board
        from bt_lab.run.bench import check_channels

        try:
            check_channels(lab, len(status["valves"]), len(status["relays"]))
        except ValueError as exc:
            raise ValueError(f"{text}; {exc}") from None
    return text


def _read_probe(probe, clock, timeout_s: float) -> str:
    from bt_lab.drivers.probes.base import ProbeNotInLiquid

    try:
        return _read_probe_once(probe, clock, timeout_s)
    except ProbeNotInLiquid as exc:  # the device answered: it is reachable, just dry
        return f"answers; no value: {exc}"


def _read_probe_once(probe, clock, timeout_s: float) -> str:
    probe.request()
    deadline = time.monotonic() + timeout_s
    while True:
        reading = probe.poll()
        if reading is not None:
            device = getattr(probe, "device_name", None)
            return f"{reading.value:.2f} {reading.unit}" + (f" ({device})" if device else "")
        if time.monotonic() > deadline:
            probe.cancel()
            raise TimeoutError(f"no reading within {timeout_s:g} s")
        due = probe.next_deadline()
        if due is not None and due > clock.now():
            clock.sleep_until(min(due, clock.now() + 1.0))  # a simulated clock jumps, as under the runner
        else:
            time.sleep(0.01)


def _read_camera(camera) -> str:
    frame = camera.capture()
    h, w = frame.shape[:2]
    b, g, r = (float(v) for v in frame.reshape(-1, 3).mean(axis=0))
    text = f"{w}x{h}, mean colour BGR ({b:.0f}, {g:.0f}, {r:.0f})"
    settings = getattr(camera, "settings", None) or {}
    exposure = settings.get("exposure")
    if isinstance(exposure, dict) and exposure.get("mode"):
        text += f", exposure {exposure['mode']}"
        if exposure.get("value") is not None:
            text += f" {exposure['value']:g}"
    return text


def _read_robot(robot) -> str:
    q = robot.q()
    return "q = [" + ", ".join(f"{v:.2f}" for v in q) + "] rad"


def check_devices(lab, clock=None, probe_timeout_s: float = 15.0, seed: int = 0) -> list[DeviceCheck]:
    """Reads each device of ``lab`` once and returns a row per device; never raises for a device's
    failure (it is a FAIL row). A simulated lab's bench is opened as a run opens it; a real lab's
    devices are opened one by one, so one missing device does not hide the state of the others,
    and each is closed (made safe) again."""
    from bt_lab.clock import SimulatedClock, WallClock

    if clock is None:
        clock = SimulatedClock() if lab.backend == "sim" else WallClock()
    if lab.backend == "sim":
        return _check_bench(lab, clock, probe_timeout_s, seed)
    return _check_real(lab, clock, probe_timeout_s)


def _check_bench(lab, clock, probe_timeout_s: float, seed: int) -> list[DeviceCheck]:
    from bt_lab.run.session import open_bench

    try:
        bench = open_bench(lab, clock, seed=seed)
    except Exception as exc:
        return [DeviceCheck("bench", lab.backend, "FAIL", f"cannot open the bench: {type(exc).__name__}: {exc}")]
    rows: list[DeviceCheck] = []
    # A sim lab simulates every device whatever driver it names: the column says what was read.
    named = dict(_real_drivers_named(lab))
    try:
        port = lab.arduino.port
        rows.append(_row("arduino", "serial sim (emulator on a pty)" if port == "sim" else
                         f"emulator (lab: port {port})", lambda: _read_arduino(bench.arduino, lab)))
        for name, p in lab.probes.items():
            probe = bench.probes.get(name)
            rows.append(_row(name, f"sim {p.kind}" + (f" (lab: {named[name]})" if name in named else ""),
                             functools.partial(_read_probe, probe, clock, probe_timeout_s)))
        if lab.camera is not None:
            camera = lab.camera.name
            rows.append(_row(camera, "sim" + (f" (lab: {named[camera]})" if camera in named else ""),
                             lambda: _read_camera(bench.camera)))
        rows.append(_row("robot", "sim" + (f" (lab: {named['robot']})" if "robot" in named else ""),
                         lambda: _read_robot(bench.robot)))
    finally:
        notes = bench.make_safe()
        bench.close(make_safe=False)
        failed = [n for n in notes if "FAILED" in n]
        if failed:
            rows.append(DeviceCheck("bench", "safe state", "FAIL", "; ".join(failed)))
    return rows


def _real_drivers_named(lab) -> list[tuple[str, str]]:
    """``(device, what the lab file names)`` for each device of a sim lab that names a real driver
    or port: simulated all the same (``bt_lab.sim.lab``)."""
    if lab.backend != "sim":
        return []
    named = [] if lab.arduino.port == "sim" else [("arduino", f"port {lab.arduino.port}")]
    named += [(name, p.driver) for name, p in lab.probes.items() if p.driver != "sim"]
    if lab.camera is not None and lab.camera.driver != "sim":
        named.append((lab.camera.name, lab.camera.driver))
    if lab.robot.backend != "sim":
        named.append(("robot", lab.robot.backend))
    return named


def _opened_then_read(open_device: Callable, read: Callable, close: Callable) -> str:
    device = open_device()
    try:
        return read(device)
    finally:
        close(device)


def _close_quietly(device) -> None:
    try:
        device.close()
    except Exception:  # the check reports reads; a close that fails must not hide them
        pass


def _check_real(lab, clock, probe_timeout_s: float) -> list[DeviceCheck]:
    from bt_lab.drivers.arduino import Arduino
    from bt_lab.robot import Panda, make_robot
    from bt_lab.run.bench import _camera, _probe

    a = lab.arduino
    rows = [_row("arduino", f"serial {a.port}", lambda: _opened_then_read(
        lambda: Arduino(a.port, a.baud, watchdog_s=a.watchdog_s, boot_wait_s=a.boot_wait_s, heartbeat=False),
        lambda board: _read_arduino(board, lab), lambda board: board.close()))]  # close() sends OFF: left safe
    probes, failed = {}, {}
    try:  # the ones open are closed again, even when Ctrl-C comes while the next one connects
        for name, p in lab.probes.items():  # all open at once: they share one Go Direct scan and link
            try:
                probes[name] = _probe(p, clock)
            except Exception as exc:
                failed[name] = f"{type(exc).__name__}: {exc}"
        for name, p in lab.probes.items():
            driver = f"{p.driver} {p.kind}"
            if name in failed:
                rows.append(DeviceCheck(name, driver, "FAIL", failed[name]))
            else:
                rows.append(_row(name, driver, functools.partial(_read_probe, probes[name], clock, probe_timeout_s)))
    finally:
        for probe in probes.values():
            _close_quietly(probe)
    if lab.camera is not None:
        rows.append(_row(lab.camera.name, lab.camera.driver,
                         lambda: _opened_then_read(lambda: _camera(lab.camera), _read_camera, _close_quietly)))
    r = lab.robot
    rows.append(_row("robot", r.backend, lambda: _opened_then_read(
        lambda: make_robot(r.backend, Panda(tcp=r.tcp), clock, host=r.host), _read_robot, _close_quietly)))
    return rows


def format_table(rows: list[DeviceCheck]) -> str:
    """A plain-text table: name, driver, status, reading."""
    header = ("name", "driver", "status", "reading")
    table = [header] + [(r.name, r.driver, r.status, r.reading) for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(3)]
    lines = []
    for i, row in enumerate(table):
        lines.append("  ".join(cell.ljust(widths[k]) for k, cell in enumerate(row[:3])) + "  " + row[3])
        if i == 0:
            lines.append("  ".join("-" * w for w in widths) + "  " + "-" * max(7, max(len(r[3]) for r in table)))
    return "\n".join(line.rstrip() for line in lines)


def record_device_settings(bench, recorder) -> None:
    """Journals how the devices were opened: ``camera_settings`` (what a colour depends on) and
    ``probe_device`` for each probe that knows its device."""
    camera = getattr(bench, "camera", None)
    settings = getattr(camera, "settings", None) if camera is not None else None
    if settings:
        recorder.emit(ev.build("camera_settings", **settings))  # a camera may add its own keys (OPEN)
    for name, probe in getattr(bench, "probes", {}).items():
        device = getattr(probe, "device_name", None)
        if device:
            recorder.emit(ev.ProbeDevice(probe=name, device=device))


def restore_camera_reference(bench, events: list[dict]) -> None:
    """On resume: drifts are measured from the run's first image (its journalled brightness), not
    from the first frame the reopened camera happens to give, so a 5 h image taken after a resume
    is still compared with the 1 h one taken before."""
    camera = getattr(bench, "camera", None)
    if camera is None or not hasattr(type(camera), "reference_brightness"):
        return
    for line in events:
        try:
            e = ev.parse(line)
        except ev.EventError:
            continue
        if isinstance(e, ev.ActionFinished) and e.kind == "image" and isinstance(e.brightness, (int, float)):
            camera.reference_brightness = e.brightness
            return


def main_devices(args, out, err) -> int:
    """``bt-lab devices check [--lab LAB]``: 0 when every device is OK, 1 when one failed, 2 for bad input
    (a lab file's problems, located, one per line)."""
    from bt_lab.config.lab import default_lab_path, load_lab
    from bt_lab.config.located import ConfigError

    if getattr(args, "devices_command", None) != "check":
        print("bt-lab devices: say 'check --lab LAB'", file=err)
        return 2
    try:
        lab = load_lab(args.lab or default_lab_path())
    except ConfigError as exc:
        for problem in getattr(exc, "problems", None) or [exc]:
            print(str(problem), file=err)
        return 2
    print(f"devices of {lab.name!r} ({lab.path}, backend {lab.backend}):", file=out)
    rows = check_devices(lab)
    print(format_table(rows), file=out)
    named = _real_drivers_named(lab)
    if named:
        print("note: backend sim: every device above is simulated, whatever the lab file names ("
              + ", ".join(f"{name}: {what}" for name, what in named)
              + "); say 'backend: real' in the lab file to check the real devices", file=out)
    failed = [r.name for r in rows if not r.ok]
    if failed:
        print(f"{len(failed)} of {len(rows)} devices FAILED: {', '.join(failed)}", file=err)
        return 1
    print(f"all {len(rows)} devices OK", file=out)
    return 0
