"""The lab file (``devices/*.yaml``): what is on the bench, by name, and how to reach each device.

``load_lab(path)`` reads a lab file into a ``Lab`` of typed, validated records, or raises
``ConfigError`` listing every problem as ``path:line:col: message``. See ``docs/lab-file.md``.

Conventions:

* Positions are metres in the robot base frame (base at the origin, z up).
* An object's orientation is ``yaw`` (a turn about the vertical z axis) or ``rpy``
  (roll about x, pitch about y, yaw about z, applied as R = Rz(yaw) Ry(pitch) Rx(roll));
  angles are strings with units (``"30 deg"``); stored in radians.
* ``LabObject.pose`` is the 4x4 homogeneous transform base_T_object (read-only array).
* Volumes are in mL, durations in s, flows in mL/s, concentrations in mM.
* Driver defaults follow the lab's ``backend``: ``sim`` makes every device simulated; ``real`` makes
  probes ``godirect``, the camera ``realsense``, the robot ``panda-python``, and requires a port.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np


from bt_lab.config.fields import INVALID, Reader, _Invalid, suggest
from bt_lab.config.labware import (
    DEFAULT_BENCH_HEIGHT_M,
    Labware,
    check_labware,
    check_vessel_names,
    implied_labware,
    moved_labware,
    read_labware,
)
from bt_lab.config.located import Mark, Problems, YMap, YNode, YScalar, load_yaml

BACKENDS = ("sim", "real")
ROBOT_BACKENDS = ("sim", "panda-python", "franky")
ROBOT_MODELS = ("panda", "fr3")  # bt_lab.robot.limits.MODELS
ROBOT_REALTIME = ("enforce", "ignore")
PROBE_KINDS = ("ph", "temperature")
PROBE_DRIVERS = ("sim", "godirect")
CAMERA_DRIVERS = ("sim", "opencv", "realsense")
NAME_KINDS = ("object", "reagent", "relay", "probe", "camera", "vial")


# --------------------------------------------------------------------------------------------
# Records


@dataclass(frozen=True, eq=False)
class LabObject:
    """A task-relevant object pose. ``pose`` is base_T_object (4x4, metres); ``rpy`` in rad."""

    name: str
    pose: np.ndarray
    rpy: tuple[float, float, float]
    mark: Mark
    note: str = ""

    @property
    def position(self) -> np.ndarray:
        return self.pose[:3, 3].copy()


@dataclass(frozen=True)
class Reservoir:
    """A dispenser's feed bottle: ``capacity_ml`` and the current fill ``volume_ml`` above the
    outlet (both mL)."""

    capacity_ml: float
    volume_ml: float


@dataclass(frozen=True)
class Calibration:
    """A measured gravity-feed flow ``flow_ml_per_s`` (mL/s) at fill ``at_volume_ml`` (mL)."""

    flow_ml_per_s: float
    at_volume_ml: float


@dataclass(frozen=True)
class Dispenser:
    """A solenoid-valve dispenser of one reagent. ``at`` names the object (spout pose) the
    predispense skill goes to; ``valve`` is the channel on the L293D shield."""

    reagent: str
    valve: int
    at: str
    reservoir: Reservoir
    calibration: Calibration
    concentration_mm: float | None
    note: str
    mark: Mark


@dataclass(frozen=True)
class Relay:
    """A named relay channel on the shield (heater, stir plate)."""

    name: str
    channel: int
    mark: Mark


@dataclass(frozen=True)
class Probe:
    """A probe of ``kind`` 'ph' or 'temperature' dipped in ``vessel`` (an object or vial name).
    ``driver`` is 'sim' or 'godirect'; ``device`` names the Go Direct device (None: nearest)."""

    name: str
    kind: str
    driver: str
    vessel: str
    device: str | None
    mark: Mark


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels."""

    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def matrix(self) -> np.ndarray:
        """K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]."""
        import numpy as np  # lazily: bt-lab validate does not need numpy
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Camera:
    """The wrist camera. ``device`` is an OpenCV index or a RealSense serial number (text)."""

    name: str
    driver: str
    device: int | str
    width: int
    height: int
    intrinsics: Intrinsics
    mark: Mark
    #: the RealSense serial to open (the ``serial`` key, else a text ``device``); None: any camera
    serial: str | None = None
    #: frames dropped on opening while the automatic controls settle
    warmup_frames: int = 30
    #: a number (the driver's units; white balance in kelvin), "lock" (fixed at the warm-up's end) or "auto"
    exposure: float | str = "lock"
    white_balance: float | str = "lock"
    #: grey levels (of 255) a frame's brightness may move from the first frame's before a warning
    brightness_drift: float = 8.0


@dataclass(frozen=True)
class Vial:
    """A vessel whose colour is watched; ``click`` is the chemist's click point (u, v) in pixels."""

    name: str
    click: tuple[int, int]
    stir_bar: bool
    mark: Mark


@dataclass(frozen=True)
class Arduino:
    """The Arduino running the valve/relay firmware. ``port`` is 'sim' (the in-process emulator on
    a pty) or a device path; ``watchdog_s``: the firmware turns everything off after this many
    seconds of host silence."""

    port: str
    baud: int
    watchdog_s: float
    #: seconds to wait after opening the port before the handshake (a classic Uno resets on open)
    boot_wait_s: float = 0.0


@dataclass(frozen=True)
class Robot:
    """The arm: ``tcp`` is a frame of the Panda URDF; ``backend`` one of sim, panda-python, franky;
    ``host`` the robot's network address for real backends; ``model`` whose limits the trajectories keep
    (panda, fr3); ``realtime`` franky's realtime kernel requirement (enforce, ignore)."""

    tcp: str
    backend: str
    host: str | None
    model: str = "panda"
    realtime: str = "enforce"


@dataclass(frozen=True)
class Timing:
    """The run's policy constants, the lab file's ``timing:`` section (the one place to set them; a run's
    ``RunContext`` takes them from here): a condition a ``wait``/``guard`` watches is read again every
    ``probe_poll_s`` seconds of the clock; a probe that gives no reading within ``probe_timeout_s`` fails
    its leaf; a reading taken since the last world change and at most ``reading_fresh_s`` old is used by
    a condition as it is (the ``measure`` of a titration round) instead of reading the probe again."""

    probe_poll_s: float = 10.0
    probe_timeout_s: float = 30.0
    reading_fresh_s: float = 5.0


#: the timing section's keys: (key, Timing field, smallest value in s). A poll under 100 ms would ask for a
#: tick more often than a probe answers (a wait at ``1 ns`` never ended); a probe's timeout under 1 s is
#: shorter than a Go Direct probe's default sample period; a reading may be fresh for 0 s (always read).
TIMING_KEYS = (("probe_poll", "probe_poll_s", 0.1), ("probe_timeout", "probe_timeout_s", 1.0),
               ("reading_fresh", "reading_fresh_s", 0.0))
#: the longest a timing constant may be, s (a day)
TIMING_MAX_S = 86400.0


@dataclass(frozen=True, eq=False)
class Lab:
    """A validated lab file. Dictionaries are keyed by name (dispensers by reagent)."""

    name: str
    backend: str
    path: str
    robot: Robot
    objects: Mapping[str, LabObject]
    arduino: Arduino
    dispensers: Mapping[str, Dispenser]
    relays: Mapping[str, Relay]
    probes: Mapping[str, Probe]
    camera: Camera | None
    vials: Mapping[str, Vial]
    #: what each thing on the bench is (``bt_lab.config.labware``), by name
    labware: Mapping[str, Labware] = dataclasses.field(default_factory=dict)
    #: z of the bench top (m, base frame)
    bench_height_m: float = DEFAULT_BENCH_HEIGHT_M
    #: the run's policy constants (``timing:``)
    timing: Timing = dataclasses.field(default_factory=Timing)

    def pose(self, name: str) -> np.ndarray:
        """A writable copy of object ``name``'s pose (4x4, base frame, metres)."""
        return self.objects[name].pose.copy()

    def labware_at(self, name: str) -> Labware | None:
        """The labware item named ``name``, else the one standing at object ``name`` (its ``at``), else
        None: e.g. ``lab.labware_at("vial_a_pick").grasp_width_m``."""
        if name in self.labware:
            return self.labware[name]
        for item in self.labware.values():
            if item.at == name:
                return item
        return None

    def names(self, kind: str) -> set[str]:
        """The names of one kind: object, reagent, relay, probe, camera or vial."""
        if kind == "object":
            return set(self.objects)
        if kind == "reagent":
            return set(self.dispensers)
        if kind == "relay":
            return set(self.relays)
        if kind == "probe":
            return set(self.probes)
        if kind == "camera":
            return {self.camera.name} if self.camera else set()
        if kind == "vial":
            return set(self.vials)
        raise ValueError(f"unknown kind {kind!r}; known: {', '.join(NAME_KINDS)}")

    def probes_of_kind(self, kind: str) -> list[Probe]:
        return [p for p in self.probes.values() if p.kind == kind]

    def with_poses(self, poses: Mapping[str, np.ndarray]) -> Lab:
        """A copy of this lab with some object poses replaced (e.g. randomised trials)."""
        import numpy as np  # lazily: bt-lab validate does not need numpy
        objects = dict(self.objects)
        for name, pose in poses.items():
            if name not in objects:
                raise KeyError(f"no object '{name}' in lab '{self.name}'")
            pose = np.array(pose, dtype=float)
            if pose.shape != (4, 4):
                raise ValueError(f"pose of '{name}' must be 4x4, got {pose.shape}")
            objects[name] = dataclasses.replace(objects[name], pose=_frozen(pose),
                                                rpy=rpy_from_rotation(pose[:3, :3]))
        labware = {n: moved_labware(w, objects[w.at].pose) if w.at is not None and w.at in poses else w
                   for n, w in self.labware.items()}
        return dataclasses.replace(self, objects=objects, labware=labware)


# --------------------------------------------------------------------------------------------
# Rotations


def rotation_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), angles in radians."""
    import numpy as np  # lazily: bt-lab validate does not need numpy
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def rpy_from_rotation(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of ``rotation_from_rpy`` (pitch in [-pi/2, pi/2])."""
    pitch = math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))
    roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
    yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return (roll, pitch, yaw)


def pose_from(position, rpy) -> np.ndarray:
    import numpy as np  # lazily: bt-lab validate does not need numpy
    T = np.eye(4)
    T[:3, :3] = rotation_from_rpy(*rpy)
    T[:3, 3] = position
    return _frozen(T)


def _frozen(a: np.ndarray) -> np.ndarray:
    import numpy as np  # lazily: bt-lab validate does not need numpy
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


# --------------------------------------------------------------------------------------------
# Loading

#: the watchdog the firmware accepts (WDOG 100..60000 ms, devices/arduino), in s
WATCHDOG_RANGE_S = (0.1, 60.0)
#: a dispenser's calibrated flow, mL/s: below, a dose would take days; above, a dose is under 1 ms
FLOW_RANGE_ML_PER_S = (0.001, 100.0)

TOP_KEYS = ("lab", "backend", "robot", "bench_height", "objects", "labware", "arduino", "dispensers",
            "relays", "probes", "camera", "vials", "timing")


def load_lab(path: str) -> Lab:
    """Read and validate a lab file; raise ``ConfigError`` with every problem."""
    problems = Problems()
    lab = read_lab(path, problems)
    problems.raise_if_any()
    assert lab is not None
    return lab


def loads_lab(text: str, path: str = "<lab>") -> Lab:
    """Like ``load_lab`` for a string (``path`` only names it in messages)."""
    problems = Problems()
    root = load_yaml(path, problems, text=text)
    lab = lab_from_yaml(root, path, problems) if root is not None else None
    problems.raise_if_any()
    assert lab is not None
    return lab


def read_lab(path: str, problems: Problems, where: Mark | None = None) -> Lab | None:
    """Read a lab file, adding every problem to ``problems``; ``None`` when it has any."""
    root = load_yaml(path, problems, where)
    if root is None:
        return None
    return lab_from_yaml(root, path, problems)


def lab_from_yaml(root: YNode, path: str, problems: Problems) -> Lab | None:
    """A ``Lab`` from an already loaded document (see ``load_yaml``); ``None`` on problems."""
    return _LabReader(path, problems).read(root)


def default_lab_path() -> str:
    """The default simulated lab: ``./devices/sim_lab.yaml`` when the working directory has one (a project
    made by ``bt-lab init``), else the shipped one (the checkout's, or the installed package's)."""
    from bt_lab.shipped import shipped_path

    here = os.path.join(os.getcwd(), "devices", "sim_lab.yaml")
    if os.path.isfile(here):
        return os.path.normpath(here)
    return str(shipped_path("devices") / "sim_lab.yaml")


class _LabReader:
    def __init__(self, path: str, problems: Problems):
        self.path = path
        self.problems = problems
        self.r = Reader(problems)
        self.before = len(problems)
        self.declared: set[str] = set()  # object names given, valid or not (no cascades)

    def read(self, root: YNode) -> Lab | None:
        r = self.r
        top = r.mapping(root, "the lab file", TOP_KEYS, required=("objects",),
                        at=Mark(self.path))
        if top is INVALID:
            return None
        name = r.string(top.get("lab"), "lab") if "lab" in top else \
            os.path.splitext(os.path.basename(self.path))[0]
        backend = r.choice(top.get("backend"), "backend", BACKENDS) if "backend" in top else "sim"
        real = backend == "real"
        robot = self.robot(top.get("robot"), real)
        objects = self.objects(top.get("objects"))
        arduino = self.arduino(top.get("arduino"), real, top)
        dispensers = self.dispensers(top.get("dispensers"), objects)
        relays = self.relays(top.get("relays"))
        camera = self.camera(top.get("camera"), real) if "camera" in top else None
        vials = self.vials(top.get("vials"), camera)
        probes = self.probes(top.get("probes"), real, objects, vials)
        bench = self.bench_height(top.get("bench_height")) if "bench_height" in top \
            else DEFAULT_BENCH_HEIGHT_M
        timing = self.timing(top.get("timing")) if "timing" in top else Timing()
        if "labware" in top:
            labware = read_labware(top.get("labware"), objects, self.problems, self.r, self.pose)
        else:
            labware = implied_labware(objects, vials)
        if len(self.problems) > self.before:
            return None
        check_labware(labware, bench, self.problems, implied="labware" not in top)
        if "labware" in top:
            check_vessel_names(labware, vials, probes, self.problems, dispensers)
        if len(self.problems) > self.before:
            return None
        return Lab(name=name, backend=backend, path=self.path, robot=robot, objects=objects,
                   arduino=arduino, dispensers=dispensers, relays=relays, probes=probes,
                   camera=camera, vials=vials, labware=labware, bench_height_m=bench, timing=timing)

    # -- sections ----------------------------------------------------------------------------

    def timing(self, node) -> Timing:
        m = self.r.mapping(node, "timing", [key for key, _, _ in TIMING_KEYS])
        if m is INVALID:
            return Timing()
        values = {}
        for key, field, minimum_s in TIMING_KEYS:
            if key in m:
                value = self.r.quantity(m.get(key), f"timing {key}", "duration", minimum=minimum_s,
                                        maximum=TIMING_MAX_S)
                if value is not INVALID:
                    values[field] = float(value)
        return Timing(**values)

    def robot(self, node, real):
        default_backend = "panda-python" if real else "sim"
        if node is None:
            return Robot("panda_hand_tcp", default_backend, None)
        m = self.r.mapping(node, "robot", ("tcp", "backend", "host", "model", "realtime"))
        if m is INVALID:
            return None
        tcp = self.r.name(m.get("tcp"), "robot tcp") if "tcp" in m else "panda_hand_tcp"
        backend = self.r.choice(m.get("backend"), "robot backend", ROBOT_BACKENDS) \
            if "backend" in m else default_backend
        host = self.r.string(m.get("host"), "robot host") if "host" in m else None
        model = self.r.choice(m.get("model"), "robot model", ROBOT_MODELS) if "model" in m else "panda"
        realtime = self.r.choice(m.get("realtime"), "robot realtime", ROBOT_REALTIME) \
            if "realtime" in m else "enforce"
        return Robot(tcp, backend, host, model or "panda", realtime or "enforce")

    def named_entries(self, node, what: str):
        """(name, key, value) for each entry of a mapping keyed by names."""
        m = self.r.mapping(node, what, allowed=[k for k in (node.keys() if isinstance(node, YMap)
                                                            else [])])
        if m is INVALID:
            return []
        out = []
        for k, v in m.items:
            name = self.r.key_name(k, f"a name in {what}")
            if name is INVALID:
                continue
            out.append((name, k, v))
        return out

    def objects(self, node):
        objects: dict[str, LabObject] = {}
        if node is None:
            return objects
        entries = self.named_entries(node, "objects")
        if isinstance(node, YMap) and not entries and not len(node):
            self.problems.add(node, "objects is empty; name at least one object")
        for name, key, v in entries:
            self.declared.add(name)
            what = f"object '{name}'"
            m = self.r.mapping(v, what, ("position", "yaw", "rpy", "note"),
                               required=("position",), at=key.mark)
            if m is INVALID:
                continue
            pose, rpy = self.pose_and_rpy(m, what)
            note = self.r.string(m.get("note"), f"{what} note", allow_empty=True) \
                if "note" in m else ""
            if pose is INVALID:
                continue
            objects[name] = LabObject(name, pose, tuple(rpy), key.mark, note or "")
        return objects

    def pose_and_rpy(self, m, what):
        """``position`` (metres) and ``yaw`` or ``rpy`` of mapping ``m``: (4x4 pose or INVALID, rpy)."""
        position = self.r.numbers(m.get("position"), f"{what} position (metres)", 3)
        rpy = (0.0, 0.0, 0.0)
        yaw = INVALID
        if "yaw" in m:
            yaw = self.r.quantity(m.get("yaw"), f"{what} yaw", "angle")
            if yaw is not INVALID:
                rpy = (0.0, 0.0, yaw)
        if "rpy" in m:
            angles = self.r.quantities(m.get("rpy"), f"{what} rpy", 3, "angle")
            if angles is not INVALID:
                if yaw is not INVALID and "yaw" in m and abs(angles[2] - yaw) > 1e-9:
                    self.problems.add(m.where_key("rpy"), f"{what}: yaw and rpy disagree; "
                                      "give either yaw or rpy")
                rpy = tuple(angles)
        if position is INVALID:
            return INVALID, rpy
        return pose_from(position, rpy), rpy

    def pose(self, m, what):
        return self.pose_and_rpy(m, what)[0]

    def bench_height(self, node):
        if isinstance(node, YScalar) and isinstance(node.value, str):
            v = self.r.quantity(node, "bench_height", "length")
        else:
            v = self.r.number(node, "bench_height (metres)")
        return DEFAULT_BENCH_HEIGHT_M if v is INVALID else v

    def arduino(self, node, real, top):
        if node is None:
            if real:
                self.problems.add(top.where_key("backend"),
                                  "a real lab needs an 'arduino' section with its port")
            return Arduino("sim", 115200, 2.0)
        m = self.r.mapping(node, "arduino", ("port", "baud", "watchdog", "boot_wait"))
        if m is INVALID:
            return None
        if "port" in m:
            port = self.r.string(m.get("port"), "arduino port")
        elif real:
            self.problems.add(node, "arduino is missing 'port' (e.g. /dev/ttyACM0)")
            port = INVALID
        else:
            port = "sim"
        baud = self.r.integer(m.get("baud"), "arduino baud", minimum=300) if "baud" in m \
            else 115200
        watchdog = self.r.quantity(m.get("watchdog"), "arduino watchdog", "duration",
                                   minimum=WATCHDOG_RANGE_S[0], maximum=WATCHDOG_RANGE_S[1],
                                   positive=True) if "watchdog" in m else 2.0  # the firmware's WDOG range
        if not real and port not in (INVALID, "sim"):  # a sim lab talks to the emulator only
            self.problems.add(m.where("port"), f"arduino port {port!r}: backend: sim uses the in-process "
                                             "emulator and would ignore it; say port: sim, or backend: real")
            port = INVALID
        boot_wait = self.r.quantity(m.get("boot_wait"), "arduino boot_wait", "duration", minimum=0.0,
                                    maximum=30.0) if "boot_wait" in m else (0.0 if port == "sim" else 2.0)
        if INVALID in (port, baud, watchdog, boot_wait):
            return Arduino(port, baud, watchdog)
        return Arduino(port, baud, watchdog, boot_wait)

    def dispensers(self, node, objects):
        out: dict[str, Dispenser] = {}
        if node is None:
            return out
        valves: dict[int, str] = {}
        for reagent, key, v in self.named_entries(node, "dispensers"):
            what = f"dispenser '{reagent}'"
            m = self.r.mapping(v, what, ("valve", "at", "concentration", "reservoir",
                                         "calibration", "note"),
                               required=("valve", "at", "reservoir", "calibration"), at=key.mark)
            if m is INVALID:
                continue
            valve = self.r.integer(m.get("valve"), f"{what} valve", minimum=0)
            if valve is not INVALID:
                if valve in valves:
                    self.problems.add(m.where("valve"), f"{what}: valve {valve} is already used by "
                                                      f"dispenser '{valves[valve]}'")
                else:
                    valves[valve] = reagent
            at = self.object_ref(m.get("at"), f"{what} at", objects)
            conc = self.r.quantity(m.get("concentration"), f"{what} concentration",
                                   "concentration", positive=True) \
                if "concentration" in m else None
            reservoir = self.reservoir(m.get("reservoir"), what)
            calibration = self.calibration(m.get("calibration"), what, reservoir)
            note = self.r.string(m.get("note"), f"{what} note", allow_empty=True) \
                if "note" in m else ""
            if INVALID in (valve, at, conc, reservoir, calibration, note) or None in (
                    valve, at, reservoir, calibration):
                continue
            out[reagent] = Dispenser(reagent, valve, at, reservoir, calibration, conc, note,
                                     key.mark)
        return out

    def reservoir(self, node, what):
        m = self.r.mapping(node, f"{what} reservoir", ("capacity", "volume"),
                           required=("capacity", "volume"))
        if m is INVALID:
            return INVALID
        cap = self.r.quantity(m.get("capacity"), f"{what} reservoir capacity", "volume",
                              positive=True)
        vol = self.r.quantity(m.get("volume"), f"{what} reservoir volume", "volume", minimum=0)
        if cap is INVALID or vol is INVALID or "capacity" not in m or "volume" not in m:
            return INVALID
        if vol > cap:
            self.problems.add(m.where("volume"), f"{what}: reservoir volume ({vol:g} mL) is more "
                                               f"than its capacity ({cap:g} mL)")
            return INVALID
        return Reservoir(cap, vol)

    def calibration(self, node, what, reservoir):
        m = self.r.mapping(node, f"{what} calibration", ("flow", "at_volume"),
                           required=("flow", "at_volume"))
        if m is INVALID:
            return INVALID
        flow = self.r.quantity(m.get("flow"), f"{what} calibration flow", "flow", positive=True,
                               minimum=FLOW_RANGE_ML_PER_S[0], maximum=FLOW_RANGE_ML_PER_S[1])
        at = self.r.quantity(m.get("at_volume"), f"{what} calibration at_volume", "volume",
                             minimum=0)
        if flow is INVALID or at is INVALID or "flow" not in m or "at_volume" not in m:
            return INVALID
        if reservoir not in (INVALID, None) and at > reservoir.capacity_ml:
            self.problems.add(m.where("at_volume"), f"{what}: calibration at_volume ({at:g} mL) "
                              f"is more than the reservoir capacity ({reservoir.capacity_ml:g} mL)")
            return INVALID
        return Calibration(flow, at)

    def relays(self, node):
        out: dict[str, Relay] = {}
        if node is None:
            return out
        channels: dict[int, str] = {}
        for name, key, v in self.named_entries(node, "relays"):
            what = f"relay '{name}'"
            m = self.r.mapping(v, what, ("channel",), required=("channel",), at=key.mark)
            if m is INVALID or "channel" not in m:
                continue
            ch = self.r.integer(m.get("channel"), f"{what} channel", minimum=0)
            if ch is INVALID:
                continue
            if ch in channels:
                self.problems.add(m.where("channel"), f"{what}: channel {ch} is already used by "
                                                    f"relay '{channels[ch]}'")
                continue
            channels[ch] = name
            out[name] = Relay(name, ch, key.mark)
        return out

    def probes(self, node, real, objects, vials):
        out: dict[str, Probe] = {}
        if node is None:
            return out
        devices: dict[str, tuple[str, str]] = {}  # a Go Direct name or serial -> (probe, as written)
        for name, key, v in self.named_entries(node, "probes"):
            what = f"probe '{name}'"
            m = self.r.mapping(v, what, ("kind", "driver", "vessel", "godirect"),
                               required=("kind", "vessel"), at=key.mark)
            if m is INVALID:
                continue
            knode = m.get("kind")
            if isinstance(knode, YScalar) and isinstance(knode.value, str):
                knode = YScalar(knode.value.lower(), knode.text, knode.mark)  # pH or ph
            kind = self.r.choice(knode, f"{what} kind", PROBE_KINDS)
            driver = self.r.choice(m.get("driver"), f"{what} driver", PROBE_DRIVERS) \
                if "driver" in m else ("godirect" if real else "sim")
            if real and driver == "sim":  # it would read a simulated flask on the real bench
                self.problems.add(m.where("driver"), f"{what} driver sim needs backend: sim; a real lab "
                                                   "reads its probes with driver: godirect")
                driver = INVALID
            vessel = INVALID
            vnode = m.get("vessel")
            if vnode is not None:
                vessel = self.r.name(vnode, f"{what} vessel")
                known = self.declared | set(vials)
                if vessel is not INVALID and vessel not in known:
                    self.problems.add(vnode, f"{what} vessel: no object or vial named "
                                             f"'{vessel}' in the lab{suggest(vessel, known)}")
                    vessel = INVALID
            device = None
            if "godirect" in m:
                g = self.r.mapping(m.get("godirect"), f"{what} godirect", ("device", "serial"))
                if g is not INVALID:
                    if driver != "godirect":
                        self.problems.add(m.where_key("godirect"),
                                          f"{what}: 'godirect' settings need driver: godirect")
                    if "device" in g and "serial" in g:
                        self.problems.add(g.where_key("serial"), f"{what} godirect: give the device's "
                                                                "name or its serial, not both")
                    if "device" in g:
                        device = self.r.string(g.get("device"), f"{what} godirect device")
                    elif "serial" in g:
                        device = self.r.string(g.get("serial"), f"{what} godirect serial")
                    if isinstance(device, str):  # one device read as two probes' would be two wrong logs
                        keys = {device.strip().upper(), device.strip().upper().rsplit(" ", 1)[-1]}
                        other = next((devices[k] for k in keys if k in devices), None)
                        if other is not None:
                            self.problems.add(g.where("device" if "device" in g else "serial"),
                                              f"{what} godirect: {device} is the device of probe "
                                              f"'{other[0]}' ({other[1]}); name each probe's own device")
                        devices.update({k: (name, device) for k in keys})
            if INVALID in (kind, driver, vessel, device) or "kind" not in m:
                continue
            out[name] = Probe(name, kind, driver, vessel, device, key.mark)
        return out

    def camera(self, node, real):
        what = "camera"
        m = self.r.mapping(node, what, ("name", "driver", "device", "width", "height", "intrinsics",
                                        "serial", "warmup_frames", "exposure", "white_balance",
                                        "brightness_drift"), required=("intrinsics",))
        if m is INVALID:
            return INVALID
        name = self.r.name(m.get("name"), "camera name") if "name" in m else "camera"
        driver = self.r.choice(m.get("driver"), "camera driver", CAMERA_DRIVERS) \
            if "driver" in m else ("realsense" if real else "sim")
        if real and driver == "sim":  # it would film a simulated vial on the real bench
            self.problems.add(m.where("driver"), "camera driver sim needs backend: sim; a real lab uses "
                                               "driver: realsense or opencv")
            driver = INVALID
        device: int | str | _Invalid = 0
        if "device" in m:
            dnode = m.where("device")
            scalar = self.r._scalar(dnode, "camera device", "an index or a serial number")
            device = INVALID
            if scalar is not INVALID:
                v = scalar.value
                if isinstance(v, int) and not isinstance(v, bool) and v >= 0:
                    device = v
                elif isinstance(v, str) and v.strip():
                    device = v
                else:
                    self.problems.add(dnode, "camera device must be an index (0, 1...) or a "
                                             f"serial number, got {scalar.describe()}")
        width = self.r.integer(m.get("width"), "camera width", minimum=1, maximum=100_000) \
            if "width" in m else 640
        height = self.r.integer(m.get("height"), "camera height", minimum=1, maximum=100_000) \
            if "height" in m else 480
        intr: Intrinsics | _Invalid = INVALID
        im = self.r.mapping(m.get("intrinsics"), "camera intrinsics", ("fx", "fy", "cx", "cy"),
                            required=("fx", "fy", "cx", "cy"))
        if im is not INVALID:
            vals = {k: self.r.number(im.get(k), f"camera intrinsics {k} (pixels)",
                                     positive=k in ("fx", "fy"), minimum=None)
                    for k in ("fx", "fy", "cx", "cy") if k in im}
            if len(vals) == 4 and INVALID not in vals.values():
                intr = Intrinsics(**vals)
        bare = None  # a RealSense serial written as a bare number would mean "any RealSense"
        if driver == "realsense":
            key = "serial" if "serial" in m else "device"  # the serial, else the device stands for it
            given = m.get(key)
            bare = key if isinstance(given, YScalar) and type(given.value) is int else None
        serial: str | None | _Invalid
        if bare is not None:
            node = m.where(bare)
            self.problems.add(node, f"camera {bare}: a RealSense is chosen by its serial number as text: "
                                    f'quote it ("{node.text}")')
            serial = INVALID
        else:
            serial = self.r.string(m.get("serial"), "camera serial") if "serial" in m \
                else (device if isinstance(device, str) else None)
        if "serial" in m and driver not in (INVALID, "realsense"):
            self.problems.add(m.where_key("serial"), f"camera serial is for driver: realsense (this one is {driver})")
        warmup = self.r.integer(m.get("warmup_frames"), "camera warmup_frames", minimum=0, maximum=10_000) \
            if "warmup_frames" in m else 30
        exposure = self.camera_control(m, "exposure")
        white_balance = self.camera_control(m, "white_balance")
        drift = self.r.number(m.get("brightness_drift"), "camera brightness_drift (grey levels of 255)",
                              positive=True, maximum=255.0) if "brightness_drift" in m else 8.0
        if (device is INVALID or intr is INVALID or serial is INVALID
                or INVALID in (name, driver, width, height, warmup, exposure, white_balance, drift)):
            return INVALID
        return Camera(name, driver, device, width, height, intr, m.mark, serial=serial, warmup_frames=warmup,
                      exposure=exposure, white_balance=white_balance, brightness_drift=drift)

    def camera_control(self, m, key):
        """A camera control: a number >= 0 (exposure in the driver's units, white balance in kelvin),
        'lock' (fixed at the end of the warm-up, the default) or 'auto'."""
        if key not in m:
            return "lock"
        node = m.get(key)
        if isinstance(node, YScalar) and isinstance(node.value, str):
            word = node.value.strip().lower()
            if word in ("lock", "auto"):
                return word
            self.problems.add(node, f"camera {key} must be a number, 'lock' or 'auto'; got "
                                    f"'{node.value}'{suggest(word, ('lock', 'auto'))}")
            return INVALID
        return self.r.number(node, f"camera {key} (a number, 'lock' or 'auto')", minimum=0.0)

    def vials(self, node, camera):
        out: dict[str, Vial] = {}
        if node is None:
            return out
        for name, key, v in self.named_entries(node, "vials"):
            what = f"vial '{name}'"
            m = self.r.mapping(v, what, ("click", "stir_bar"), required=("click",), at=key.mark)
            if m is INVALID:
                continue
            click: tuple[int, int] | _Invalid = INVALID
            if "click" in m:
                c = self.r.numbers(m.get("click"), f"{what} click (pixels u, v)", 2)
                if c is not INVALID:
                    u, w = c
                    if camera not in (None, INVALID) and not (
                            0 <= u < camera.width and 0 <= w < camera.height):
                        self.problems.add(m.where("click"), f"{what} click ({u:g}, {w:g}) is outside "
                                          f"the {camera.width}x{camera.height} image")
                    else:
                        click = (int(round(u)), int(round(w)))
            stir = self.r.boolean(m.get("stir_bar"), f"{what} stir_bar") if "stir_bar" in m \
                else False
            if click is INVALID or stir is INVALID:
                continue
            out[name] = Vial(name, click, stir, key.mark)
        return out

    # -- references ------------------------------------------------------------------------

    def object_ref(self, node, what, objects):
        if node is None:
            return None
        name = self.r.name(node, what)
        if name is INVALID:
            return INVALID
        if name not in objects:
            if name not in self.declared:
                self.problems.add(node, f"{what}: no object named '{name}' in the lab"
                                        f"{suggest(name, self.declared)}")
            return INVALID
        return name


__all__ = ["Lab", "LabObject", "Dispenser", "Reservoir", "Calibration", "Relay", "Probe",
           "Camera", "Intrinsics", "Vial", "Arduino", "Robot", "load_lab", "loads_lab",
           "read_lab", "lab_from_yaml", "default_lab_path", "rotation_from_rpy", "rpy_from_rotation", "NAME_KINDS"]
