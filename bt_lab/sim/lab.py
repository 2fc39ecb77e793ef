"""The simulated lab: a ``Bench`` built from a lab file whose devices are simulated, reached through the
same drivers as the real bench.

``simulated_bench(lab, clock)`` starts the firmware emulator (``bt_lab.sim.arduino.ArduinoEmulator``) on
a real pseudo-terminal and connects the real ``Arduino`` driver to it over pyserial; the dispensers are
real ``Dispenser`` objects on that driver, the relays real ``RelaySwitch`` es. Behind the emulator's valve
and relay events sit a ``GravityReservoir`` per dispenser (true flow a little off the calibration) and
the world (``bt_lab.sim.world.SimWorld``): it carries what the arm holds, sends each dispense into the
container under the spout, pours, and runs the chemistry the probes and the camera see.

Every device is simulated whatever driver the lab file names: the probes are ``SimulatedPhProbe`` /
``SimulatedTemperatureProbe`` reading the vessel the lab file dips them in, the camera a
``SimulatedCamera`` showing the vial in front of it (``WorldCamera``), the arm a ``SimulatedRobot`` the
world follows (``WorldArm``).

``simulated_bench`` returns a ``SimBench``: the ``Bench`` with the sim-only parts, typed: ``world`` (the
``SimWorld``) and ``faults``. Code that wants them asks ``isinstance(bench, SimBench)``.

Faults (``bench.faults``, zero-argument callables, for ``bt-lab run --fault NAME@TIME``):

- ``serial-disconnect``: the board loses power and its pty closes; every output goes off and the driver
  raises ``ArduinoDisconnected`` from then on.
- ``ph-dropout``: the pH probes give no reading (``ProbeError``) for ``ph_dropout_s`` clock seconds (or the
  duration it is given: ``ph-dropout@20min+5min``).
- ``camera-fail``: ``capture()`` raises ``CameraError`` until ``bench.camera.repair()``, or, given a
  duration (``camera-fail@10min+2min``), for that many clock seconds: then a retry can succeed.
- ``robot-stop``: a reflex: a running motion fails "robot-stop", the arm holds and recovers at once.
- ``missed-grasp``: the arm's next "close" closes on nothing (beside the thing); the pick fails with
  "missed grasp: width 0.0 mm, expected V mm".

Persistence (``bt_lab.sim.persistence``): ``persist_to(bench.world, path)`` keeps a snapshot of the world
(and of the arm and the reservoirs) in ``path`` after every change; on a new bench
``restore_from_file(bench.world, path)`` takes it up again. ``WorldArm`` reports its joints to the world on every
poll of a motion and at its end; ``WorldArm.set_state`` puts the simulated arm at rest where it was.

``bench.close()`` makes the bench safe, closes the driver (its heartbeat thread) and powers the emulator
off (its thread and pty).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from bt_lab.drivers.arduino import Arduino
from bt_lab.drivers.bench import Bench, DispenserLike, Relay, RelaySwitch
from bt_lab.drivers.cameras.base import Camera, CameraError
from bt_lab.drivers.dispenser import Dispenser
from bt_lab.robot.backends.sim import SimulatedRobot
from bt_lab.robot.panda import Panda
from bt_lab.robot.timelaw import TrajectoryError, motion_parts
from bt_lab.sim.arduino import ArduinoEmulator
from bt_lab.sim.camera import SimulatedCamera, VialView
from bt_lab.sim.probes import SimulatedPhProbe, SimulatedProbe, SimulatedTemperatureProbe
from bt_lab.sim.reservoir import GravityReservoir
from bt_lab.sim.world import SimWorld, Spill

if TYPE_CHECKING:
    from bt_lab.sim.franky_arm import FrankyWorldArm

__all__ = ["simulated_bench", "SimBench", "WorldArm", "WorldCamera", "FAULTS", "WINDOWED_FAULTS"]

log = logging.getLogger(__name__)

FAULTS = ("serial-disconnect", "ph-dropout", "camera-fail", "robot-stop", "missed-grasp")
#: the faults that take a duration (``bench.faults[name](duration_s)``; ``--fault NAME@TIME+DURATION``)
WINDOWED_FAULTS = ("camera-fail", "ph-dropout")
MAX_CHANNELS = 8  # the emulator's (and the shield's) limit per kind


@dataclass
class SimBench(Bench):
    """A simulated lab's bench: the ``Bench`` and what only a simulation has, ``world`` (the
    ``SimWorld`` behind every device) and ``faults`` (a fault's name -> a callable that injects it)."""

    world: SimWorld = field(kw_only=True)
    faults: dict[str, Callable[[], None]] = field(default_factory=dict, kw_only=True)

    def spills(self) -> Sequence[Spill]:
        """The world's spills: an overflow, liquid with nothing under a spout or a lip."""
        return self.world.spills


class WorldArm(SimulatedRobot):
    """The simulated Panda, followed by the world: a ``SimulatedRobot`` that, on every ``poll()`` and
    gripper action, tells ``world`` where the tool has been (``SimWorld.arm_moved``, every row of the
    joint path while something is held) and what the gripper did (``SimWorld.gripper``). Between two
    polls the world sees the rows the arm passed, so a pour is seen even when the clock jumps over it.
    ``q()`` and ``next_deadline()`` alone do not move what is held; ``poll()`` does."""

    def __init__(self, robot: Panda, clock, world: SimWorld, **options):
        super().__init__(robot, clock, **options)
        self.world = world
        self.miss_next_grasp = False  # the missed-grasp fault: the next close finds nothing
        self._path: np.ndarray | None = None
        self._events: list[tuple[int, str]] = []
        self._next_event = 0
        self._swept = 0.0
        self._was_running = False
        self.on_gripper(self._gripper_done)
        world.tool_pose_now = self.tool_pose
        world.arm = self
        world.arm_state(self._q_hold, self._width_hold)

    def tool_pose(self) -> np.ndarray:
        """base_T_tool now (4x4, m)."""
        return self.robot.fk(self.q())

    def start(self, plan_or_joint_path, events=()) -> None:
        before = (self._path, self._events, self._next_event, self._swept)
        try:
            path, parts = motion_parts(plan_or_joint_path, events)
            self._path, self._events = np.atleast_2d(np.asarray(path, dtype=float)), list(parts)
        except (TrajectoryError, TypeError, ValueError):
            self._path = None  # the backend refuses it below, with its own message
        self._next_event, self._swept = 0, 0.0
        try:
            super().start(plan_or_joint_path, events)
        except Exception:
            self._path, self._events, self._next_event, self._swept = before
            raise

    def poll(self):
        status = super().poll()
        self._sweep(status.row)
        running = status.running
        if running or self._was_running:  # a motion's end (done or failed) is saved at once
            if running:  # read where the arm is without advancing it (that could fire gripper events)
                q, width, _ = self._pose_at(self.clock.now())
            else:
                q, width = self._q_hold, self._width_hold
            self.world.arm_state(q, width, force=not running)
        self._was_running = running
        return status

    def stop(self) -> None:
        super().stop()
        self.poll()

    def inject_stop(self, reason: str = "robot-stop", auto_recover: bool = True) -> None:
        super().inject_stop(reason, auto_recover)
        self.poll()

    def set_state(self, q, gripper_width=None) -> None:
        """Simulator only: the arm at rest at ``q`` (rad) with ``gripper_width`` (m); see
        ``SimulatedRobot.set_state``. The world is told; what it holds is not moved (a restored world
        already has it where the saved one had it)."""
        super().set_state(q, gripper_width)
        self._path, self._events, self._next_event, self._swept = None, [], 0, 0.0
        self._was_running = False
        self.world.arm_state(self._q_hold, self._width_hold)

    # -- following -------------------------------------------------------------------------------

    def _q_at(self, row: float) -> np.ndarray:
        path = self._path
        assert path is not None, "a motion is being followed"
        k = min(int(math.floor(row)), len(path) - 1)
        frac = row - k
        if k >= len(path) - 1 or frac <= 0.0:
            return path[k]
        return path[k] + frac * (path[k + 1] - path[k])

    def _sweep(self, row: float) -> None:
        if self._path is None:
            return
        row = min(max(float(row), 0.0), len(self._path) - 1.0)
        if row <= self._swept:
            return
        if self.world.follows_every_row:
            for r in range(int(math.floor(self._swept)) + 1, int(math.floor(row)) + 1):
                self.world.arm_moved(self.robot.fk(self._path[r]))
            self.world.arm_moved(self.robot.fk(self._q_at(row)))
        self._swept = row

    def _gripper_done(self, action: str, q: np.ndarray, time_s: float) -> None:
        if self._path is not None and self._next_event < len(self._events):
            row, _ = self._events[self._next_event]
            self._next_event += 1
            self._sweep(row)
        self.world.arm_state(q, self._width_after(action))
        if action == "close" and self.miss_next_grasp:  # the fault: the fingers close beside the thing
            self.miss_next_grasp = False
            self.world.note("grasp_missed", fault="missed-grasp")
            return
        self.world.gripper(action, self.robot.fk(q), time_s)

    def _closed_on(self) -> float:
        """The true opening of the fingers after a close: the held thing's grasp width, 0 for nothing."""
        return grasp_width_held(self.world, self.closed_width)


def grasp_width_held(world: SimWorld, nothing_m: float = 0.0) -> float:
    """How far apart the fingers stop on what ``world`` says is held: its labware grasp width (or its
    diameter), ``nothing_m`` when nothing is held."""
    name = world.held
    if name is None:
        return float(nothing_m)
    item = world.lab.labware.get(name)
    if item is not None and item.grasp_width_m:
        return float(item.grasp_width_m)
    thing = world.things.get(name)
    return float((thing.vessel.diameter_m if thing is not None else 0.0) or 0.03)


class WorldCamera(Camera):
    """The wrist camera of the simulated lab: renders (``SimulatedCamera``) the lab vial nearest the
    camera's view point for the arm's pose now, coloured as its contents are, or an empty bench.
    ``fail()`` makes every capture raise ``CameraError`` until ``repair()``; ``fail(duration_s)`` for that
    many clock seconds only. ``last_subject`` names the vial in the last image (None: none)."""

    width: int  # the renderer's frame size
    height: int

    def __init__(self, world: SimWorld, renderer: SimulatedCamera, name: str = "camera"):
        self.world = world
        self.renderer = renderer
        self.name = name
        self.width, self.height = renderer.width, renderer.height
        self.failing = False
        self.failing_until: float | None = None  # the clock time a windowed failure ends
        self.last_subject: str | None = None
        self._view = renderer.view
        self._closed = False

    @property
    def settings(self) -> dict:
        return {"name": self.name, **self.renderer.settings, "brightness_drift": self.brightness_drift}

    def fail(self, duration_s: float | None = None) -> None:
        if duration_s is None:
            self.failing = True
        else:
            self.failing_until = self.world.clock.now() + float(duration_s)

    def repair(self) -> None:
        self.failing = False
        self.failing_until = None

    def capture(self) -> np.ndarray:
        if self._closed:
            raise CameraError(f"simulated camera {self.name!r}: closed")
        if self.failing or (self.failing_until is not None and self.world.clock.now() < self.failing_until):
            raise CameraError(f"simulated camera {self.name!r}: no frame (the camera stopped streaming)")
        pose = self.world.tool_pose_now() if self.world.tool_pose_now is not None else None
        subject = self.world.in_view(pose) if pose is not None else None
        self.last_subject = subject
        if subject is None:  # nothing before the lens: draw the vial far outside the frame
            self.renderer.show((97.0, 0.0, 2.0), self._view.moved(centre_x=-10.0 * self.width))
        else:
            self.renderer.show(self.world.colour_lab(subject),
                               self._view.moved(fill_fraction=self.world.fill_fraction(subject)))
        return self.renderer.capture()

    def close(self) -> None:
        self._closed = True
        self.renderer.close()


def _valve_closes_at(emulator: ArduinoEmulator, channel: int) -> float | None:
    """Clock time at which the firmware closes valve ``channel`` by itself (the end of its timed opening),
    or None if it cannot be told. Called from the emulator's own thread, in its change callback, where
    the core's state is the one just reported; the emulator has no public accessor for it."""
    try:
        core = emulator._core
        if core is None:  # a board powered off has no openings
            return None
        now_ms = emulator._valve_ms()
        return emulator._t0 + emulator._unwrap(int(core.deadline(channel)), now_ms) / 1000.0
    except Exception:  # an emulator without these internals: the restore then closes it at the save
        return None


def _channels(lab) -> tuple[int, int]:
    valves = [d.valve for d in lab.dispensers.values()]
    relays = [r.channel for r in lab.relays.values()]
    n_valves = max([6] + [v + 1 for v in valves])
    n_relays = max([2] + [c + 1 for c in relays])
    if n_valves > MAX_CHANNELS or n_relays > MAX_CHANNELS:
        raise ValueError(f"{lab.path}: the simulated board has at most {MAX_CHANNELS} valves and "
                         f"{MAX_CHANNELS} relays; the lab uses valve {max(valves, default=0)} and relay "
                         f"channel {max(relays, default=0)}")
    return n_valves, n_relays


def simulated_bench(lab, clock, *, seed: int = 0, tcp: str | None = None, flow_error: float = 0.02,
                    ph_dropout_s: float = 120.0, core: str = "auto") -> Bench:
    """A ``Bench`` of simulated devices for ``lab`` (a ``bt_lab.config.lab.Lab``), on ``clock``.

    ``seed`` draws each reservoir's true flow within +-``flow_error`` (fraction) of its calibration, the
    probes' and the camera's noise; ``tcp`` overrides the lab's tool frame; ``ph_dropout_s`` is how long
    the ``ph-dropout`` fault lasts (clock seconds); ``core`` picks the emulator's firmware core ("auto",
    "compiled", "python"). The world is ``bench.world``; the emulator and the reservoirs are
    ``bench.world.emulator`` and ``bench.world.reservoirs``.
    """
    rng = np.random.default_rng(seed)
    world = SimWorld(lab, clock)
    n_valves, n_relays = _channels(lab)
    emulator = ArduinoEmulator(clock=clock, watchdog_s=lab.arduino.watchdog_s, n_valves=n_valves,
                               n_relays=n_relays, core=core)
    reservoirs: dict[str, GravityReservoir] = {}
    for reagent, d in lab.dispensers.items():
        reservoirs[reagent] = GravityReservoir.from_calibration(
            d.calibration.flow_ml_per_s, d.calibration.at_volume_ml, d.reservoir.volume_ml,
            flow_error=float(rng.uniform(-flow_error, flow_error)), capacity_ml=d.reservoir.capacity_ml,
            clock=clock)
    valve_reagent = {d.valve: reagent for reagent, d in lab.dispensers.items()}
    relay_name = {r.channel: name for name, r in lab.relays.items()}

    def on_change(kind: str, channel: int, on: bool, at: float) -> None:
        if kind == "valve" and channel in valve_reagent:
            reagent = valve_reagent[channel]
            reservoir = reservoirs[reagent]
            with world.lock:  # the reservoir and the world change together for a snapshot
                was_open = reservoir.is_open
                reservoir.valve_changed(on, at)
                if on and not was_open:
                    world.valve_opened(reagent, at, closes_at=_valve_closes_at(emulator, channel))
                elif not on and was_open:
                    world.delivered(reagent, reservoir.take_delivered(), at)
        elif kind == "relay" and channel in relay_name:
            world.relay_changed(relay_name[channel], on, at)

    emulator.on_change(on_change)
    world.emulator = emulator
    world.reservoirs = reservoirs
    closers = []
    try:
        port = emulator.start()
        closers.append(emulator.stop)
        arduino = Arduino(port, lab.arduino.baud, watchdog_s=lab.arduino.watchdog_s)
        closers.append(arduino.close)
        dispensers: dict[str, DispenserLike] = {
            reagent: Dispenser(arduino, d.valve, d.calibration, d.reservoir.volume_ml, clock=clock, name=reagent)
            for reagent, d in lab.dispensers.items()}
        relays: dict[str, Relay] = {name: RelaySwitch(name, r.channel, arduino) for name, r in lab.relays.items()}
        sim_probes: dict[str, SimulatedProbe] = {}
        for k, (name, p) in enumerate(lab.probes.items()):
            if p.kind == "ph":
                sim_probes[name] = SimulatedPhProbe(lambda v=p.vessel: world.ph(v), clock, seed=seed + 1 + k)
            else:
                sim_probes[name] = SimulatedTemperatureProbe(lambda v=p.vessel: world.temperature_c(v), clock,
                                                         seed=seed + 1 + k)
        camera = None
        if lab.camera is not None:
            renderer = SimulatedCamera(clock=clock, view=VialView(), width=lab.camera.width,
                                       height=lab.camera.height, seed=seed, clutter_seed=seed)
            camera = WorldCamera(world, renderer, lab.camera.name)
            camera.brightness_drift = renderer.brightness_drift = lab.camera.brightness_drift
        if lab.robot.backend == "franky":  # a real-protocol arm (a Franka, or franky-sim) in the simulated lab
            from bt_lab.sim.franky_arm import FrankyWorldArm

            robot: WorldArm | FrankyWorldArm = FrankyWorldArm(lab.robot.host, Panda(tcp or lab.robot.tcp), clock, world,
                                   model=lab.robot.model, realtime=lab.robot.realtime)
            closers.append(robot.close)
        else:
            robot = WorldArm(Panda(tcp or lab.robot.tcp), clock, world, model=lab.robot.model)
    except BaseException:
        for close in reversed(closers):
            try:
                close()
            except Exception:  # already failing; the first error is the one to report
                log.exception("cleaning up a half-built simulated bench")
        raise

    bench = SimBench(lab=lab, clock=clock, robot=robot, arduino=arduino, dispensers=dispensers, relays=relays,
                  probes=dict(sim_probes), camera=camera, vials={name: v.click for name, v in lab.vials.items()},
                  world=world)
    for close in closers:
        bench.on_close(close)
    if camera is not None:
        bench.on_close(camera.close)
    for probe in sim_probes.values():
        bench.on_close(probe.close)

    def serial_disconnect() -> None:
        world.note("fault", fault="serial-disconnect")
        emulator.stop()

    def ph_dropout(duration_s: float | None = None) -> None:
        world.ph_dropout(ph_dropout_s if duration_s is None else duration_s)

    def camera_fail(duration_s: float | None = None) -> None:
        if duration_s is None:
            world.note("fault", fault="camera-fail")
        else:
            world.note("fault", fault="camera-fail", duration_s=float(duration_s))
        if camera is not None:
            camera.fail(duration_s)

    def robot_stop() -> None:
        world.note("fault", fault="robot-stop")
        if isinstance(robot, WorldArm):  # the simulated arm; a franky arm's faults come from the robot
            robot.inject_stop("robot-stop")

    def missed_grasp() -> None:
        world.note("fault", fault="missed-grasp")
        if isinstance(robot, WorldArm):  # a franky arm has no such fault (it never had: nothing read it)
            robot.miss_next_grasp = True

    bench.faults.update({"serial-disconnect": serial_disconnect, "ph-dropout": ph_dropout,
                         "camera-fail": camera_fail, "robot-stop": robot_stop, "missed-grasp": missed_grasp})
    return bench
