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
A simulated world outlives a killed process as a physical one does: ``bt_lab.sim.persistence`` saves
and restores it (``snapshot``/``restore``, ``persist_to``/``restore_from_file``); the world only calls its
``on_change`` hook after every change.

The world is thread-safe: the emulated Arduino calls it from its own thread.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bt_lab.clock import WallClock
from bt_lab.config.labware import VESSELS, Vessel, places_of
from bt_lab.drivers.colour import lab_to_linear_rgb, linear_rgb_to_lab
from bt_lab.drivers.probes.base import ProbeError, ProbeNotInLiquid
from bt_lab.sim.chemistry import (
    GOLD_START_LAB,
    REFERENCE_KAUCL4_MM,
    GoldMix,
    GoldReduction,
    HeatingMantle,
    TitrationFlask,
    TitrationModel,
)

__all__ = ["SimWorld", "Thing", "Spill", "KNOB", "PLATE_TOP", "HEATER_RELAY", "STIRRER_RELAY",
           "WRIST_CAMERA_MOUNT", "VIEW_DISTANCE_M",
           "GRASP_REACH_M", "PLACE_SNAP_M", "SPOUT_REACH_M", "SPOUT_DROP_M", "STIR_PLATE_REACH_M",
           "SPOUT_ABOVE_M"]

log = logging.getLogger(__name__)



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

# Meaning the lab file gives by name (it has no role keys): the knob's and the plate's lab objects, the
# relays that heat and stir, and the reagents by their dispenser names (lower case). Each is named here
# once; a thing's places are the labware's (``bt_lab.config.labware.places_of``).
KNOB = "stir_plate"            # the lab object that is the stir plate's knob (and what ``held`` says for it)
PLATE_TOP = "stir_plate_top"   # the lab object on the plate's top, where a vessel is stirred
HEATER_RELAY = "heater"        # the relay that drives the heating mantle
STIRRER_RELAY = "stir_plate"   # the relay that powers the stir plate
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
    at: str | None = None
    contents: dict | None = None
    stir_bar: bool = False
    gold: GoldReduction | None = None
    titration: TitrationFlask | None = None
    mantle: HeatingMantle | None = None
    gold_started_s: float | None = None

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
    mixed = linear_rgb_to_lab(10.0 ** -absorbance)
    return (float(mixed[0]), float(mixed[1]), float(mixed[2]))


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
        self.held: str | None = None  # name of the held thing, or KNOB for the knob
        self._offset: np.ndarray | None = None  # tool_T_thing of the held thing
        self._knob_tool_angle: float | None = None
        self._knob_turn = 0.0
        self._pouring = False
        self._receivers: dict[str, str | None] = {}  # reagent -> container chosen at valve opening
        self._tool: np.ndarray | None = None
        self.tool_pose_now: Callable[[], np.ndarray] | None = None  # set by the arm
        self._ph_dropout_until = -math.inf
        self._open_valves: dict[str, dict] = {}  # reagent -> {"opened_at_s", "closes_at_s"} while open
        #: the simulated hardware behind the bench (set by ``simulated_bench``)
        self.emulator = None
        self.reservoirs: dict = {}
        #: the simulated arm (a ``WorldArm`` sets itself here) and what it last reported: joint angles
        #: (rad) and gripper width (m); the arm reports them, the world never asks it from another thread
        self.arm = None
        self.arm_q: list | None = None
        self.arm_gripper_width_m: float | None = None
        #: called with ``force`` after every change (``force``: an action ended); ``bt_lab.sim.persistence``
        #: sets it to keep the world in a file
        self.on_change: Callable[[bool], None] | None = None
        self.concentration_m = {_key(r): (d.concentration_mm / 1000.0 if d.concentration_mm else 0.45)
                                for r, d in lab.dispensers.items()}
        self._build()

    # -- building from the lab's names -----------------------------------------------------------

    def _build(self) -> None:
        lab = self.lab
        objects = lab.objects
        for name, item in lab.labware.items():
            if item.movable:
                places = places_of(name, objects)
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
        if PLATE_TOP in objects:
            self._places[PLATE_TOP] = lab.pose(PLATE_TOP)

    def note(self, event: str, time_s: float | None = None, **fields) -> None:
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

    def at(self, name: str) -> str | None:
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
            assert c.contents is not None, "a vessel with liquid in it is a container"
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

    def in_view(self, tool_pose: np.ndarray) -> str | None:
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

    def arm_moved(self, tool_pose: np.ndarray, time_s: float | None = None) -> None:
        """The tool is at ``tool_pose`` (base_T_tool): move what is held, pour, turn the knob."""
        with self._lock:
            self._tool = np.array(tool_pose, dtype=float)
            if self.held is None:
                return
            if self.held == KNOB:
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

    def gripper(self, action: str, tool_pose: np.ndarray, time_s: float | None = None) -> None:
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
        assert tool is not None, "arm_moved() has set it"
        if action == "close":
            if self.held is not None:
                return
            name = self._nearest_graspable(tool[:3, 3])
            if name is None:
                self.note("grasped_nothing", t, position=tuple(tool[:3, 3].round(4)))
                return
            self.held = name
            if name == KNOB:
                self._knob_tool_angle = self._tool_angle_about_knob(tool)
                self._knob_turn = 0.0
            else:
                thing = self.things[name]
                self._offset = np.linalg.inv(tool) @ thing.pose
                thing.at = None
                self._pouring = thing.tilt_rad >= POUR_TILT_RAD
            self.note("grasped", t, thing=name)
            self.update_stirring(t)
        elif action == "open":
            if self.held is None:
                return
            name, self.held = self.held, None
            if name == KNOB:
                self.knob_angle_rad += self._knob_turn
                self.note("knob_turned", t, turn_deg=round(math.degrees(self._knob_turn), 2),
                           angle_deg=round(math.degrees(self.knob_angle_rad), 2), on=self.knob_on)
                self._knob_tool_angle = None
            else:
                self._release(self.things[name], t)
            self._offset = None
            self.update_stirring(t)

    def knob_turned(self, on: bool = True, time_s: float | None = None) -> None:
        """Set the stir plate's knob by hand: on (turned 90 deg clockwise from off) or off."""
        with self._lock:
            t = self.clock.now() if time_s is None else float(time_s)
            self.knob_angle_rad = -math.radians(90.0) if on else 0.0
            self.note("knob_set", t, on=bool(on))
            self.update_stirring(t)
            self._changed(force=True)

    def _nearest_graspable(self, point: np.ndarray) -> str | None:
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
                best = KNOB
        return best

    def _knob_pose(self) -> np.ndarray | None:
        return self.lab.objects[KNOB].pose if KNOB in self.lab.objects else None

    def _tool_angle_about_knob(self, tool: np.ndarray) -> float:
        knob = self._knob_pose()
        assert knob is not None, "the knob is held, so the lab has one"
        x = tool[:3, 0]
        return math.atan2(float(x @ knob[:3, 1]), float(x @ knob[:3, 0]))

    def _follow_knob(self, tool: np.ndarray) -> None:
        angle = self._tool_angle_about_knob(tool)
        assert self._knob_tool_angle is not None, "set when the knob was grasped"
        step = (angle - self._knob_tool_angle + math.pi) % (2.0 * math.pi) - math.pi
        self._knob_turn += step
        self._knob_tool_angle = angle

    def _release(self, thing: Thing, t: float) -> None:
        base = thing.pose[:3, 3]
        best, best_d = None, PLACE_SNAP_M
        for place, pose in self._places.items():
            if any(other.at == place for other in self.things.values() if other is not thing
                   and place != PLATE_TOP):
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

    def _receiver_below(self, point: np.ndarray, exclude: Thing | None = None) -> Thing | None:
        """The highest upright container whose mouth catches a stream falling from ``point``."""
        best, best_z = None, -math.inf
        held = self.things.get(self.held) if self.held not in (None, KNOB) else None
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

    def valve_opened(self, reagent: str, at: float, closes_at: float | None = None) -> None:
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

    def _spout(self, reagent: str) -> np.ndarray | None:
        d = self.lab.dispensers.get(reagent)
        if d is None or d.at not in self.lab.objects:
            return None
        return self.lab.objects[d.at].pose[:3, 3].copy()

    def _spill(self, contents: dict, source: str, position: tuple, reason: str, at: float) -> None:
        spill = Spill(float(at), dict(contents), source, position, reason)
        self.spills.append(spill)
        self.note("spill", at, source=source, contents=dict(contents), reason=reason)

    def _pour(self, thing: Thing, time_s: float | None) -> None:
        t = self.clock.now() if time_s is None else float(time_s)
        if thing.volume_ml <= 0:
            return
        z = thing.pose[:3, 2]
        down = np.array([0.0, 0.0, -1.0])
        rim = down - float(down @ z) * z
        norm = float(np.linalg.norm(rim))
        lip = thing.mouth + (0.5 * thing.vessel.diameter_m * rim / norm if norm > 1e-9 else 0.0)
        assert thing.contents is not None, "it holds liquid, so it is a container"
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
        assert c.contents is not None, "a receiver is a container"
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
        assert c.contents is not None, "chemistry happens in a container"
        amounts: dict[str, float] = {}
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
            if name == HEATER_RELAY:
                for thing in self.things.values():
                    if thing.mantle is not None:
                        thing.mantle.set_relay(on, at_s=at)
            self.note("relay", at, relay=name, on=bool(on))
            self.update_stirring(at)
            self._changed(force=True)

    def _on_stir_plate(self, thing: Thing) -> bool:
        base = thing.pose[:3, 3]
        if PLATE_TOP in self.lab.objects:
            top = self.lab.objects[PLATE_TOP].pose[:3, 3]
            return bool(_horizontal(base, top) <= STIR_PLATE_TOP_M and abs(base[2] - top[2]) <= 0.03)
        knob = self._knob_pose()
        return knob is not None and _horizontal(base, knob[:3, 3]) <= STIR_PLATE_REACH_M

    def _stirred(self, thing: Thing) -> bool:
        return (thing.stir_bar and self.held != thing.name and self.relays_on.get(STIRRER_RELAY, False)
                and self.knob_on and self._on_stir_plate(thing))

    def update_stirring(self, at: float) -> None:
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
        otherwise as the ``on_change`` hook throttles it (``bt_lab.sim.persistence.WorldFile``)."""
        with self._lock:
            self.arm_q = [float(v) for v in np.asarray(q, dtype=float).ravel()]
            self.arm_gripper_width_m = float(gripper_width_m)
            self._changed(force=force)

    def board_relays(self) -> dict[str, bool]:
        """Relay name -> on, as the emulated board has them now; empty without a board."""
        board = self.emulator
        if board is None or not board.running:
            return {}
        states = board.relays
        return {name: bool(states[r.channel]) for name, r in self.lab.relays.items() if r.channel < len(states)}

    def _changed(self, force: bool) -> None:
        if self.on_change is not None:
            self.on_change(force)
