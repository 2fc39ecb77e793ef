"""Mock devices and a mock robot for unit tests of leaves and protocols.

Each mock implements the same interface as the real driver (and the simulated one), records every call
in ``calls`` as ``(method, args...)``, and reads time from the injected clock, so a test can jump the
clock and see a dispense finish or a probe answer. ``mock_bench(lab)`` makes a ``Bench`` with a mock for
every device the lab file names, over a ``MockChemistry``: the probes read and the camera shows the
simulated lab's own models (``bt_lab.sim.chemistry``) fed by what the mock dispensers delivered and the
mock relays switched, so the shipped syntheses run on mocks as they do on the simulated bench.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from bt_lab.drivers.bench import Bench
from bt_lab.drivers.probes.base import ProbeError, Reading

__all__ = [
    "MockRobot",
    "MockDispenser",
    "MockArduino",
    "MockRelay",
    "MockProbe",
    "MockCamera",
    "MockSkill",
    "MockSkillLibrary",
    "MockBench",
    "MockChemistry",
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
        self._path: np.ndarray | None = None
        self._end: float | None = None
        self._state = "idle"
        self._reason = ""
        self.expected_grasp_m: float | None = None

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
                assert self._path is not None, "start() gave the path"
                self._state = "done"
                self._q = self._path[-1].copy()
        return MotionStub(self._state, self._reason)

    def next_deadline(self) -> float | None:
        return self._end if self._state == "running" else None

    def expect_grasp(self, width_m: float | None) -> None:
        """The grasp width the next motion's close should end at (kept in ``expected_grasp_m``; a mock
        hand never misses)."""
        self.expected_grasp_m = width_m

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
    """A relay switch on a ``MockArduino`` channel. ``listener(name, on)`` (a ``MockChemistry``'s
    ``relay``) hears every switch the board made (not the ones ``fail`` swallowed)."""

    def __init__(self, name: str, channel: int, arduino: MockArduino,
                 listener: Callable[[str, bool], None] | None = None):
        super().__init__()
        self.name, self.channel, self.arduino = name, channel, arduino
        self.listener = listener
        self.state: bool | None = None
        self.fail = False

    def set(self, on: bool) -> None:
        self._call("set", on)
        if not self.fail:
            self.arduino.set_relay(self.channel, on)
            if self.listener is not None:
                self.listener(self.name, bool(on))
        self.state = bool(on)

    def confirmed(self) -> bool:
        return self.arduino.status()["relays"][self.channel]


class MockDispenser(_Recording):
    """A dispenser delivering at ``flow_ml_per_s`` of clock time; ``error`` makes ``start`` raise it.
    ``listener(name, volume_ml)`` (a ``MockChemistry``'s ``delivered``) hears every volume delivered."""

    def __init__(self, clock, name: str = "", flow_ml_per_s: float = 1.0, fill_ml: float = 500.0,
                 listener: Callable[[str, float], None] | None = None):
        super().__init__()
        self.clock, self.name, self.flow = clock, name, flow_ml_per_s
        self.on_valve: Callable[..., None] | None = None  # a mock has no valve to tell of
        self.listener = listener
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
        if self.listener is not None and ml > 0:
            self.listener(self.name, ml)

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
    """A camera returning ``frame(t)`` (a BGR image), default a flat grey ``width`` x ``height`` frame.
    ``mock_bench`` gives it ``MockChemistry.frame``: the simulated lab's rendered vial, coloured as the
    chemistry says, at the lab camera's size."""

    def __init__(self, clock, frame: Callable[[float], np.ndarray] | None = None, width: int = 640,
                 height: int = 480):
        super().__init__()
        self.clock = clock
        self.width, self.height = int(width), int(height)
        self.frame = frame or (lambda t: np.full((self.height, self.width, 3), 128, dtype=np.uint8))
        self.fail = False

    def capture(self) -> np.ndarray:
        self._call("capture")
        if self.fail:
            from bt_lab.drivers.cameras.base import CameraError

            raise CameraError("mock camera failed")
        return self.frame(self.clock.now())


class MockSkill(_Recording):
    """A skill whose ``plan`` returns ``plan`` (a ``bt_lab.robot.Plan``) or a default one-row success.
    ``listener(name, new_objects)`` (a ``MockChemistry``'s ``skill_planned``) hears every plan asked for."""

    def __init__(self, name: str, objects=("object",), plan=None,
                 listener: Callable[[str, dict], None] | None = None):
        super().__init__()
        self.name = name
        self.object_order = list(objects)
        self._plan = plan
        self.listener = listener

    def plan(self, robot, q_start, new_objects):
        from bt_lab.robot import Plan

        self._call("plan", {k: np.asarray(v).round(6).tolist() for k, v in new_objects.items()})
        if self.listener is not None:
            self.listener(self.name, new_objects)
        if self._plan is not None:
            return self._plan
        q = np.asarray(q_start, dtype=float)
        return Plan(True, np.stack([q, q]), iterations=1, message="mock plan")


class MockSkillLibrary(dict):
    """A mapping of skill names to ``MockSkill``s that also answers ``names()``."""

    def names(self) -> list[str]:
        return sorted(self)


class MockChemistry:
    """The chemistry behind a mock bench: the simulated lab's models (``bt_lab.sim.chemistry``), fed by the
    mock dispensers' deliveries and the mock relays, without the simulated world's geometry.

    A mock bench has no arm that carries anything, so where liquid goes is decided by its reagent
    (names as the simulated world reads them, case does not matter; docs/testing.md):

    - **the flask** (the probes' vessel) gets every ``FeSO4`` and ``NaOH`` delivered: its pH is the
      ``TitrationModel`` of the FeSO4 there titrated with the NaOH there (the lab's concentrations), or
      ``ph_curve(naoh_ml)`` when a test scripts one; water (pH 7.0) before anything arrived;
    - its temperature is a ``HeatingMantle`` (empty flask 582 J/K, plus the liquid) switched by the relay
      named ``heater``;
    - **gold vials**: ``KAuCl4`` and ``T-80`` go into the vial being filled; a reagent arriving again at a
      vial that holds both starts the next vial. The n-th vial filled is the lab's n-th vial (in the lab
      file's order); it reacts (``GoldReduction`` with its ``GoldMix``, at room temperature) once it holds
      both, and is stirred while the relay ``stir_plate`` is on if that lab vial has a stir bar;
    - **the camera** shows ``in_view``: the vial whose place (``<vial>_stand``, ...) the ``view`` skill was
      last planned for (``make_context`` wires the mock skills), else the vial filled last; rendered as the
      simulated camera does at the lab camera's size, so the lab's click points fall on the liquid.
    """

    def __init__(self, lab, clock, ph_curve: Callable[[float], float] | None = None, seed: int = 0):
        from bt_lab.sim.camera import SimulatedCamera, VialView
        from bt_lab.sim.chemistry import HeatingMantle
        from bt_lab.sim.world import EMPTY_FLASK_J_PER_K, ROOM_TEMPERATURE_C

        self.lab, self.clock = lab, clock
        self.ph_curve = ph_curve
        self.added_ml: dict[str, float] = {}
        self.mantle = HeatingMantle(clock, room_temperature_c=ROOM_TEMPERATURE_C,
                                    heat_capacity_j_per_k=EMPTY_FLASK_J_PER_K)
        self.room_temperature_c = ROOM_TEMPERATURE_C
        self.relays_on: dict[str, bool] = {}
        self.vials: dict[str, dict] = {}  # vial name -> {"contents": {reagent: mL}, "gold": GoldReduction}
        self.in_view: str | None = None
        self._concentration_m = {r.strip().lower(): d.concentration_mm / 1000.0
                                 for r, d in lab.dispensers.items() if d.concentration_mm}
        width, height = (lab.camera.width, lab.camera.height) if lab.camera is not None else (640, 480)
        self._renderer = SimulatedCamera(lambda t: self.colour_lab(), clock, view=VialView(), width=width,
                                         height=height, seed=seed, clutter_seed=seed)

    # -- inputs

    def delivered(self, reagent: str, volume_ml: float) -> None:
        key = reagent.strip().lower()
        self.added_ml[key] = self.added_ml.get(key, 0.0) + float(volume_ml)
        if key in ("feso4", "naoh"):
            self.mantle.add_liquid(volume_ml)
        elif key in ("kaucl4", "t-80"):
            self._fill_vial(key, float(volume_ml))

    def relay(self, name: str, on: bool) -> None:
        self.relays_on[name] = bool(on)
        if name == "heater":
            self.mantle.set_relay(on)
        for vial, state in self.vials.items():
            if state["gold"] is not None:
                state["gold"].set_stirred(self._stirred(vial))

    def skill_planned(self, skill: str, new_objects: dict) -> None:
        """A ``view`` skill was planned for a pose: the lab vial one of whose places (``<vial>_*``, or the
        vial's own object) stands there is in view from now on."""
        if skill != "view":
            return
        for pose in new_objects.values():
            where = np.asarray(pose, dtype=float)[:3, 3]
            for vial in self.lab.vials:
                for name, obj in self.lab.objects.items():
                    if (name == vial or name.startswith(vial + "_")) and \
                            float(np.linalg.norm(np.asarray(obj.pose)[:3, 3] - where)) < 1e-6:
                        self.in_view = vial
                        return

    # -- what the probes and the camera read

    def ph(self) -> float:
        naoh = self.added_ml.get("naoh", 0.0)
        if self.ph_curve is not None:
            return float(self.ph_curve(naoh))
        iron = self.added_ml.get("feso4", 0.0)
        if iron > 0:
            from bt_lab.sim.chemistry import TitrationModel

            return TitrationModel(iron_volume_ml=iron, iron_concentration_m=self._concentration_m.get("feso4", 0.45),
                                  base_concentration_m=self._concentration_m.get("naoh", 0.45)).ph(naoh)
        return 14.0 + float(np.log10(self._concentration_m.get("naoh", 0.45))) if naoh > 0 else 7.0

    def temperature_c(self) -> float:
        return self.mantle.temperature_c()

    def colour_lab(self, vial: str | None = None) -> tuple:
        """The colour (CIELAB) of ``vial`` (default ``in_view``, else the vial filled last) now."""
        from bt_lab.sim.world import mixture_lab

        name = vial or self.in_view or (list(self.vials)[-1] if self.vials else None)
        state = self.vials.get(name) if name is not None else None
        if state is None:
            return mixture_lab({})
        if state["gold"] is not None:
            return state["gold"].colour_lab()
        return mixture_lab(state["contents"])

    def frame(self, t: float | None = None) -> np.ndarray:
        """A camera frame of the vial in view (BGR, the lab camera's size)."""
        return self._renderer.capture()

    # -- gold vials

    def _stirred(self, vial: str) -> bool:
        spec = self.lab.vials.get(vial)
        return bool(spec is not None and spec.stir_bar and self.relays_on.get("stir_plate", False))

    def _fill_vial(self, key: str, ml: float) -> None:
        from bt_lab.sim.chemistry import REFERENCE_KAUCL4_MM, GoldMix, GoldReduction
        from bt_lab.sim.world import ROOM_TEMPERATURE_C

        current = list(self.vials)[-1] if self.vials else None
        if current is None or (key in self.vials[current]["contents"] and len(self.vials[current]["contents"]) == 2):
            names = list(self.lab.vials) or ["vial"]
            n = len(self.vials)
            current = names[n] if n < len(names) else f"vial {n + 1}"
            self.vials[current] = {"contents": {}, "gold": None}
        state = self.vials[current]
        state["contents"][key] = state["contents"].get(key, 0.0) + ml
        contents = state["contents"]
        if "kaucl4" in contents and "t-80" in contents:
            mix = GoldMix(kaucl4_ml=contents["kaucl4"], t80_ml=contents["t-80"],
                          kaucl4_mm=1000.0 * self._concentration_m.get("kaucl4", REFERENCE_KAUCL4_MM / 1000.0))
            if state["gold"] is None:
                state["gold"] = GoldReduction(self.clock, stirred=self._stirred(current), mix=mix,
                                              temperature_c=ROOM_TEMPERATURE_C)
            else:
                state["gold"].set_mix(mix)


@dataclass
class MockBench(Bench):
    """The ``Bench`` ``mock_bench`` makes: a bench of mocks and the ``MockChemistry`` behind them."""

    chemistry: Any = None


def mock_bench(lab=None, clock=None, *, ph_curve: Callable[[float], float] | None = None) -> MockBench:
    """A ``Bench`` with a mock for every device the lab file names (default: devices/sim_lab.yaml), over a
    ``MockChemistry`` (``bench.chemistry``; ``ph_curve(naoh_ml)`` scripts the pH instead of the titration
    model). Give a probe ``values`` or the camera a ``frame`` to script them instead."""
    from bt_lab.clock import SimulatedClock
    from bt_lab.config.lab import default_lab_path, load_lab

    lab = lab or load_lab(default_lab_path())
    clock = clock or SimulatedClock()
    chemistry = MockChemistry(lab, clock, ph_curve=ph_curve)
    arduino = MockArduino(n_relays=max([r.channel for r in lab.relays.values()] + [1]) + 1)
    bench = MockBench(lab=lab, clock=clock, robot=MockRobot(clock), arduino=arduino, chemistry=chemistry)
    for reagent in lab.dispensers:
        bench.dispensers[reagent] = MockDispenser(clock, name=reagent, listener=chemistry.delivered)
    for name, relay in lab.relays.items():
        bench.relays[name] = MockRelay(name, relay.channel, arduino, listener=chemistry.relay)
    for name, probe in lab.probes.items():
        if probe.kind == "ph":
            bench.probes[name] = MockProbe(clock, lambda t: chemistry.ph(), unit="pH")
        else:
            bench.probes[name] = MockProbe(clock, lambda t: chemistry.temperature_c(), unit="degC")
    width, height = (lab.camera.width, lab.camera.height) if lab.camera is not None else (640, 480)
    bench.camera = MockCamera(clock, chemistry.frame, width=width, height=height)
    bench.vials = {name: tuple(v.click) for name, v in lab.vials.items()}
    return bench
