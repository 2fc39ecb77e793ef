"""The labware model: what each thing on the bench is, how big it is, its collision shape, how it is held.

A lab file's ``labware:`` section names the things on the bench (``docs/lab-file.md``)::

    labware:
      vial_a:  {kind: vial, at: vial_a_pick}             # stands where its pick pose says
      rack:    {kind: box, position: [0.38, -0.34, 0], size: [0.06, 0.14, 0.04]}
      mantle:  {kind: cylinder, position: [0.55, 0.15, 0], radius: 0.07, height: 0.05}

``read_labware`` turns it into ``Labware`` records (``Lab.labware``): ``kind``, ``pose`` (4x4 base_T_item,
metres), ``shape`` (convex ``Part`` primitives in the item's frame), and what a chemist and the planner need:
``capacity_ml`` (None when it is not a vessel), ``grasp_width_m`` (the gripper's opening when it closes on
the item; None when it cannot be grasped), ``grasp_height_m``, ``mouth_height_m``, ``movable``.

Frames (as in ``devices/demo_scene.yaml``): a vial's or a beaker's origin is the centre of its base, z up,
the beaker's lip on its +x side; a lid's frame is where a vial would stand to be grasped at the lid's rim
(``LID_BELOW_M`` below the lid's own base: lids are picked with the skill taught on a vial); the flask's
origin is the centre of its mouth; a dispenser's is its spout's outlet; a stir plate's is the top of its
speed knob (z along the knob's axis); a ``box``'s or a ``cylinder``'s is the centre of its bottom face.

Lab checks (``check_labware``): two items that overlap (by more than ``OVERLAP_TOLERANCE_M``), an item
below the bench top (``Lab.bench_height_m``) and an item out of the arm's reach are refused, located.

A lab file without a ``labware:`` section keeps working: ``implied_labware`` makes the items that the
simulated lab used to guess from the object names (``*_pick`` and the lab's vials, ``flask``,
``stir_plate``, ``*_dispenser``), and says so in each record's ``note``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np


from bt_lab.config.fields import INVALID, Reader, suggest
from bt_lab.config.located import Mark, Problems, YMap, YScalar

__all__ = ["Labware", "Part", "Shape", "Kind", "KINDS", "Vessel", "VESSELS", "LID_BELOW_M",
           "OVERLAP_TOLERANCE_M", "ARM_SHOULDER", "ARM_REACH_M", "DEFAULT_BENCH_HEIGHT_M",
           "read_labware", "implied_labware", "moved_labware", "check_labware", "check_vessel_names", "make_labware",
           "lowest_z"]

#: The bench top's height when the lab file does not say (m): the Panda's base stands on the bench.
DEFAULT_BENCH_HEIGHT_M = 0.0
#: Two items closer than this into each other overlap (m); touching (a vial on its stand) is fine.
OVERLAP_TOLERANCE_M = 1e-3
#: The Panda's shoulder (joint 2's axis, base frame) and the farthest any point of its hand reaches from it
#: (m; Franka's datasheet gives 855 mm to the flange, plus the hand). ``bt_lab.robot.Panda.reach`` is the
#: model's own bound; a test keeps the two consistent.
ARM_SHOULDER = (0.0, 0.0, 0.333)
ARM_REACH_M = 1.0
#: A lid's frame lies this far below the lid's base (see the module docstring).
LID_BELOW_M = 0.032


# --------------------------------------------------------------------------------------------
# Shapes


@dataclass(frozen=True, eq=False)
class Part:
    """One convex primitive of a shape. ``kind`` is ``box`` (``dims`` = full lengths x, y, z), ``cylinder``
    (``dims`` = radius, height; axis z) or ``sphere`` (``dims`` = radius,). ``pose`` is item_T_part with the
    part's centre at its origin. ``role`` tells the collision checker what the part is for: ``body``, or
    ``spout`` (a dispenser's outlet), ``mouth`` (a neck or rim something is poured into), ``knob``."""

    kind: str
    dims: tuple
    pose: np.ndarray
    role: str = "body"

    @property
    def bounding_radius_m(self) -> float:
        """The radius of the smallest sphere about the part's centre that holds it."""
        if self.kind == "box":
            return 0.5 * math.sqrt(sum(d * d for d in self.dims))
        if self.kind == "cylinder":
            return math.hypot(self.dims[0], 0.5 * self.dims[1])
        return float(self.dims[0])


@dataclass(frozen=True, eq=False)
class Shape:
    """A collision shape: convex ``parts`` in the item's frame."""

    parts: tuple

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        """(centre in the item's frame, radius) of a sphere that holds every part."""
        import numpy as np  # lazily: bt-lab validate does not need numpy
        centres = np.array([p.pose[:3, 3] for p in self.parts])
        centre = 0.5 * (centres.min(axis=0) + centres.max(axis=0))
        radius = max(float(np.linalg.norm(p.pose[:3, 3] - centre)) + p.bounding_radius_m for p in self.parts)
        return centre, radius


def _at(x=0.0, y=0.0, z=0.0) -> np.ndarray:
    import numpy as np  # lazily: bt-lab validate does not need numpy
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return _frozen(T)


def _frozen(a) -> np.ndarray:
    import numpy as np  # lazily: bt-lab validate does not need numpy
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _cylinder(radius, height, z0=0.0, role="body") -> Part:
    """An upright cylinder from ``z0`` up by ``height``."""
    return Part("cylinder", (float(radius), float(height)), _at(z=z0 + 0.5 * height), role)


def _box(x, y, z, z0=0.0, role="body", cx=0.0, cy=0.0) -> Part:
    """A box whose bottom face's centre is at (cx, cy, z0)."""
    return Part("box", (float(x), float(y), float(z)), _at(cx, cy, z0 + 0.5 * z), role)


#: Where the rim of an open vessel counts as its mouth (m below the top).
RIM_M = 0.004


# --------------------------------------------------------------------------------------------
# Kinds


@dataclass(frozen=True)
class Kind:
    """A kind of labware and its defaults (metres, mL). ``size`` says what a lab file's ``size`` means for
    this kind (None: the kind takes no ``size``). ``holdable``: a grasp carries it away (``movable``)."""

    name: str
    description: str
    size: tuple[str, ...] | None
    default_size: tuple[float, ...] | None
    capacity_ml: float | None
    holdable: bool
    grasped: bool  # the gripper closes on it (a knob is grasped, not carried)


KINDS: dict[str, Kind] = {k.name: k for k in (
    Kind("vial", "a 20 mL scintillation vial; frame at the centre of its base", ("diameter", "height"),
         (0.028, 0.061), 20.0, True, True),
    Kind("beaker", "a 250 mL beaker; frame at the centre of its base, its lip on the +x side",
         ("diameter", "height"), (0.070, 0.095), 250.0, True, True),
    Kind("flask", "a 500 mL round-bottom flask; frame at the centre of its mouth",
         ("bulb diameter", "neck length"), (0.105, 0.035), 500.0, False, False),
    Kind("lid", "a vial's screw lid; frame where a vial would stand to be grasped at the lid's rim, "
         f"{LID_BELOW_M * 1e3:g} mm below the lid's base", ("diameter", "height"), (0.030, 0.015), None,
         True, True),
    Kind("stir_plate", "a magnetic stir plate's control housing with its speed knob; frame at the top of "
         "the knob, z along its axis", ("x", "y", "z"), (0.06, 0.06, 0.025), None, False, True),
    Kind("dispenser", "a dispenser's valve block, set back from its outlet; frame at the outlet, x away from "
         "the robot", ("x", "y", "z"), (0.04, 0.04, 0.06), None, False, False),
    Kind("box", "a box; frame at the centre of its bottom face", ("x", "y", "z"), None, None, False, False),
    Kind("cylinder", "an upright cylinder; frame at the centre of its bottom face", None, None, None, False,
         False),
)}

#: The knob stands taller than the fingers reach down it (the grasp depth plus the fingertips' 9.5 mm past the
#: tool point, 21.5 mm), so the fingers close on the knob clear of the housing under it.
KNOB_RADIUS_M, KNOB_HEIGHT_M, KNOB_GRASP_DEPTH_M = 0.015, 0.025, 0.012
#: A dispenser's valve block stands this far along its x (away from the robot) from the outlet, its bottom
#: this far above it; the flexible feed tube down to the outlet is not modelled (docs/geometry.md).
VALVE_SET_BACK_M, VALVE_ABOVE_M = 0.16, 0.03
VESSEL_GRASP_HEIGHT_M = 0.040  # a vial or a beaker is held 40 mm above its base (devices/demo_scene.yaml)


@dataclass(frozen=True)
class Vessel:
    """A kind of vessel as the simulated world uses it: outer ``diameter_m``, ``height_m`` (the mouth above
    the frame), ``grasp_height_m`` (the tool point above the frame when held; for the knob, minus the grasp
    depth), ``capacity_ml``. For the flask, whose frame is at its mouth, ``height_m`` is 0 and
    ``diameter_m`` is the neck's."""

    kind: str
    diameter_m: float
    height_m: float
    grasp_height_m: float
    capacity_ml: float


#: The kinds' default geometry as the simulated world reads it (moved here from ``bt_lab.sim.world``).
VESSELS = {
    "vial": Vessel("vial", 0.028, 0.061, VESSEL_GRASP_HEIGHT_M, 20.0),
    "beaker": Vessel("beaker", 0.070, 0.095, VESSEL_GRASP_HEIGHT_M, 250.0),
    # a lid's grasp point is a vial's (40 mm up its frame), LID_BELOW_M under its own base
    "lid": Vessel("lid", 0.030, 0.015, VESSEL_GRASP_HEIGHT_M, 0.0),
    "flask": Vessel("flask", 0.030, 0.0, 0.0, 500.0),
    "knob": Vessel("knob", 2 * KNOB_RADIUS_M, 0.0, -KNOB_GRASP_DEPTH_M, 0.0),
}


@dataclass(frozen=True, eq=False)
class Labware:
    """One thing on the bench. ``pose`` is base_T_item (4x4, metres, read-only); ``shape`` its collision
    shape in that frame; ``at`` the lab object it stands at (None when given by position); ``size`` the
    dimensions used (see ``Kind.size``). ``capacity_ml`` None: not a vessel. ``grasp_width_m`` (m) is the
    gripper's opening when it closes on the item, None when it cannot be grasped; ``grasp_height_m`` the
    tool point's height above the frame then. ``mouth_height_m``: a vessel's mouth above its frame.
    ``movable``: a grasp carries it (a stir plate's knob is grasped, not carried)."""

    name: str
    kind: str
    pose: np.ndarray
    shape: Shape
    mark: Mark
    at: str | None = None
    size: tuple = ()
    capacity_ml: float | None = None
    grasp_width_m: float | None = None
    grasp_height_m: float | None = None
    mouth_height_m: float | None = None
    diameter_m: float = 0.0
    movable: bool = False
    note: str = ""

    @property
    def position(self) -> np.ndarray:
        return self.pose[:3, 3].copy()

    @property
    def is_vessel(self) -> bool:
        return self.capacity_ml is not None

    @property
    def vessel(self) -> Vessel:
        """This item as the simulated world's ``Vessel`` (the knob for a stir plate)."""
        if self.kind == "stir_plate":
            return Vessel("knob", 2 * KNOB_RADIUS_M, 0.0, -KNOB_GRASP_DEPTH_M, 0.0)
        kind = self.kind if self.kind in VESSELS else "vial"
        return Vessel(kind, self.diameter_m, self.mouth_height_m or 0.0, self.grasp_height_m or 0.0,
                      self.capacity_ml or 0.0)


def places_of(name: str, objects: Iterable[str]) -> tuple[str, ...]:
    """The lab objects that are places of item ``name``: those named ``<name>_*`` (``vial_a_pick``,
    ``vial_a_stand``, ``lid_a_on_vial``), in the lab file's order. The lab file says which poses belong to
    which thing by this naming rule alone."""
    prefix = name + "_"
    return tuple(n for n in objects if n.startswith(prefix))


def moved_labware(item: Labware, pose) -> Labware:
    """``item`` standing at ``pose`` instead (its shape moves with it)."""
    return dataclasses.replace(item, pose=_frozen(pose))


def make_labware(name: str, kind: str, pose, *, size=None, grasp_width_m=None, capacity_ml=None,
                 at=None, mark: Mark | None = None, note: str = "") -> Labware:
    """A ``Labware`` of ``kind`` at ``pose`` with the kind's defaults where ``size``/... are None.
    ``size``: see ``KINDS[kind].size`` (a cylinder's is (radius, height))."""
    spec = KINDS[kind]
    given = size if size is not None else spec.default_size
    if given is None:  # a box's or a cylinder's
        raise TypeError(f"make_labware: a {kind} has no default size; give size=")
    size = tuple(float(s) for s in given)
    mark = mark or Mark("<labware>")
    pose = _frozen(pose)
    grasp_height = mouth = None
    diameter = 0.0
    parts: tuple[Part, ...]
    if kind in ("vial", "beaker"):
        d, h = size
        parts = (_cylinder(d / 2, h - RIM_M), _cylinder(d / 2, RIM_M, h - RIM_M, role="mouth"))
        width, grasp_height, mouth, diameter = d, min(VESSEL_GRASP_HEIGHT_M, 0.8 * h), h, d
    elif kind == "lid":
        d, h = size
        parts = (_cylinder(d / 2, h, LID_BELOW_M),)
        width, grasp_height, diameter = d, VESSEL_GRASP_HEIGHT_M, d
    elif kind == "flask":
        bulb, neck = size
        r = bulb / 2
        neck_r = VESSELS["flask"].diameter_m / 2
        centre = -(neck + math.sqrt(max(r * r - neck_r * neck_r, 0.0)))
        parts = (_cylinder(neck_r, neck - RIM_M, -neck), _cylinder(neck_r, RIM_M, -RIM_M, role="mouth"),
                 Part("sphere", (r,), _at(z=centre)))
        width, mouth, grasp_height, diameter = None, 0.0, 0.0, 2 * neck_r
    elif kind == "stir_plate":
        x, y, z = size
        parts = (_cylinder(KNOB_RADIUS_M, KNOB_HEIGHT_M, -KNOB_HEIGHT_M, role="knob"),
                 _box(x, y, z, -KNOB_HEIGHT_M - z))
        width, grasp_height, diameter = 2 * KNOB_RADIUS_M, -KNOB_GRASP_DEPTH_M, 2 * KNOB_RADIUS_M
    elif kind == "dispenser":
        x, y, z = size
        parts = (_box(x, y, z, VALVE_ABOVE_M, cx=VALVE_SET_BACK_M),)
        width = None
    elif kind == "box":
        parts = (_box(*size),)
        width = None
    elif kind == "cylinder":
        r, h = size
        parts = (_cylinder(r, h),)
        width = None
    else:  # pragma: no cover - KINDS[kind] raised already
        raise KeyError(kind)
    if grasp_width_m is not None:
        width = float(grasp_width_m)
    if kind in ("box", "cylinder") and width is not None:
        grasp_height = size[-1] / 2  # held at half its height
    movable = spec.holdable or (kind in ("box", "cylinder") and width is not None)
    capacity = float(capacity_ml) if capacity_ml is not None else spec.capacity_ml
    if capacity is not None and spec.capacity_ml is not None and capacity_ml is None and \
            spec.default_size is not None and size != spec.default_size and kind in ("vial", "beaker"):
        # a vessel of another size than the kind's default holds in proportion to its inner volume
        d0, h0 = spec.default_size
        capacity = spec.capacity_ml * (size[0] / d0) ** 2 * (size[1] / h0)
    return Labware(name=name, kind=kind, pose=pose, shape=Shape(parts), mark=mark, at=at, size=size,
                   capacity_ml=capacity, grasp_width_m=width, grasp_height_m=grasp_height,
                   mouth_height_m=mouth, diameter_m=diameter, movable=movable, note=note)


# --------------------------------------------------------------------------------------------
# Reading the section


ITEM_KEYS = ("kind", "at", "position", "yaw", "rpy", "size", "radius", "height", "grasp_width", "capacity",
             "note")


def _length(r: Reader, node, what: str, positive: bool = True):
    """A length: a number of metres or a quantity such as '12 cm'."""
    if isinstance(node, YScalar) and isinstance(node.value, str):
        v = r.quantity(node, what, "length", positive=positive)
    else:
        v = r.number(node, f"{what} (metres)", positive=positive)
    return v


def read_labware(node, objects: Mapping, problems: Problems, reader: Reader, read_pose) -> dict:
    """The ``labware:`` section as ``{name: Labware}``. ``objects`` are the lab's objects (for ``at``);
    ``read_pose(m, what, key)`` reads ``position`` + ``yaw``/``rpy`` of mapping ``m`` as a 4x4 pose (or
    INVALID). Every problem goes to ``problems``."""
    out: dict[str, Labware] = {}
    r = reader
    m = r.mapping(node, "labware", allowed=node.keys() if isinstance(node, YMap) else [])
    if m is INVALID:
        return out
    for key, v in m.items:
        name = r.key_name(key, "a name in labware")
        if name is INVALID:
            continue
        what = f"labware '{name}'"
        item = r.mapping(v, what, ITEM_KEYS, required=("kind",), at=key.mark)
        if item is INVALID:
            continue
        kind = r.choice(item.get("kind"), f"{what} kind", tuple(KINDS)) if "kind" in item else INVALID
        spec = KINDS.get(kind) if kind is not INVALID else None
        pose = INVALID
        at = None
        if "at" in item:
            for other in ("position", "yaw", "rpy"):
                if other in item:
                    problems.add(item.where_key(other), f"{what}: give either 'at' (an object's pose) or "
                                                       "'position' (with yaw or rpy), not both")
            at = r.name(item.get("at"), f"{what} at")
            if at is not INVALID:
                if at not in objects:
                    problems.add(item.where("at"), f"{what} at: no object named '{at}' in the lab"
                                                 f"{suggest(at, objects)}")
                    at = INVALID
                else:
                    pose = objects[at].pose
        elif "position" in item:
            pose = read_pose(item, what)
        else:
            problems.add(key.mark, f"{what} is missing 'at' (an object's name) or 'position'")
        size = None
        grasp = None
        capacity = None
        if spec is not None:
            size = _read_size(r, problems, item, what, spec)
            if "grasp_width" in item:
                if spec.name in ("flask", "dispenser", "stir_plate"):
                    problems.add(item.where_key("grasp_width"), f"{what}: a {spec.name} is not held; "
                                                               "it takes no grasp_width")
                    grasp = INVALID
                else:
                    grasp = _length(r, item.get("grasp_width"), f"{what} grasp_width")
                    if grasp is not INVALID and grasp > 0.08:
                        problems.add(item.where("grasp_width"), f"{what} grasp_width {grasp * 1e3:g} mm is wider "
                                                              "than the Panda's hand opens (80 mm)")
                        grasp = INVALID
            if "capacity" in item:
                if spec.capacity_ml is None:
                    problems.add(item.where_key("capacity"), f"{what}: a {spec.name} is not a vessel; it "
                                                            "takes no capacity")
                    capacity = INVALID
                else:
                    capacity = r.quantity(item.get("capacity"), f"{what} capacity", "volume", positive=True)
        note = r.string(item.get("note"), f"{what} note", allow_empty=True) if "note" in item else ""
        if spec is None or any(v is INVALID for v in (pose, at, size, grasp, capacity, note)):
            continue
        out[name] = make_labware(name, spec.name, pose, size=size, grasp_width_m=grasp, capacity_ml=capacity,
                                 at=at, mark=key.mark, note=note or "")
    return out


def _read_size(r: Reader, problems: Problems, item, what: str, spec: Kind):
    if spec.name == "cylinder":
        for k in ("size",):
            if k in item:
                problems.add(item.where_key(k), f"{what}: a cylinder takes 'radius' and 'height', not 'size'")
                return INVALID
        missing = [k for k in ("radius", "height") if k not in item]
        for k in missing:
            problems.add(item.mark, f"{what} is missing '{k}' (a cylinder takes radius and height, metres)")
        if missing:
            return INVALID
        radius = _length(r, item.get("radius"), f"{what} radius")
        height = _length(r, item.get("height"), f"{what} height")
        return INVALID if radius is INVALID or height is INVALID else (radius, height)
    assert spec.size is not None  # only a cylinder's is None, and a cylinder was read above
    for k in ("radius", "height"):
        if k in item:
            problems.add(item.where_key(k), f"{what}: '{k}' is for a cylinder; a {spec.name} takes "
                         + (f"size: [{', '.join(spec.size)}]" if spec.size else "no size"))
            return INVALID
    if "size" not in item:
        if spec.default_size is None:
            problems.add(item.mark, f"{what} is missing 'size' (a {spec.name} takes size: "
                                    f"[{', '.join(spec.size)}], metres)")
            return INVALID
        return None
    seq = r.sequence(item.get("size"), f"{what} size")
    if seq is INVALID:
        return INVALID
    n = len(spec.size)
    if len(seq) != n:
        problems.add(seq, f"{what} size must be [{', '.join(spec.size)}] ({n} lengths, metres), got "
                          f"{len(seq)} item{'s' if len(seq) != 1 else ''}")
        return INVALID
    values = [_length(r, s, f"{what} size {label}") for s, label in zip(seq, spec.size)]
    return INVALID if any(v is INVALID for v in values) else tuple(values)


# --------------------------------------------------------------------------------------------
# Labs without a labware section


def implied_labware(objects: Mapping, vials: Mapping) -> dict:
    """What the simulated lab used to guess from the object names, for a lab file without ``labware:``:
    each ``<thing>_pick`` (and each lab vial with only a ``<vial>_stand``) is a vial, a lid (``lid*``) or a
    beaker (``beaker*``); ``flask``/``*_flask`` a flask; ``stir_plate`` a stir plate; ``*_dispenser`` a
    dispenser."""
    out: dict[str, Labware] = {}
    note = "implied by the object names (the lab file has no labware section)"
    movables = [n[: -len("_pick")] for n in objects if n.endswith("_pick") and len(n) > len("_pick")]
    for vial in vials:
        if vial not in movables and f"{vial}_stand" in objects:
            movables.append(vial)
    for name in movables:
        if name in vials:
            kind = "vial"
        elif name.startswith("lid"):
            kind = "lid"
        elif name.startswith("beaker"):
            kind = "beaker"
        else:
            kind = "vial"
        at = f"{name}_pick" if f"{name}_pick" in objects else f"{name}_stand"
        out[name] = make_labware(name, kind, objects[at].pose, at=at, mark=objects[at].mark, note=note)
    for name, obj in objects.items():
        if name in out:
            continue
        if name == "flask" or name.endswith("_flask"):
            kind = "flask"
        elif name == "stir_plate":
            kind = "stir_plate"
        elif name.endswith("_dispenser"):
            kind = "dispenser"
        else:
            continue
        out[name] = make_labware(name, kind, obj.pose, at=name, mark=obj.mark, note=note)
    return out


# --------------------------------------------------------------------------------------------
# Checks


def lowest_z(part: Part, item_pose: np.ndarray) -> float:
    """The lowest z (base frame) of a part of an item at ``item_pose``."""
    import numpy as np  # lazily: bt-lab validate does not need numpy
    T = np.asarray(item_pose) @ part.pose
    R, c = T[:3, :3], T[:3, 3]
    if part.kind == "box":
        half = 0.5 * np.asarray(part.dims)
        return float(c[2] - np.abs(R[2, :]) @ half)
    if part.kind == "cylinder":
        r, h = part.dims
        axis_z = abs(float(R[2, 2]))
        return float(c[2] - 0.5 * h * axis_z - r * math.sqrt(max(0.0, 1.0 - axis_z * axis_z)))
    return float(c[2] - part.dims[0])


def coal_geometry(part: Part):
    """The part as a coal shape (centred at its origin, as coal's primitives are)."""
    import coal

    if part.kind == "box":
        return coal.Box(*part.dims)
    if part.kind == "cylinder":
        return coal.Cylinder(part.dims[0], part.dims[1])
    return coal.Sphere(part.dims[0])


def penetration_m(a: Labware, b: Labware) -> float:
    """How deep two items' shapes are in each other (m; 0 or less: apart or touching)."""
    import coal

    req, res = coal.DistanceRequest(), coal.DistanceResult()
    deepest = -math.inf
    for pa in a.shape.parts:
        Ta = a.pose @ pa.pose
        ga = coal_geometry(pa)
        for pb in b.shape.parts:
            Tb = b.pose @ pb.pose
            res.clear()
            d = coal.distance(ga, coal.Transform3s(Ta[:3, :3], Ta[:3, 3]), coal_geometry(pb),
                              coal.Transform3s(Tb[:3, :3], Tb[:3, 3]), req, res)
            deepest = max(deepest, -float(d))
    return deepest


def check_labware(labware: Mapping, bench_height_m: float, problems: Problems, implied: bool = False) -> None:
    """Refuse (add to ``problems``) overlapping items, items below the bench top and items out of reach.
    Labware ``implied`` by the object names (no ``labware:`` section) is only checked for overlaps: its
    sizes are guesses."""
    import numpy as np  # lazily: bt-lab validate does not need numpy
    items = list(labware.values())
    spheres = {w.name: w.shape.bounding_sphere() for w in items}
    centres = {w.name: w.pose[:3, :3] @ spheres[w.name][0] + w.pose[:3, 3] for w in items}
    shoulder = np.array(ARM_SHOULDER)
    for w in ([] if implied else items):
        low = min(lowest_z(p, w.pose) for p in w.shape.parts)
        if low < bench_height_m - OVERLAP_TOLERANCE_M:
            problems.add(w.mark, f"labware '{w.name}' ({w.kind}) reaches {(bench_height_m - low) * 1e3:.1f} mm "
                                 f"below the bench top (z = {bench_height_m:g} m)")
        nearest = float(np.linalg.norm(centres[w.name] - shoulder)) - spheres[w.name][1]
        if nearest > ARM_REACH_M:
            problems.add(w.mark, f"labware '{w.name}' ({w.kind}) is out of the arm's reach: its nearest point "
                                 f"is {nearest:.2f} m from the shoulder, the arm reaches {ARM_REACH_M:g} m")
    for i, a in enumerate(items):
        for b in items[i + 1:]:
            gap = float(np.linalg.norm(centres[a.name] - centres[b.name])) - spheres[a.name][1] - spheres[b.name][1]
            if gap > 0:
                continue
            depth = penetration_m(a, b)
            if depth > OVERLAP_TOLERANCE_M:
                first, second = sorted((a, b), key=lambda w: (w.mark.line, w.mark.col))
                problems.add(second.mark, f"labware '{second.name}' ({second.kind}) overlaps '{first.name}' "
                                          f"({first.kind}, {first.mark}) by {depth * 1e3:.1f} mm")


def check_vessel_names(labware: Mapping, vials: Mapping, probes: Mapping, problems: Problems,
                       dispensers: Mapping | None = None) -> None:
    """Refuse a watched vial (``vials:``) that is not a vessel of the labware, a probe whose ``vessel``
    is not one (by its name, or the object it stands at), and a dispenser with no labware item named as
    its ``at`` object or standing there. The simulated world's containers are the labware's vessels and
    the collision check sees only the labware: without this, a vial added only to ``vials:`` would
    silently not exist, and the motions under an undeclared dispenser would not be checked against it."""
    for reagent, d in (dispensers or {}).items():
        if d.at in labware or any(w.at == d.at for w in labware.values()):
            continue
        problems.add(d.mark, f"dispenser '{reagent}': nothing in the lab's labware is '{d.at}' or stands there; "
                             f"add it (e.g. '{d.at}: {{kind: dispenser, at: {d.at}}}') so that the motions "
                             "under it are checked against it")
    vessels = {n: w for n, w in labware.items() if w.is_vessel}
    for name, vial in vials.items():
        item = labware.get(name)
        if item is None:
            problems.add(vial.mark, f"vial '{name}' is not in the lab's labware: add it there too, e.g. "
                                    f"'{name}: {{kind: vial, at: {name}_pick}}'{suggest(name, vessels)}")
        elif not item.is_vessel:
            problems.add(vial.mark, f"vial '{name}' is a {item.kind} in the labware ({item.mark}), not a vessel")
    for name, probe in probes.items():
        vessel = probe.vessel
        item = labware.get(vessel)
        if item is None:
            item = next((w for w in labware.values() if w.at == vessel), None)
        what = f"probe '{name}' vessel"
        if item is None:
            at = sorted(vessels) + sorted(w.at for w in vessels.values() if w.at)
            problems.add(probe.mark, f"{what}: no vessel in the lab's labware is '{vessel}' or stands there; "
                                     f"add it to the labware (e.g. '{vessel}: {{kind: flask, at: {vessel}}}')"
                                     f"{suggest(vessel, at)}")
        elif not item.is_vessel:
            problems.add(probe.mark, f"{what}: '{vessel}' is a {item.kind} ({item.name}), not a vessel")
