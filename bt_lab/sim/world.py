"""The simulated world: where each container stands, what is in it, and the chemistry of its contents.

``SimWorld`` is the bookkeeping behind a simulated bench (``bt_lab.sim.lab.simulated_bench``). The
devices tell it what happens (the arm's tool pose and gripper actions, valve and relay changes from
the emulated Arduino); the simulated probes and the camera ask it what is true.

Conventions: poses are 4x4 base_T_thing in metres (robot base frame, z up); volumes in mL; times in
seconds of the injected clock; temperatures in degC. Vessel frames follow ``devices/demo_scene.yaml``:
a vial's, a beaker's or a lid's origin is the centre of its base, z up; the flask's origin is the centre
of its mouth; a dispenser's origin is its spout's outlet; ``stir_plate`` is the speed knob (origin on
the knob's axis at its top face, z along the axis).

What is what: the lab's labware
-------------------------------
- Each movable item of ``lab.labware`` (a vial, a beaker, a lid, a held box or cylinder) is a ``Thing``
  that starts at its pose, with its size and grasp height; a vessel (``capacity_ml``) is a container, a
  lid is not. The objects ``<thing>_*`` are the thing's places (``vial_a_stand``, ``lid_a_regrasp``,
  ``lid_a_on_vial``). A lab file without a ``labware`` section gets the items its object names imply
  (``bt_lab.config.labware.implied_labware``).
- A ``flask`` item is a fixed container, the pour target, in the heating mantle.
- The object ``stir_plate`` is the stir plate's knob. A vessel stands on the plate when its base is
  within 4 cm (horizontally) of an object ``stir_plate_top`` if the lab has one, else within
  ``STIR_PLATE_REACH_M`` (15 cm) of the knob.
- Reagents by their dispenser names: ``FeSO4`` and ``NaOH`` titrate, ``KAuCl4`` and ``T-80`` make gold
  (case does not matter).

What happens
------------
- **Grasp.** When the gripper closes, the movable thing (or the knob) whose grasp point is nearest the
  tool point, within ``GRASP_REACH_M``, is held: it keeps its pose relative to the tool from then on.
  The flask is clamped and never held.
- **Release.** When the gripper opens, the held thing stands at the nearest known place (any place of a
  movable thing, or ``stir_plate_top``) within ``PLACE_SNAP_M`` of its base, else where it was let go.
- **Dispense.** Liquid falls straight down from the outlet. It lands in the highest upright container
  (held ones first) whose mouth lies within ``SPOUT_REACH_M`` horizontally of the outlet, at most
  ``SPOUT_DROP_M`` below it (or up to 2 cm above: a spout inside a wide mouth). The receiver is chosen
  when the valve opens; the delivered volume (the reservoir's, i.e. the true flow) is added when it
  closes. With no receiver the liquid is spilled and a ``Spill`` recorded.
- **Pour.** When a held container tilts past 90 deg, its contents leave over the lowest point of its rim
  (the lip) into the container whose mouth lies within ``SPOUT_REACH_M`` horizontally below the lip;
  otherwise they are spilled.
- **Stir plate knob** (detected, not told): while the knob is held, the tool's rotation about the knob's
  axis turns it; a clockwise turn (seen from above) of at least 45 deg from off switches the stirrer on.
  ``knob_turned(on)`` sets the knob by hand (tests, or a runner that does not move the arm).
- **Chemistry.** The flask runs a ``TitrationFlask`` on the NaOH added after FeSO4, and a
  ``HeatingMantle`` driven by the relay named ``heater``. A container holding both KAuCl4 and T-80
  starts a ``GoldReduction`` at that time, with its ``GoldMix`` (the volumes in it, the lab's KAuCl4
  concentration), updated as more liquid arrives, at room temperature (docs/chemistry.md); it is stirred
  while the vessel has a stir bar, stands on the stir plate, the relay named ``stir_plate`` is on and the
  knob is on.

Persistence
-----------
A simulated world outlives a killed process as a physical one does: ``snapshot()`` is everything
physical as JSON (contents, poses, what is held, knob, spills, relays, open valves, the chemistry models'
integration state, the reservoirs' true fills, the arm's joints and gripper width), ``restore(state)``
puts it back, and ``persist_to(path)`` writes the snapshot atomically after every change, so that
``bt-lab resume`` can ``restore_from_file(path)``. See ``restore`` for what happens to the time the
process was dead.

The world is thread-safe: the emulated Arduino calls it from its own thread.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from bt_lab.clock import WallClock
from bt_lab.config.labware import VESSELS, Vessel
from bt_lab.config.located import ConfigError, Problem
from bt_lab.drivers.colour import lab_to_linear_rgb, linear_rgb_to_lab
from bt_lab.drivers.probes import ProbeError, ProbeNotInLiquid
from bt_lab.sim.chemistry import (GOLD_START_LAB, REFERENCE_KAUCL4_MM, GoldMix, GoldReduction, HeatingMantle,
                                TitrationFlask, TitrationModel)

__all__ = ["SimWorld", "Thing", "Spill", "WRIST_CAMERA_MOUNT", "VIEW_DISTANCE_M",
           "GRASP_REACH_M", "PLACE_SNAP_M", "SPOUT_REACH_M", "SPOUT_DROP_M", "STIR_PLATE_REACH_M",
           "SNAPSHOT_FORMAT", "PERSIST_MIN_INTERVAL_S"]

log = logging.getLogger(__name__)

#: ``format`` and ``version`` of ``SimWorld.snapshot()``.
SNAPSHOT_FORMAT, SNAPSHOT_VERSION = "bt-lab simulated world", 1
#: Wall seconds between two writes of the persisted state for changes that do not end an action
#: (the arm's rows while it moves); an action's end is always written at once.
PERSIST_MIN_INTERVAL_S = 0.2


# --------------------------------------------------------------------------------------------
# Geometry of the glassware and the hand: the lab's labware (bt_lab.config.labware), as in
# devices/demo_scene.yaml

#: The wrist camera's optical frame in the tool frame (z: optical axis), as in devices/demo_scene.yaml.
WRIST_CAMERA_MOUNT = np.array([[1.0, 0.0, 0.0, 0.060], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, -0.085],
                               [0.0, 0.0, 0.0, 1.0]])
#: How far along the optical axis the view skill holds the vial's middle (m).
VIEW_DISTANCE_M = 0.25
#: A vial is in view when its middle lies this close to the camera's view point (m).
IN_VIEW_M = 0.05

GRASP_REACH_M = 0.03       # the fingers hold what has its grasp point this close to the tool point
PLACE_SNAP_M = 0.05        # a released thing stands at a known place this close to its base
SPOUT_REACH_M = 0.05       # horizontal distance from a stream to a mouth that catches it
SPOUT_DROP_M = 0.40        # the farthest a stream falls into a mouth
SPOUT_ABOVE_M = 0.02       # a mouth may reach this far above the outlet (the spout inside it)
STIR_PLATE_REACH_M = 0.15  # without stir_plate_top: a vessel this close to the knob is on the plate
STIR_PLATE_TOP_M = 0.04
KNOB_ON_RAD = math.radians(45.0)
POUR_TILT_RAD = math.radians(90.0)
POUR_RESET_RAD = math.radians(60.0)
UPRIGHT_RAD = math.radians(45.0)
ROOM_TEMPERATURE_C = 22.0
#: Heat capacity of the empty flask, its clamp and the mantle's inner shell (J/K); liquid adds 4.18 J/(mL K).
EMPTY_FLASK_J_PER_K = 582.0

IRON, BASE, GOLD_SALT, REDUCER = "feso4", "naoh", "kaucl4", "t-80"
#: Colours (CIELAB) of the reagents that are not clear, as the camera shows them unmixed.
REAGENT_LAB = {GOLD_SALT: GOLD_START_LAB, IRON: (88.0, -7.0, 16.0)}
CLEAR_LAB = (97.0, -0.5, 2.0)


@dataclass(frozen=True)
class Spill:
    """Liquid that went nowhere: ``contents`` (mL by reagent) at clock time ``time_s``, from ``source``
    (a reagent's dispenser or a container), near ``position`` (m, base frame)."""

    time_s: float
    contents: dict
    source: str
    position: tuple
    reason: str


@dataclass(eq=False)
class Thing:
    """A thing on the bench. ``pose`` is base_T_thing; ``at`` the lab object it stands at (None while
    held or when it stands elsewhere); ``contents`` mL by reagent (None: not a container)."""

    name: str
    vessel: Vessel
    pose: np.ndarray
    movable: bool
    places: tuple = ()
    at: Optional[str] = None
    contents: Optional[dict] = None
    stir_bar: bool = False
    gold: Optional[GoldReduction] = None
    titration: Optional[TitrationFlask] = None
    mantle: Optional[HeatingMantle] = None
    gold_started_s: Optional[float] = None

    @property
    def is_container(self) -> bool:
        return self.contents is not None

    @property
    def volume_ml(self) -> float:
        return float(sum(self.contents.values())) if self.contents else 0.0

    def point(self, height: float) -> np.ndarray:
        """The point ``height`` m above the origin along the thing's z axis."""
        return self.pose[:3, 3] + height * self.pose[:3, 2]

    @property
    def grasp_point(self) -> np.ndarray:
        return self.point(self.vessel.grasp_height_m)

    @property
    def mouth(self) -> np.ndarray:
        return self.point(self.vessel.height_m)

    @property
    def middle(self) -> np.ndarray:
        return self.point(0.5 * self.vessel.height_m)

    @property
    def tilt_rad(self) -> float:
        """Angle between the thing's z axis and the vertical."""
        return math.acos(max(-1.0, min(1.0, float(self.pose[2, 2]))))


def _horizontal(a: np.ndarray, b: np.ndarray) -> float:
    return float(math.hypot(a[0] - b[0], a[1] - b[1]))


def _key(reagent: str) -> str:
    return reagent.strip().lower()


def mixture_lab(contents: dict) -> tuple:
    """Colour (CIELAB) of unreacted reagents mixed by volume: their absorbances add (Beer-Lambert)."""
    total = sum(contents.values())
    if total <= 0:
        return CLEAR_LAB
    absorbance = np.zeros(3)
    for reagent, ml in contents.items():
        lab = REAGENT_LAB.get(_key(reagent), CLEAR_LAB)
        transmittance = np.clip(lab_to_linear_rgb(np.asarray(lab, dtype=float)), 1e-4, 1.0)
        absorbance += (ml / total) * -np.log10(transmittance)
    lab = linear_rgb_to_lab(10.0 ** -absorbance)
    return (float(lab[0]), float(lab[1]), float(lab[2]))


# --------------------------------------------------------------------------------------------
# The world


class SimWorld:
    """Containers, their contents and chemistry, and what the hand holds. See the module docstring.

    Args:
        lab: the ``bt_lab.config.lab.Lab``.
        clock: ``now()`` in seconds (default: wall).

    Inputs (called by the simulated devices): ``arm_moved(tool_pose)``, ``gripper(action, tool_pose,
    time_s)``, ``valve_opened(reagent, at)``, ``delivered(reagent, volume_ml, at)``,
    ``relay_changed(name, on, at)``, ``knob_turned(on)``. Queries: ``things``, ``contents(name)``,
    ``pose(name)``, ``held``, ``ph(vessel)``, ``temperature_c(vessel)``, ``colour_lab(name)``,
    ``in_view(tool_pose)``, ``stirred(name)``, ``spills``, ``log``.
    """

    def __init__(self, lab, clock=None):
        self.lab = lab
        self.clock = clock if clock is not None else WallClock()
        self._lock = threading.RLock()
        self.things: dict[str, Thing] = {}
        self.spills: list[Spill] = []
        #: what happened, in order: dicts with "time_s", "event" and details
        self.log: list[dict] = []
        self.relays_on: dict[str, bool] = {name: False for name in lab.relays}
        self.knob_angle_rad = 0.0  # turn of the stir plate's knob from off; negative is clockwise
        self.held: Optional[str] = None  # name of the held thing, or "stir_plate" for the knob
        self._offset: Optional[np.ndarray] = None  # tool_T_thing of the held thing
        self._knob_tool_angle: Optional[float] = None
        self._knob_turn = 0.0
        self._pouring = False
        self._receivers: dict[str, Optional[str]] = {}  # reagent -> container chosen at valve opening
        self._tool: Optional[np.ndarray] = None
        self.tool_pose_now: Optional[Callable[[], np.ndarray]] = None  # set by the arm
        self._ph_dropout_until = -math.inf
        self._open_valves: dict[str, dict] = {}  # reagent -> {"opened_at_s", "closes_at_s"} while open
        #: the simulated hardware behind the bench (set by ``simulated_bench``)
        self.emulator = None
        self.reservoirs: dict = {}
        #: the simulated arm (a ``WorldArm`` sets itself here) and what it last reported: joint angles
        #: (rad) and gripper width (m); the arm reports them, the world never asks it from another thread
        self.arm = None
        self.arm_q: Optional[list] = None
        self.arm_gripper_width_m: Optional[float] = None
        self._persist_path: Optional[Path] = None
        self._persist_wall = -math.inf  # time.monotonic() of the last write
        self._persist_dirty = False
        self._restoring = False
        self.persist_writes = 0
        self.persist_min_interval_s = PERSIST_MIN_INTERVAL_S
        self.concentration_m = {_key(r): (d.concentration_mm / 1000.0 if d.concentration_mm else 0.45)
                                for r, d in lab.dispensers.items()}
        self._build()

    # -- building from the lab's names -----------------------------------------------------------

    def _build(self) -> None:
        lab = self.lab
        objects = lab.objects
        for name, item in lab.labware.items():
            if item.movable:
                places = tuple(n for n in objects if n.startswith(name + "_"))
                vial = lab.vials.get(name)
                self.things[name] = Thing(
                    name, item.vessel, np.array(item.pose), True, places, at=item.at,
                    contents={} if item.is_vessel else None,
                    stir_bar=bool(vial.stir_bar) if vial is not None else False)
            elif item.kind == "flask":
                flask = Thing(name, item.vessel, np.array(item.pose), False, (name,), at=item.at or name,
                              contents={})
                flask.mantle = HeatingMantle(self.clock, room_temperature_c=ROOM_TEMPERATURE_C,
                                             heat_capacity_j_per_k=EMPTY_FLASK_J_PER_K)
                self.things[name] = flask
        self._places = {n: lab.pose(n) for thing in self.things.values() if thing.movable
                        for n in thing.places}
        if "stir_plate_top" in objects:
            self._places["stir_plate_top"] = lab.pose("stir_plate_top")

    def note(self, event: str, time_s: Optional[float] = None, **fields) -> None:
        """Append ``event`` to ``log`` (at ``time_s``, default now)."""
        self.log.append({"time_s": self.clock.now() if time_s is None else float(time_s), "event": event,
                         **fields})

    # -- queries --------------------------------------------------------------------------------

    @property
    def lock(self):
        """The world's (re-entrant) lock: hold it to make several inputs one change (a reservoir's valve
        event and the world's) that no snapshot can see halfway."""
        return self._lock

    @property
    def containers(self) -> dict[str, Thing]:
        return {n: t for n, t in self.things.items() if t.is_container}

    def thing(self, name: str) -> Thing:
        try:
            return self.things[name]
        except KeyError:
            raise KeyError(f"nothing named {name!r} in the simulated world; it has: "
                           f"{', '.join(sorted(self.things))}") from None

    def contents(self, name: str) -> dict[str, float]:
        """mL by reagent in container ``name`` (a copy)."""
        with self._lock:
            thing = self.thing(name)
            return dict(thing.contents or {})

    def pose(self, name: str) -> np.ndarray:
        """base_T_thing now (a copy); a held thing follows the tool."""
        with self._lock:
            return self.thing(name).pose.copy()

    def at(self, name: str) -> Optional[str]:
        """The lab object thing ``name`` stands at (None while held or away from any known place)."""
        with self._lock:
            return self.thing(name).at

    def vessel_of(self, vessel: str) -> Thing:
        """The container a probe's ``vessel`` names: a container by name, or whatever stands at the lab
        object of that name now."""
        with self._lock:
            if vessel in self.things and self.things[vessel].is_container:
                return self.things[vessel]
            for thing in self.things.values():
                if thing.is_container and thing.at == vessel:
                    return thing
            raise ProbeError(f"no container is at '{vessel}' now")

    def ph(self, vessel: str) -> float:
        """The true pH in ``vessel``. Raises ``ProbeError`` when the vessel is empty (the probe is in air)
        or while a pH dropout fault lasts."""
        with self._lock:
            if self.clock.now() < self._ph_dropout_until:
                raise ProbeError("pH probe: no reading (BLE link dropout)")
            c = self.vessel_of(vessel)
            volume = c.volume_ml
            if volume <= 0:
                raise ProbeNotInLiquid(f"pH probe: the {c.name} is empty; the probe is not in liquid")
            if c.titration is not None:
                return float(c.titration.ph())
            base_ml = sum(ml for r, ml in c.contents.items() if _key(r) == BASE)
            if base_ml > 0:
                hydroxide = self.concentration_m.get(BASE, 0.45) * base_ml / volume
                return 14.0 + math.log10(hydroxide)
            return 7.0

    def temperature_c(self, vessel: str) -> float:
        """The true temperature in ``vessel``: the mantle's for the flask, the room's elsewhere."""
        with self._lock:
            c = self.vessel_of(vessel)
            return c.mantle.temperature_c() if c.mantle is not None else ROOM_TEMPERATURE_C

    def colour_lab(self, name: str) -> tuple:
        """The liquid's colour (CIELAB) in container ``name`` now."""
        with self._lock:
            c = self.thing(name)
            if c.gold is not None:
                return c.gold.colour_lab()
            return mixture_lab(c.contents or {})

    def stirred(self, name: str) -> bool:
        """Whether container ``name`` is being stirred now (see the module docstring)."""
        with self._lock:
            return self._stirred(self.thing(name))

    @property
    def knob_on(self) -> bool:
        return self.knob_angle_rad <= -KNOB_ON_RAD

    def in_view(self, tool_pose: np.ndarray) -> Optional[str]:
        """The lab vial whose middle is nearest the wrist camera's view point (``VIEW_DISTANCE_M`` along
        the optical axis) for ``tool_pose``, within ``IN_VIEW_M``; None for an empty scene."""
        camera = np.asarray(tool_pose) @ WRIST_CAMERA_MOUNT
        look = camera[:3, 3] + VIEW_DISTANCE_M * camera[:3, 2]
        with self._lock:
            best, best_d = None, IN_VIEW_M
            for name in self.lab.vials:
                thing = self.things.get(name)
                if thing is None:
                    continue
                d = float(np.linalg.norm(thing.middle - look))
                if d <= best_d:
                    best, best_d = name, d
            return best

    def fill_fraction(self, name: str) -> float:
        """Liquid height over vessel height (volume over capacity, for straight walls)."""
        with self._lock:
            c = self.thing(name)
            cap = c.vessel.capacity_ml
            return min(max(c.volume_ml / cap, 0.0), 0.92) if cap > 0 else 0.0

    # -- the arm -----------------------------------------------------------------------------------

    @property
    def follows_every_row(self) -> bool:
        """True while something is held: then every row of a motion matters (carrying, pouring, the knob)."""
        return self.held is not None

    def arm_moved(self, tool_pose: np.ndarray, time_s: Optional[float] = None) -> None:
        """The tool is at ``tool_pose`` (base_T_tool): move what is held, pour, turn the knob."""
        with self._lock:
            self._tool = np.array(tool_pose, dtype=float)
            if self.held is None:
                return
            if self.held == "stir_plate":
                self._follow_knob(self._tool)
                return
            thing = self.things[self.held]
            thing.pose = self._tool @ self._offset
            if not thing.is_container:
                return
            tilt = thing.tilt_rad
            if tilt >= POUR_TILT_RAD and not self._pouring:
                self._pouring = True
                self._pour(thing, time_s)
                self._changed(force=True)
                return
            elif tilt < POUR_RESET_RAD:
                self._pouring = False
            self._changed(force=False)

    def gripper(self, action: str, tool_pose: np.ndarray, time_s: Optional[float] = None) -> None:
        """The gripper finished ``action`` ("close" or "open") with the tool at ``tool_pose``."""
        t = self.clock.now() if time_s is None else float(time_s)
        with self._lock:
            try:
                self._grip(action, tool_pose, t)
            finally:  # whatever the fingers did, the gripper's action has ended: save it
                self._changed(force=True)

    def _grip(self, action: str, tool_pose: np.ndarray, t: float) -> None:
        self.arm_moved(tool_pose, t)
        tool = self._tool
        if action == "close":
            if self.held is not None:
                return
            name = self._nearest_graspable(tool[:3, 3])
            if name is None:
                self.note("grasped_nothing", t, position=tuple(tool[:3, 3].round(4)))
                return
            self.held = name
            if name == "stir_plate":
                self._knob_tool_angle = self._tool_angle_about_knob(tool)
                self._knob_turn = 0.0
            else:
                thing = self.things[name]
                self._offset = np.linalg.inv(tool) @ thing.pose
                thing.at = None
                self._pouring = thing.tilt_rad >= POUR_TILT_RAD
            self.note("grasped", t, thing=name)
            self._update_stirring(t)
        elif action == "open":
            if self.held is None:
                return
            name, self.held = self.held, None
            if name == "stir_plate":
                self.knob_angle_rad += self._knob_turn
                self.note("knob_turned", t, turn_deg=round(math.degrees(self._knob_turn), 2),
                           angle_deg=round(math.degrees(self.knob_angle_rad), 2), on=self.knob_on)
                self._knob_tool_angle = None
            else:
                self._release(self.things[name], t)
            self._offset = None
            self._update_stirring(t)

    def knob_turned(self, on: bool = True, time_s: Optional[float] = None) -> None:
        """Set the stir plate's knob by hand: on (turned 90 deg clockwise from off) or off."""
        with self._lock:
            t = self.clock.now() if time_s is None else float(time_s)
            self.knob_angle_rad = -math.radians(90.0) if on else 0.0
            self.note("knob_set", t, on=bool(on))
            self._update_stirring(t)
            self._changed(force=True)

    def _nearest_graspable(self, point: np.ndarray) -> Optional[str]:
        best, best_d = None, GRASP_REACH_M
        for name, thing in self.things.items():
            if not thing.movable:
                continue
            d = float(np.linalg.norm(thing.grasp_point - point))
            if d <= best_d:
                best, best_d = name, d
        knob = self._knob_pose()
        if knob is not None:
            grasp = knob[:3, 3] + VESSELS["knob"].grasp_height_m * knob[:3, 2]
            if float(np.linalg.norm(grasp - point)) <= best_d:
                best = "stir_plate"
        return best

    def _knob_pose(self) -> Optional[np.ndarray]:
        return self.lab.objects["stir_plate"].pose if "stir_plate" in self.lab.objects else None

    def _tool_angle_about_knob(self, tool: np.ndarray) -> float:
        knob = self._knob_pose()
        x = tool[:3, 0]
        return math.atan2(float(x @ knob[:3, 1]), float(x @ knob[:3, 0]))

    def _follow_knob(self, tool: np.ndarray) -> None:
        angle = self._tool_angle_about_knob(tool)
        step = (angle - self._knob_tool_angle + math.pi) % (2.0 * math.pi) - math.pi
        self._knob_turn += step
        self._knob_tool_angle = angle

    def _release(self, thing: Thing, t: float) -> None:
        base = thing.pose[:3, 3]
        best, best_d = None, PLACE_SNAP_M
        for place, pose in self._places.items():
            if any(other.at == place for other in self.things.values() if other is not thing
                   and place != "stir_plate_top"):
                continue  # taken
            d = float(np.linalg.norm(pose[:3, 3] - base))
            if d <= best_d:
                best, best_d = place, d
        if best is not None:
            thing.pose = self._places[best].copy()
            thing.at = best
        else:
            thing.at = None
        self.note("released", t, thing=thing.name, at=best, position=tuple(thing.pose[:3, 3].round(4)))

    # -- liquids -----------------------------------------------------------------------------------

    def _receiver_below(self, point: np.ndarray, exclude: Optional[Thing] = None) -> Optional[Thing]:
        """The highest upright container whose mouth catches a stream falling from ``point``."""
        best, best_z = None, -math.inf
        held = self.things.get(self.held) if self.held not in (None, "stir_plate") else None
        for thing in self.things.values():
            if not thing.is_container or thing is exclude or thing.tilt_rad > UPRIGHT_RAD:
                continue
            mouth = thing.mouth
            reach = max(SPOUT_REACH_M, 0.5 * thing.vessel.diameter_m)
            drop = float(point[2] - mouth[2])
            if _horizontal(point, mouth) > reach or not -SPOUT_ABOVE_M <= drop <= SPOUT_DROP_M:
                continue
            z = mouth[2] + (1.0 if thing is held else 0.0)  # a held container is in the stream first
            if z > best_z:
                best, best_z = thing, z
        return best

    def valve_opened(self, reagent: str, at: float, closes_at: Optional[float] = None) -> None:
        """The valve of ``reagent`` opened at clock time ``at``: choose where its stream lands.
        ``closes_at``: when the firmware's timer will close it (clock s; None: not known), which is when a
        restored world closes a valve that was open when the state was saved."""
        with self._lock:
            spout = self._spout(reagent)
            receiver = self._receiver_below(spout) if spout is not None else None
            self._receivers[reagent] = receiver.name if receiver is not None else None
            self._open_valves[reagent] = {"opened_at_s": float(at),
                                          "closes_at_s": None if closes_at is None else float(closes_at)}
            self.note("valve_opened", at, reagent=reagent,
                       into=receiver.name if receiver is not None else None)
            self._changed(force=True)

    def delivered(self, reagent: str, volume_ml: float, at: float) -> None:
        """``volume_ml`` of ``reagent`` left its dispenser (the valve closed at ``at``)."""
        with self._lock:
            self._open_valves.pop(reagent, None)
            if volume_ml <= 0:
                self._receivers.pop(reagent, None)
                self._changed(force=True)
                return
            name = self._receivers.pop(reagent, None)
            spout = self._spout(reagent)
            if name is None:
                position = tuple(spout.round(4)) if spout is not None else ()
                self._spill({reagent: volume_ml}, f"dispenser {reagent}", position,
                            "nothing under the spout", at)
            else:
                self._deposit(self.things[name], {reagent: volume_ml}, at, f"dispenser {reagent}")
            self._changed(force=True)

    def _spout(self, reagent: str) -> Optional[np.ndarray]:
        d = self.lab.dispensers.get(reagent)
        if d is None or d.at not in self.lab.objects:
            return None
        return self.lab.objects[d.at].pose[:3, 3].copy()

    def _spill(self, contents: dict, source: str, position: tuple, reason: str, at: float) -> None:
        spill = Spill(float(at), dict(contents), source, position, reason)
        self.spills.append(spill)
        self.note("spill", at, source=source, contents=dict(contents), reason=reason)

    def _pour(self, thing: Thing, time_s: Optional[float]) -> None:
        t = self.clock.now() if time_s is None else float(time_s)
        if thing.volume_ml <= 0:
            return
        z = thing.pose[:3, 2]
        down = np.array([0.0, 0.0, -1.0])
        rim = down - float(down @ z) * z
        norm = float(np.linalg.norm(rim))
        lip = thing.mouth + (0.5 * thing.vessel.diameter_m * rim / norm if norm > 1e-9 else 0.0)
        contents, thing.contents = dict(thing.contents), {}
        if thing.gold is not None:
            thing.gold = None
        thing.titration = None
        target = self._receiver_below(lip, exclude=thing)
        if target is None:
            self._spill(contents, thing.name, tuple(np.round(lip, 4)), "poured with nothing under the lip", t)
            return
        self.note("poured", t, source=thing.name, into=target.name, contents=contents)
        self._deposit(target, contents, t, thing.name)

    def _deposit(self, c: Thing, added: dict, at: float, source: str) -> None:
        room = c.vessel.capacity_ml - c.volume_ml
        total = sum(added.values())
        if total > room:  # it overflows: the excess runs down the outside
            keep = max(room, 0.0) / total
            self._spill({r: ml * (1.0 - keep) for r, ml in added.items()}, c.name, tuple(c.mouth.round(4)),
                        "overflow", at)
            added = {r: ml * keep for r, ml in added.items()}
        for reagent, ml in added.items():
            c.contents[reagent] = c.contents.get(reagent, 0.0) + ml
        if c.mantle is not None:
            c.mantle.add_liquid(sum(added.values()))
        self.note("added", at, into=c.name, source=source, contents=dict(added))
        self._update_chemistry(c, at)

    def _update_chemistry(self, c: Thing, at: float) -> None:
        amounts = {}
        for reagent, ml in c.contents.items():
            amounts[_key(reagent)] = amounts.get(_key(reagent), 0.0) + ml
        iron, base = amounts.get(IRON, 0.0), amounts.get(BASE, 0.0)
        if iron > 0:
            model = TitrationModel(iron_volume_ml=iron, iron_concentration_m=self.concentration_m.get(IRON, 0.45),
                                   base_concentration_m=self.concentration_m.get(BASE, 0.45))
            if c.titration is None:
                c.titration = TitrationFlask(model)
            elif c.titration.model != model:
                c.titration = dataclasses.replace(c.titration, model=model)
            c.titration.naoh_added_ml = base
        if amounts.get(GOLD_SALT, 0.0) > 0 and amounts.get(REDUCER, 0.0) > 0:
            gold_ml, t80_ml = amounts[GOLD_SALT], amounts[REDUCER]
            mix = GoldMix(kaucl4_ml=gold_ml, t80_ml=t80_ml, other_ml=max(c.volume_ml - gold_ml - t80_ml, 0.0),
                          kaucl4_mm=self._gold_salt_mm())
            if c.gold is None:
                c.gold = GoldReduction(self.clock, stirred=self._stirred(c), start_time_s=at, mix=mix,
                                       temperature_c=ROOM_TEMPERATURE_C)
                c.gold_started_s = float(at)
                self.note("gold_reduction_started", at, vessel=c.name, stirred=c.gold.stirred)
            elif c.gold.mix != mix:
                c.gold.set_mix(mix, at_s=at)

    def _gold_salt_mm(self) -> float:
        """The KAuCl4 stock's concentration (mM): the lab's, else the paper's 0.4 mM."""
        for reagent, d in self.lab.dispensers.items():
            if _key(reagent) == GOLD_SALT and d.concentration_mm:
                return float(d.concentration_mm)
        return REFERENCE_KAUCL4_MM

    # -- relays and stirring --------------------------------------------------------------------

    def relay_changed(self, name: str, on: bool, at: float) -> None:
        """Relay ``name`` switched at clock time ``at`` (the heater drives the flask's mantle)."""
        with self._lock:
            self.relays_on[name] = bool(on)
            if name == "heater":
                for thing in self.things.values():
                    if thing.mantle is not None:
                        thing.mantle.set_relay(on, at_s=at)
            self.note("relay", at, relay=name, on=bool(on))
            self._update_stirring(at)
            self._changed(force=True)

    def _on_stir_plate(self, thing: Thing) -> bool:
        base = thing.pose[:3, 3]
        if "stir_plate_top" in self.lab.objects:
            top = self.lab.objects["stir_plate_top"].pose[:3, 3]
            return bool(_horizontal(base, top) <= STIR_PLATE_TOP_M and abs(base[2] - top[2]) <= 0.03)
        knob = self._knob_pose()
        return knob is not None and _horizontal(base, knob[:3, 3]) <= STIR_PLATE_REACH_M

    def _stirred(self, thing: Thing) -> bool:
        return (thing.stir_bar and self.held != thing.name and self.relays_on.get("stir_plate", False)
                and self.knob_on and self._on_stir_plate(thing))

    def _update_stirring(self, at: float) -> None:
        for thing in self.things.values():
            if thing.gold is not None:
                stirred = self._stirred(thing)
                if stirred != thing.gold.stirred:
                    thing.gold.set_stirred(stirred, at_s=at)
                    self.note("stirring", at, vessel=thing.name, on=stirred)

    # -- faults --------------------------------------------------------------------------------

    def ph_dropout(self, duration_s: float) -> None:
        """pH readings fail for the next ``duration_s`` clock seconds."""
        with self._lock:
            self._ph_dropout_until = self.clock.now() + float(duration_s)
            self.note("fault", fault="ph-dropout", duration_s=float(duration_s))

    def clear_ph_dropout(self) -> None:
        with self._lock:
            self._ph_dropout_until = -math.inf

    # -- the arm's own state (reported by the arm) ---------------------------------------------------

    def arm_state(self, q, gripper_width_m: float, force: bool = False) -> None:
        """The simulated arm is at joint angles ``q`` (rad) with the fingers ``gripper_width_m`` apart (m).
        ``force``: an action of the arm ended (a motion, a stop), so the persisted state is written now;
        otherwise at most every ``persist_min_interval_s`` wall seconds."""
        with self._lock:
            self.arm_q = [float(v) for v in np.asarray(q, dtype=float).ravel()]
            self.arm_gripper_width_m = float(gripper_width_m)
            self._changed(force=force)

    # -- snapshot and restore ----------------------------------------------------------------------

    def snapshot(self) -> dict:
        """Everything physical, as a JSON-serialisable dict (clock time ``time_s``): each thing's pose
        (4x4 lists), place, contents and chemistry (titration, heating mantle, gold reduction), spills,
        relays, the knob, what is held (and how: tool_T_thing), open valves and where their streams go,
        the reservoirs' true fills and the arm's joints and gripper width. ``log`` rides along. Not saved:
        a pH dropout fault (a BLE link problem; a resumed run has a fresh link)."""
        with self._lock:
            things = {}
            for name, t in self.things.items():
                things[name] = {
                    "pose": _matrix(t.pose), "at": t.at,
                    "contents": None if t.contents is None else {r: float(ml) for r, ml in t.contents.items()},
                    "titration": None if t.titration is None else {
                        "model": dataclasses.asdict(t.titration.model),
                        "naoh_added_ml": float(t.titration.naoh_added_ml)},
                    "mantle": None if t.mantle is None else _mantle_state(t.mantle),
                    "gold": None if t.gold is None else _gold_state(t.gold),
                    "gold_started_s": t.gold_started_s,
                }
            reservoirs = {}
            for reagent, r in self.reservoirs.items():
                opening = self._open_valves.get(reagent)
                at = opening["opened_at_s"] if r.is_open and opening else self.clock.now()
                reservoirs[reagent] = {"volume_ml": float(r.volume_at(at)), "open": bool(r.is_open),
                                       "delivered_ml": float(r.delivered_ml),
                                       "open_seconds": float(r.open_seconds)}
            return {
                "format": SNAPSHOT_FORMAT, "version": SNAPSHOT_VERSION,
                "time_s": float(self.clock.now()),
                "lab": str(getattr(self.lab, "path", "")),
                "things": things,
                "spills": [dict(dataclasses.asdict(s), position=list(s.position)) for s in self.spills],
                "relays_on": {n: bool(on) for n, on in self.relays_on.items()},
                "knob_angle_rad": float(self.knob_angle_rad),
                "held": self.held,
                "held_offset": None if self._offset is None else _matrix(self._offset),
                "knob_tool_angle_rad": self._knob_tool_angle,
                "knob_turn_rad": float(self._knob_turn),
                "pouring": bool(self._pouring),
                "receivers": dict(self._receivers),
                "open_valves": {r: dict(v) for r, v in self._open_valves.items()},
                "tool_pose": None if self._tool is None else _matrix(self._tool),
                "arm": None if self.arm_q is None else {"q": list(self.arm_q),
                                                        "gripper_width_m": self.arm_gripper_width_m},
                "reservoirs": reservoirs,
                "log": [dict(e) for e in self.log],
            }

    def restore(self, state: dict) -> None:
        """Make this world what ``snapshot()`` saved, then catch up with the hardware of now.

        Time-dependent models (the mantle, gold reactions) keep the clock times they were saved at and
        integrate on from there to whatever the clock says when next read, with the relays and the
        stirring as saved: the time the process was dead is not simulated (a simulated clock does not run
        then, and a resumed one starts at the journal's last time). Then:

        - a valve that was open is closed at the end of the opening the firmware was given (the firmware
          times openings itself; its watchdog, which would close it after ``watchdog_s`` of host silence,
          is not simulated), and what flowed goes where the stream went when it opened;
        - relays take the board's state now (the emulator's; a fresh board is all off, as the firmware
          watchdog leaves a real one): a changed relay switches at the clock's now, so a heater switched
          on again by the resumed run heats on without a gap;
        - the arm (``self.arm.set_state``) stands still at the saved joints with the saved gripper width.

        Raises ``ValueError`` when ``state`` is not a snapshot of a world with these things (a snapshot
        found malformed halfway leaves this world half restored: build a new one).
        """
        if not isinstance(state, dict) or state.get("format") != SNAPSHOT_FORMAT:
            raise ValueError(f"not a saved simulated world (format {state.get('format') if isinstance(state, dict) else type(state).__name__!r})")
        if state.get("version") != SNAPSHOT_VERSION:
            raise ValueError(f"saved simulated world has version {state.get('version')!r}; this bt-lab reads "
                             f"version {SNAPSHOT_VERSION}")
        saved = set(state.get("things", {}))
        if saved != set(self.things):
            raise ValueError("the saved world's things differ from the lab's: saved only "
                             f"{sorted(saved - set(self.things))}, lab only {sorted(set(self.things) - saved)}")
        unknown = set(state.get("reservoirs", {})) - set(self.reservoirs)
        if unknown:
            raise ValueError(f"the saved world has reservoirs the bench has not: {sorted(unknown)}")
        held = state.get("held")
        if held is not None and held != "stir_plate" and held not in self.things:
            raise ValueError(f"the saved world holds {held!r}, which the lab has not")
        try:
            with self._lock:
                self._restoring = True
                try:
                    self._restore(state)
                finally:
                    self._restoring = False
                self._changed(force=True)
        except (KeyError, TypeError) as exc:
            raise ValueError(f"saved simulated world is incomplete or malformed: {type(exc).__name__}: {exc}") from None

    def _restore(self, state: dict) -> None:
        saved_at = float(state["time_s"])
        for name, s in state["things"].items():
            t = self.things[name]
            t.pose = np.array(s["pose"], dtype=float).reshape(4, 4)
            t.at = s["at"]
            t.contents = None if s["contents"] is None else {r: float(ml) for r, ml in s["contents"].items()}
            t.titration = None if s["titration"] is None else TitrationFlask(
                TitrationModel(**s["titration"]["model"]), float(s["titration"]["naoh_added_ml"]))
            t.mantle = None if s["mantle"] is None else _mantle_from_state(self.clock, s["mantle"])
            t.gold = None if s["gold"] is None else _gold_from_state(self.clock, s["gold"])
            t.gold_started_s = s["gold_started_s"]
        self.spills = [Spill(float(p["time_s"]), dict(p["contents"]), p["source"], tuple(p["position"]),
                             p["reason"]) for p in state["spills"]]
        self.relays_on.update({n: bool(on) for n, on in state["relays_on"].items()})
        self.knob_angle_rad = float(state["knob_angle_rad"])
        self.held = state["held"]
        self._offset = None if state["held_offset"] is None else np.array(state["held_offset"], dtype=float)
        self._knob_tool_angle = state["knob_tool_angle_rad"]
        self._knob_turn = float(state["knob_turn_rad"])
        self._pouring = bool(state["pouring"])
        self._receivers = dict(state["receivers"])
        self._open_valves = {}
        self._tool = None if state["tool_pose"] is None else np.array(state["tool_pose"], dtype=float)
        self.log = list(state.get("log", []))
        arm = state["arm"]
        if arm is not None:
            self.arm_q = [float(v) for v in arm["q"]]
            self.arm_gripper_width_m = arm["gripper_width_m"]
            if self.arm is not None:
                try:
                    self.arm.set_state(np.array(self.arm_q), self.arm_gripper_width_m)
                except Exception as exc:  # the robot's own error (joint limits), said as the world's
                    raise ValueError(f"cannot put the arm at the saved joints: {exc}") from None
                if self.tool_pose_now is not None:
                    self._tool = np.array(self.tool_pose_now(), dtype=float)
        for reagent, r in state["reservoirs"].items():
            reservoir = self.reservoirs[reagent]
            if reservoir.is_open:
                reservoir.valve_changed(False, self.clock.now())
                reservoir.take_delivered()
            reservoir.refill(float(r["volume_ml"]))
            reservoir.delivered_ml = float(r["delivered_ml"])
            reservoir.open_seconds = float(r["open_seconds"])
            reservoir.take_delivered()  # what was delivered before the save has reached its vessel
        self.note("restored", saved_at_s=saved_at)
        # The hardware of now: valves the firmware closed by itself, relays as the board has them.
        for reagent, r in state["reservoirs"].items():
            if not r["open"]:
                continue
            opening = state["open_valves"].get(reagent) or {"opened_at_s": saved_at, "closes_at_s": None}
            opened = float(opening["opened_at_s"])
            closes = opening["closes_at_s"]
            closes = max(float(closes) if closes is not None else saved_at, opened)
            reservoir = self.reservoirs[reagent]
            reservoir.valve_changed(True, opened)
            reservoir.valve_changed(False, closes)
            self.note("valve_closed_while_away", closes, reagent=reagent)
            self.delivered(reagent, reservoir.take_delivered(), closes)
        now = self.clock.now()
        for name, on in self._board_relays().items():
            if on != self.relays_on.get(name, False):
                self.relay_changed(name, on, now)
        for thing in self.things.values():  # the mantle follows the relay as it is now
            if thing.mantle is not None and thing.mantle.relay_on != self.relays_on.get("heater", False):
                thing.mantle.set_relay(self.relays_on.get("heater", False), at_s=now)
        self._update_stirring(now)

    def _board_relays(self) -> dict[str, bool]:
        """Relay name -> on, as the emulated board has them now; empty without a board."""
        board = self.emulator
        if board is None or not getattr(board, "running", False):
            return {}
        states = board.relays
        return {name: bool(states[r.channel]) for name, r in self.lab.relays.items() if r.channel < len(states)}

    # -- persistence -------------------------------------------------------------------------------

    def persist_to(self, path) -> None:
        """From now on write ``snapshot()`` to ``path`` (JSON) after every change: at once when an action
        ends (a valve opens or closes, a relay switches, the gripper acts, a pour, the knob, a motion ends
        or stops), at most every ``persist_min_interval_s`` wall seconds while the arm moves. Each write
        goes to a temporary file in the same folder, then ``os.replace``: the file is always a whole
        snapshot, whenever the process dies (no fsync: it survives the process, not a power cut). Writes
        the current state at once. ``persist_to(None)`` stops."""
        with self._lock:
            self._persist_path = None if path is None else Path(path)
            if self._persist_path is not None:
                self._write_state()

    def flush(self) -> None:
        """Write the state now if a change is not written yet."""
        with self._lock:
            if self._persist_dirty:
                self._write_state()

    def restore_from_file(self, path) -> None:
        """``restore`` from a file ``persist_to`` wrote. Raises ``ConfigError`` (path:line:col: message)
        for a missing, unreadable or foreign file."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError([Problem(str(path), 1, 1, f"cannot read the saved simulated world: {exc.strerror or exc}")]) from None
        try:
            state = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError([Problem(str(path), exc.lineno, exc.colno, f"not valid JSON: {exc.msg}")]) from None
        try:
            self.restore(state)
        except ValueError as exc:
            raise ConfigError([Problem(str(path), 1, 1, str(exc))]) from None

    def _changed(self, force: bool) -> None:
        if self._persist_path is None:
            return
        if self._restoring:  # a half-restored world is never written
            self._persist_dirty = True
            return
        # Throttled on wall time on purpose: it limits disk writes, it does not simulate anything.
        if force or time.monotonic() - self._persist_wall >= self.persist_min_interval_s:
            self._write_state()
        else:
            self._persist_dirty = True

    def _write_state(self) -> None:
        path = self._persist_path
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            text = json.dumps(self.snapshot(), default=_jsonable, allow_nan=False)
            with open(tmp, "w", encoding="utf-8") as fh:
                fh.write(text)
            os.replace(tmp, path)
        except (OSError, ValueError) as exc:  # the run goes on; the last whole snapshot stays in place
            log.warning("could not save the simulated world to %s: %s", path, exc)
            return
        finally:
            self._persist_wall = time.monotonic()
        self._persist_dirty = False
        self.persist_writes += 1


def _matrix(a: np.ndarray) -> list:
    return [[float(v) for v in row] for row in np.asarray(a, dtype=float)]


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, (tuple, set)):
        return list(value)
    return str(value)


# The chemistry models keep their integration state private; these two pairs are the only places that
# read and set it, so that a saved model continues exactly from its last integration time.

def _mantle_state(m: HeatingMantle) -> dict:
    return {"temperature_c": float(m._temperature_c), "t_s": float(m._t), "relay_on": bool(m.relay_on),
            "room_temperature_c": m.room_temperature_c, "heat_capacity_j_per_k": m.heat_capacity_j_per_k,
            "loss_w_per_k": m.loss_w_per_k, "heater_power_w": m.heater_power_w}


def _mantle_from_state(clock, s: dict) -> HeatingMantle:
    m = HeatingMantle(clock, room_temperature_c=float(s["room_temperature_c"]),
                      heat_capacity_j_per_k=float(s["heat_capacity_j_per_k"]),
                      loss_w_per_k=float(s["loss_w_per_k"]), heater_power_w=float(s["heater_power_w"]),
                      temperature_c=float(s["temperature_c"]))
    m._t = float(s["t_s"])
    m._relay_on = bool(s["relay_on"])
    return m


def _gold_state(g: GoldReduction) -> dict:
    return {"stirred": bool(g.stirred), "t_s": float(g._t), "remaining": float(g._remaining),
            "k_nucleation_per_s": g.k_nucleation_per_s, "k_growth_per_s": g.k_growth_per_s,
            "stirring_factor": g.stirring_factor, "mix": dataclasses.asdict(g.mix), "temperature_c": g.temperature_c}


def _gold_from_state(clock, s: dict) -> GoldReduction:
    g = GoldReduction(clock, stirred=bool(s["stirred"]), k_nucleation_per_s=float(s["k_nucleation_per_s"]),
                      k_growth_per_s=float(s["k_growth_per_s"]), stirring_factor=float(s["stirring_factor"]),
                      start_time_s=float(s["t_s"]), mix=GoldMix(**s["mix"]) if "mix" in s else GoldMix(),
                      temperature_c=float(s.get("temperature_c", ROOM_TEMPERATURE_C)))
    g._remaining = float(s["remaining"])
    return g
