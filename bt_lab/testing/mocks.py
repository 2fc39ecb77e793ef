"""Mock devices and a mock robot for unit tests of leaves and protocols.

Each mock implements the same interface as the real driver (and the simulated one), records every call
in ``calls`` as ``(method, args...)``, and reads time from the injected clock, so a test can jump the
clock and see a dispense finish or a probe answer. ``mock_bench(lab)`` makes a ``Bench`` with a mock for
every device the lab file names.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from bt_lab.drivers.bench import Bench
from bt_lab.drivers.probes import ProbeError, Reading

__all__ = [
    "MockRobot",
    "MockDispenser",
    "MockArduino",
    "MockRelay",
    "MockProbe",
    "MockCamera",
    "MockSkill",
    "MockSkillLibrary",
    "MotionStub",
    "mock_bench",
]


class _Recording:
    def __init__(self):
        self.calls: list[tuple] = []

    def _call(self, *entry) -> None:
        self.calls.append(entry)

    def called(self, method: str) -> list[tuple]:
        return [c for c in self.calls if c[0] == method]


@dataclass(frozen=True)
class MotionStub:
    """What ``MockRobot.poll()`` returns: ``state`` is "running", "done" or "failed"."""

    state: str
    reason: str = ""

    @property
    def running(self) -> bool:  # as robot.backend.MotionStatus
        return self.state == "running"

    @property
    def done(self) -> bool:
        return self.state == "done"


class MockRobot(_Recording):
    """A robot backend: a motion takes ``seconds_per_row`` of clock time per joint-path row; ``fail_with``
    makes the next motion fail with that reason; ``stop()`` ends a running motion as failed "stopped"."""

    def __init__(self, clock, q0=None, seconds_per_row: float = 0.01):
        super().__init__()
        self.clock = clock
        self._q = np.array(q0 if q0 is not None else [0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398])
        self.seconds_per_row = seconds_per_row
        self.fail_with: str | None = None
        self._path = None
        self._end: float | None = None
        self._state = "idle"
        self._reason = ""

    def q(self) -> np.ndarray:
        self.poll()
        return self._q.copy()

    def start(self, joint_path, events=()) -> None:
        path = np.asarray(getattr(joint_path, "joint_path", joint_path), dtype=float)
        self._call("start", len(path), list(events))
        if self._state == "running":
            raise RuntimeError("a motion is already running")
        self._path = path
        self._end = self.clock.now() + self.seconds_per_row * len(path)
        self._state = "running"
        self._reason = ""

    def poll(self) -> MotionStub:
        if self._state == "running":
            if self.fail_with is not None:
                self._state, self._reason, self.fail_with = "failed", self.fail_with, None
            elif self.clock.now() >= self._end:
                self._state = "done"
                self._q = self._path[-1].copy()
        return MotionStub(self._state, self._reason)

    def next_deadline(self) -> float | None:
        return self._end if self._state == "running" else None

    def stop(self) -> None:
        self._call("stop")
        if self._state == "running":
            self._state, self._reason = "failed", "stopped"

    def close(self) -> None:
        self._call("close")


class MockArduino(_Recording):
    """The I/O board: relays and valves as lists; ``status()`` reports them; ``all_off()`` clears them."""

    def __init__(self, n_valves: int = 6, n_relays: int = 2):
        super().__init__()
        self.relays = [False] * n_relays
        self.valves = [False] * n_valves

    def set_relay(self, channel: int, on: bool) -> None:
        self._call("set_relay", channel, on)
        self.relays[channel] = bool(on)

    def open_valve(self, channel: int, ms: int) -> None:
        self._call("open_valve", channel, ms)
        self.valves[channel] = ms > 0

    def close_valve(self, channel: int) -> None:
        self._call("close_valve", channel)
        self.valves[channel] = False

    def all_off(self) -> None:
        self._call("all_off")
        self.relays = [False] * len(self.relays)
        self.valves = [False] * len(self.valves)

    def status(self) -> dict:
        return {"relays": list(self.relays), "valves": list(self.valves)}

    def close(self) -> None:
        self._call("close")


class MockRelay(_Recording):
    """A relay switch on a ``MockArduino`` channel."""

    def __init__(self, name: str, channel: int, arduino: MockArduino):
        super().__init__()
        self.name, self.channel, self.arduino = name, channel, arduino
        self.state: bool | None = None
        self.fail = False

    def set(self, on: bool) -> None:
        self._call("set", on)
        if not self.fail:
            self.arduino.set_relay(self.channel, on)
        self.state = bool(on)

    def confirmed(self) -> bool:
        return self.arduino.status()["relays"][self.channel]


class MockDispenser(_Recording):
    """A dispenser delivering at ``flow_ml_per_s`` of clock time; ``error`` makes ``start`` raise it."""

    def __init__(self, clock, name: str = "", flow_ml_per_s: float = 1.0, fill_ml: float = 500.0):
        super().__init__()
        self.clock, self.name, self.flow = clock, name, flow_ml_per_s
        self.fill_ml = fill_ml
        self.last_volume_ml = 0.0
        self.error: Exception | None = None
        self._end: float | None = None
        self._volume = 0.0
        self._t0 = 0.0

    @property
    def busy(self) -> bool:
        return self._end is not None

    def start(self, volume_ml: float) -> None:
        self._call("start", volume_ml)
        if self.error is not None:
            raise self.error
        self._t0 = self.clock.now()
        self._volume = float(volume_ml)
        self._end = self._t0 + volume_ml / self.flow

    def poll(self) -> bool:
        if self._end is None:
            return True
        if self.clock.now() < self._end:
            return False
        self._finish(self._volume)
        return True

    def cancel(self) -> float:
        self._call("cancel")
        if self._end is None:
            return 0.0
        self._finish(min(self._volume, (self.clock.now() - self._t0) * self.flow))
        return self.last_volume_ml

    def _finish(self, ml: float) -> None:
        self.last_volume_ml = ml
        self.fill_ml -= ml
        self._end = None

    def next_deadline(self) -> float | None:
        return self._end


class MockProbe(_Recording):
    """A probe answering ``latency_s`` after a request with ``values`` (a float, a list consumed in order,
    or a function of clock time). ``fail`` (a count or True) makes the next readings raise ProbeError;
    ``drop`` is a set of reading numbers (0, 1, ...) that raise it."""

    def __init__(self, clock, values, unit: str = "pH", latency_s: float = 1.0):
        super().__init__()
        self.clock, self.values, self.unit, self.latency_s = clock, values, unit, latency_s
        self.fail: int | bool = 0
        self.drop: set[int] = set()
        self.readings = 0
        self._due: float | None = None

    def _value(self) -> float:
        v = self.values
        if callable(v):
            return float(v(self.clock.now()))
        if isinstance(v, list):
            return float(v.pop(0) if len(v) > 1 else v[0])
        return float(v)

    def request(self) -> None:
        self._call("request")
        self._due = self.clock.now() + self.latency_s

    def poll(self) -> Reading | None:
        if self._due is None or self.clock.now() < self._due:
            return None
        self._due = None
        n = self.readings
        self.readings += 1
        if self.fail or n in self.drop:
            if self.fail and self.fail is not True:
                self.fail -= 1
            raise ProbeError("mock probe: no reading")
        return Reading(self._value(), self.unit, self.clock.now())

    def cancel(self) -> None:
        self._call("cancel")
        self._due = None

    def next_deadline(self) -> float | None:
        return self._due


class MockCamera(_Recording):
    """A camera returning ``frame(t)`` (a BGR image), default a flat grey 64x48 frame."""

    def __init__(self, clock, frame: Callable[[float], np.ndarray] | None = None):
        super().__init__()
        self.clock = clock
        self.frame = frame or (lambda t: np.full((48, 64, 3), 128, dtype=np.uint8))
        self.fail = False

    def capture(self) -> np.ndarray:
        self._call("capture")
        if self.fail:
            from bt_lab.drivers.camera import CameraError

            raise CameraError("mock camera failed")
        return self.frame(self.clock.now())


class MockSkill(_Recording):
    """A skill whose ``plan`` returns ``plan`` (a ``bt_lab.robot.Plan``) or a default one-row success."""

    def __init__(self, name: str, objects=("object",), plan=None):
        super().__init__()
        self.name = name
        self.object_order = list(objects)
        self._plan = plan

    def plan(self, robot, q_start, new_objects):
        from bt_lab.robot import Plan

        self._call("plan", {k: np.asarray(v).round(6).tolist() for k, v in new_objects.items()})
        if self._plan is not None:
            return self._plan
        q = np.asarray(q_start, dtype=float)
        return Plan(True, np.stack([q, q]), iterations=1, message="mock plan")


class MockSkillLibrary(dict):
    """A mapping of skill names to ``MockSkill``s that also answers ``names()``."""

    def names(self) -> list[str]:
        return sorted(self)


def mock_bench(lab=None, clock=None) -> Bench:
    """A ``Bench`` with a mock for every device the lab file names (default: devices/sim_lab.yaml)."""
    from bt_lab.clock import SimulatedClock
    from bt_lab.config.lab import default_lab_path, load_lab

    lab = lab or load_lab(default_lab_path())
    clock = clock or SimulatedClock()
    arduino = MockArduino(n_relays=max([r.channel for r in lab.relays.values()] + [1]) + 1)
    bench = Bench(lab=lab, clock=clock, robot=MockRobot(clock), arduino=arduino)
    for reagent in lab.dispensers:
        bench.dispensers[reagent] = MockDispenser(clock, name=reagent)
    for name, relay in lab.relays.items():
        bench.relays[name] = MockRelay(name, relay.channel, arduino)
    for name, probe in lab.probes.items():
        bench.probes[name] = MockProbe(clock, 7.0 if probe.kind == "ph" else 22.0,
                                       unit="pH" if probe.kind == "ph" else "degC")
    bench.camera = MockCamera(clock)
    bench.vials = {name: tuple(v.click) for name, v in lab.vials.items()}
    return bench
