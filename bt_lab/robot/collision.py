"""Collision checking of the Panda against the bench, the labware and itself: coal through pinocchio.

The arm is the Panda of ``example-robot-data``: its collision meshes (converted once to convex hulls and
cached) and box fingers on the full model, so the fingers stand where the gripper opening puts them; pairs
the SRDF disables (adjacent links, links that can never meet) are not checked. The wrist camera
(``CAMERA_BOX``) is bolted to the hand. The world is the bench top (a half-space at ``bench_height_m``) and
every labware item's convex parts (``bt_lab.config.labware``). A held item is attached to the tool from
the gripper's close to its open: it collides with the world and with the arm's links, not with the hand
and fingers that hold it (the hand too: the pick skill, taught on a vial, holds the 95 mm beaker 40 mm
above its base, so its rim stands 18 mm inside the hand's convex hull).

``CollisionChecker.check(path, scene, ...)`` checks a joint path (rows of a plan, or any trajectory's
samples): between two rows it inserts samples so that no point of the arm, the camera or the held item
moves more than ``SAMPLE_SPACING_M`` between two checks. The bound is a per-joint radius: joint ``j``
turning by ``dq`` moves no point beyond it farther than ``r_j |dq|``, where ``r_j`` is the sum of the
fixed distances between the following joint origins plus the end effector's extent (``joint_radii``).
It returns the smallest clearance and its two bodies, and every collision's sample, bodies and depth.

Speed: a broad phase of bounding spheres (vectorised over all samples) bounds every pair's distance from
below; exact distances (coal's GJK/EPA) are computed only for pairs whose bound is under the smallest
clearance found so far (less ``CLEARANCE_TOLERANCE_M``), and each one bounds the same pair's neighbouring
samples by what the bodies can move in between. The reported minimum is a true distance within 0.5 mm of
the smallest over all samples; every sample whose bound is below zero is computed, so no collision is
missed.

Allowed contacts are the caller's (``bt_lab.run.geometry`` walks a protocol): pairs of owners that may
touch (``allowed``), and pairs allowed to touch by up to ``LIP_ALLOWANCE_M`` where one body is a vessel's
``mouth`` part and the other a ``spout`` or a ``mouth`` (``lip_pairs``). Depths below
``CONTACT_TOLERANCE_M`` are touching, not collisions.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from bt_lab.config.labware import Labware, Part, coal_geometry

from .panda import Panda, panda_urdf_path

__all__ = ["CollisionChecker", "ArmModel", "Scene", "Clearance", "Collision", "MotionGeometry",
           "SAMPLE_SPACING_M", "CLEARANCE_TOLERANCE_M", "CONTACT_TOLERANCE_M", "LIP_ALLOWANCE_M", "BENCH", "FINGERS",
           "HAND", "CAMERA",
           "CAMERA_BOX", "densify"]

#: No point of the arm moves more than this between two checked samples (m).
SAMPLE_SPACING_M = 0.005
#: Two bodies closer into each other than this touch; deeper is a collision (m).
CONTACT_TOLERANCE_M = 2e-4
#: A held vessel's lip may touch a spout or a mouth it pours into or is filled from this deep (m).
LIP_ALLOWANCE_M = 0.002
#: The reported smallest clearance is within this of the smallest over all samples (m); a collision is
#: never missed: every sample whose bound is below zero is computed.
CLEARANCE_TOLERANCE_M = 5e-4
#: How many samples either side an exact distance bounds.
NEIGHBOURS = 400
BENCH = "bench"
FINGERS = ("panda_leftfinger", "panda_rightfinger")
HAND = "panda_hand"
CAMERA = "camera"
#: The wrist camera (a RealSense D415, 99 x 23 x 20 mm) as a box in the tool frame: on the hand's +x face,
#: at the height of its optical frame (devices/demo_scene.yaml: 60 mm along x, 85 mm back along z).
CAMERA_BOX = ((0.099, 0.023, 0.020), (0.0815, 0.0, -0.085))
#: The SRDF's disabled pairs are kept; the camera is bolted to the hand, which is bolted to link 7.
#: Its box lies beyond the fingers' travel (x > 32 mm, the fingers within 11 mm), so they never meet.
_CAMERA_DISABLED = (HAND, "panda_link7") + FINGERS


@dataclass(frozen=True, eq=False)
class _Body:
    """A convex body: ``owner`` (a link, ``camera``, a labware item or ``bench``), ``geometry`` (coal),
    ``local`` (owner_T_body), its bounding sphere (``centre`` in the body frame, ``radius``), ``role``."""

    name: str
    owner: str
    geometry: object
    local: np.ndarray
    centre: np.ndarray
    radius: float
    role: str = "body"


def _sphere_of_vertices(V: np.ndarray) -> tuple[np.ndarray, float]:
    centre = 0.5 * (V.min(axis=0) + V.max(axis=0))
    return centre, float(np.linalg.norm(V - centre, axis=1).max())


def _part_body(owner: str, part: Part, local: np.ndarray | None = None) -> _Body:
    T = part.pose if local is None else local @ part.pose
    return _Body(f"{owner}", owner, coal_geometry(part), np.array(T), np.zeros(3), part.bounding_radius_m,
                 part.role)


@functools.lru_cache(maxsize=4)
def _arm_geometry(urdf: str):
    """The full Panda model (fingers free) and its collision geometry as convex bodies, built once."""
    # .../share/example-robot-data/robots/panda_description/urdf/panda.urdf: package:// resolves under share
    package_dir = str(Path(urdf).parents[4])
    model = pin.buildModelFromUrdf(urdf)
    geom = pin.buildGeomFromUrdf(model, urdf, pin.COLLISION, package_dirs=[package_dir])
    bodies = []
    for g in geom.geometryObjects:
        link = model.frames[g.parentFrame].name
        G = g.geometry
        if isinstance(G, coal.BVHModelBase):
            G.buildConvexRepresentation(False)
            convex = G.convex
            V = np.asarray(convex.points(), dtype=float)
            shape = convex
        elif isinstance(G, coal.Box):
            h = np.asarray(G.halfSide)
            V = np.array([[sx * h[0], sy * h[1], sz * h[2]] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
            shape = G
        else:  # pragma: no cover - the Panda's URDF has meshes and boxes only
            raise TypeError(f"unexpected collision geometry {type(G).__name__} on {link}")
        centre, radius = _sphere_of_vertices(V)
        bodies.append((g.name, link, shape, np.array(g.placement.homogeneous), centre, radius, int(g.parentJoint)))
    return model, geom, bodies


def _srdf_disabled(srdf: str) -> set[frozenset]:
    import xml.etree.ElementTree as ET

    out = set()
    for e in ET.parse(srdf).getroot().iter("disable_collisions"):
        out.add(frozenset((e.get("link1"), e.get("link2"))))
    return out


class ArmModel:
    """The Panda's collision bodies on the full (finger-free) pinocchio model, and the wrist camera.

    ``place(Q, widths)``: every body's pose (S, B, 4, 4) and the tool's (S, 4, 4) for joint rows ``Q``
    (S, 7) rad and gripper openings ``widths`` (S,) m (each finger at half the opening)."""

    def __init__(self, tcp: str = "panda_hand_tcp", camera: bool = True):
        urdf = str(panda_urdf_path())
        self.model, self.geom, raw = _arm_geometry(urdf)
        self.data = self.model.createData()
        self.geom_data = pin.GeometryData(self.geom)
        self.tcp_id = self.model.getFrameId(tcp)
        self.bodies: list[_Body] = [_Body(name, link, shape, local, centre, radius)
                                    for name, link, shape, local, centre, radius, _ in raw]
        #: the joint each body moves with (0: the base; the fingers' prismatic joints are 8 and 9)
        self.parent = np.array([r[6] for r in raw] + ([7] if camera else []))
        self._local = np.array([b.local for b in self.bodies[: len(raw)]])
        # joint 7 to the tool, and joint 7 to each finger joint at zero opening (their axes: y and -y)
        M = self.model
        self._j7_tcp = M.frames[self.tcp_id].placement.homogeneous.copy()
        self._j7_finger = [M.jointPlacements[i].homogeneous.copy() for i in (8, 9)]
        parents = [M.parents[i] for i in range(1, 8)]
        rz = all(M.joints[i].shortname() == "JointModelRZ" for i in range(1, 8)) and parents == list(range(7))
        #: the joint placements of a chain of seven z-revolute joints (None: use pinocchio row by row)
        self._rz_chain = [M.jointPlacements[i].homogeneous.copy() for i in range(1, 8)] if rz else None
        self._finger_axis = []
        for i in (8, 9):
            axis = np.zeros(3)
            q = np.zeros(M.nq)
            q[M.idx_qs[i]] = 1.0
            pin.forwardKinematics(M, self.data, q)
            rel = (self.data.oMi[7].inverse() * self.data.oMi[i]).translation - self._j7_finger[i - 8][:3, 3]
            axis[:] = rel
            self._finger_axis.append(axis)
        self.camera = camera
        if camera:
            dims, centre = CAMERA_BOX
            local = np.eye(4)
            local[:3, 3] = centre
            self.bodies.append(_Body(CAMERA, CAMERA, coal.Box(*dims), local, np.zeros(3),
                                     0.5 * float(np.linalg.norm(dims))))
        self.n_geom = len(raw)
        srdf = panda_urdf_path().parent.parent / "srdf" / "panda.srdf"
        disabled = _srdf_disabled(str(srdf)) if srdf.is_file() else set()
        disabled |= {frozenset((CAMERA, link)) for link in _CAMERA_DISABLED}
        self.disabled = disabled
        pairs = []
        for i, a in enumerate(self.bodies):
            for j in range(i + 1, len(self.bodies)):
                b = self.bodies[j]
                if a.owner == b.owner or frozenset((a.owner, b.owner)) in disabled:
                    continue
                pairs.append((i, j))
        #: body index pairs checked for self-collision
        self.self_pairs = pairs
        self._joint_chain = self._chain_lengths()

    def _chain_lengths(self) -> np.ndarray:
        """Fixed distances between successive arm joint origins, and the tool's from joint 7 (m)."""
        q = np.r_[pin.neutral(self.model)]
        pin.forwardKinematics(self.model, self.data, q)
        origins = [self.data.oMi[i].translation.copy() for i in range(1, 8)]
        return np.array([np.linalg.norm(origins[k + 1] - origins[k]) for k in range(6)])

    def joint_radii(self, extent_m: float) -> np.ndarray:
        """``r_j`` (7,) m: no point carried by joint ``j`` is farther than this from its axis, with the end
        effector (hand, camera, held item) reaching at most ``extent_m`` from joint 7's origin."""
        tail = np.concatenate([np.cumsum(self._joint_chain[::-1])[::-1], [0.0]])
        return tail + extent_m

    def end_effector_extent(self, held: Iterable[_Body] = ()) -> float:
        """The farthest any point of the hand, the fingers (open), the camera or ``held`` (bodies in the
        tool frame) lies from joint 7's origin (m)."""
        q = np.r_[pin.neutral(self.model)]
        q[7:] = 0.04
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateGeometryPlacements(self.model, self.data, self.geom, self.geom_data)
        pin.updateFramePlacements(self.model, self.data)
        o7 = self.data.oMi[7]
        far = 0.0
        for k, b in enumerate(self.bodies[: self.n_geom]):
            if b.owner in ("panda_link7", HAND) or b.owner in FINGERS:
                M = o7.inverse() * self.geom_data.oMg[k]
                far = max(far, float(np.linalg.norm(M.rotation @ b.centre + M.translation)) + b.radius)
        tcp = (o7.inverse() * self.data.oMf[self.tcp_id]).homogeneous
        for b in list(self.bodies[self.n_geom:]) + list(held):
            c = tcp @ np.r_[b.local[:3, :3] @ b.centre + b.local[:3, 3], 1.0]
            far = max(far, float(np.linalg.norm(c[:3])) + b.radius)
        return far

    def place(self, Q: np.ndarray, widths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every body's pose (S, B, 4, 4) and the tool's (S, 4, 4); see the class docstring."""
        J, tcps = self.joint_poses(Q)
        S = len(Q)
        fingers = np.empty((S, 2, 4, 4))
        for f in range(2):
            local = np.broadcast_to(self._j7_finger[f], (S, 4, 4)).copy()
            local[:, :3, 3] += 0.5 * np.asarray(widths)[:, None] * self._finger_axis[f][None]
            fingers[:, f] = J[:, 6] @ local
        frames = np.concatenate([np.broadcast_to(np.eye(4), (S, 1, 4, 4)), J, fingers], axis=1)  # joints 0..9
        n = self.n_geom
        out = np.empty((S, len(self.bodies), 4, 4))
        out[:, :n] = frames[:, self.parent[:n]] @ self._local[None]
        for k in range(n, len(self.bodies)):
            out[:, k] = tcps @ self.bodies[k].local
        return out, tcps

    def joint_poses(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The arm joints' frames (S, 7, 4, 4) and the tool's (S, 4, 4) for rows ``Q`` (S, 7).

        The Panda's seven joints turn about their own z axes: the chain is composed for all rows at once
        (``jointPlacements`` times Rz(q)), the same as pinocchio's forward kinematics (a test compares them);
        another model falls back to pinocchio row by row."""
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        S = len(Q)
        J = np.empty((S, 7, 4, 4))
        if self._rz_chain is not None:
            T = np.broadcast_to(np.eye(4), (S, 4, 4))
            c, s_ = np.cos(Q), np.sin(Q)
            for i in range(7):
                R = np.zeros((S, 4, 4))
                R[:, 0, 0] = c[:, i]
                R[:, 0, 1] = -s_[:, i]
                R[:, 1, 0] = s_[:, i]
                R[:, 1, 1] = c[:, i]
                R[:, 2, 2] = R[:, 3, 3] = 1.0
                T = (T @ self._rz_chain[i]) @ R
                J[:, i] = T
            return J, J[:, 6] @ self._j7_tcp
        q = np.zeros(self.model.nq)
        model, data = self.model, self.data
        oMi = data.oMi
        for s in range(S):
            q[:7] = Q[s]
            pin.forwardKinematics(model, data, q)
            for i in range(7):
                J[s, i] = oMi[i + 1].homogeneous
        return J, J[:, 6] @ self._j7_tcp

    def row_radii(self, Q: np.ndarray, held: Iterable[_Body] = ()) -> np.ndarray:
        """For each interval between rows ``Q`` (N, 7): ``r`` (N-1, 7) m such that no point moving with joint
        ``j`` or beyond is farther than ``r_j`` from joint ``j``'s origin anywhere on the interval: its
        measured distance at the interval's start plus how far the later joints can carry it there."""
        held = list(held)
        J, tcps = self.joint_poses(Q)
        n = self.n_geom
        # body centres (N, B, 3): fingers taken at the hand (their reach is inside the open hand's)
        frames = np.concatenate([np.broadcast_to(np.eye(4), (len(Q), 1, 4, 4)), J], axis=1)
        parents = np.minimum(self.parent[:n], 7)
        local_c = np.einsum("kij,kj->ki", self._local[:, :3, :3], np.array([b.centre for b in self.bodies[:n]])) \
            + self._local[:, :3, 3]
        F = frames[:, parents]
        centres = np.einsum("nkij,kj->nki", F[..., :3, :3], local_c) + F[..., :3, 3]
        radii = np.array([b.radius for b in self.bodies[:n]]) + np.where(self.parent[:n] >= 8, 0.04, 0.0)
        tail = [(b.local[:3, :3] @ b.centre + b.local[:3, 3], b.radius) for b in self.bodies[n:]] + \
            [(b.local[:3, :3] @ b.centre + b.local[:3, 3], b.radius) for b in held]
        if tail:
            tc = np.einsum("nij,kj->nki", tcps[:, :3, :3], np.array([c for c, _ in tail])) + tcps[:, None, :3, 3]
            centres = np.concatenate([centres, tc], axis=1)
            radii = np.concatenate([radii, [r for _, r in tail]])
            parents = np.concatenate([parents, np.full(len(tail), 7)])
        origins = J[:, :, :3, 3]  # (N, 7, 3)
        d = np.empty((len(Q), 7))
        for j in range(7):
            mask = parents >= j + 1
            d[:, j] = (np.linalg.norm(centres[:, mask] - origins[:, j, None], axis=2) + radii[mask]).max(axis=1)
        static = self.joint_radii(self.end_effector_extent(held))
        dq = np.abs(np.diff(Q, axis=0))  # (N-1, 7)
        # what joints i > j can add to a point's distance from joint j within the interval
        carried = np.cumsum((dq * static[None])[:, ::-1], axis=1)[:, ::-1]
        carried = np.concatenate([carried[:, 1:], np.zeros((len(dq), 1))], axis=1)
        return np.minimum(d[:-1] + carried, static[None])


# --------------------------------------------------------------------------------------------
# The world and what the hand holds


@dataclass
class Scene:
    """Where every labware item stands now, what the hand holds and how far the gripper is open.

    ``poses``: name -> base_T_item (4x4); ``held``: names carried with the tool (the grasped item first,
    then what stands on it, e.g. its lid), each with ``tool_T_item`` in ``attached``; ``width_m``: the
    gripper's opening; ``on``: item -> the item it stands on (a lid on its vial)."""

    labware: Mapping[str, Labware]
    bench_height_m: float
    poses: dict = field(default_factory=dict)
    attached: dict = field(default_factory=dict)
    width_m: float = 0.08
    on: dict = field(default_factory=dict)

    @classmethod
    def of_lab(cls, lab, width_m: float = 0.08) -> Scene:
        return cls(lab.labware, lab.bench_height_m, {n: np.array(w.pose) for n, w in lab.labware.items()},
                   {}, width_m, {})

    def copy(self) -> Scene:
        return Scene(self.labware, self.bench_height_m, {n: p.copy() for n, p in self.poses.items()},
                     {n: p.copy() for n, p in self.attached.items()}, self.width_m, dict(self.on))

    @property
    def held(self) -> list[str]:
        return list(self.attached)


@dataclass(frozen=True)
class Clearance:
    """The smallest distance (m) over a motion between two bodies that may not touch, at ``time_s`` (s
    from the motion's start) / ``sample``."""

    distance_m: float
    body_a: str
    body_b: str
    sample: int
    time_s: float = float("nan")


@dataclass(frozen=True)
class Collision:
    """Two bodies ``depth_m`` (m) into each other at ``time_s`` (s from the motion's start)."""

    body_a: str
    body_b: str
    depth_m: float
    sample: int
    time_s: float = float("nan")

    def describe(self) -> str:
        return (f"{self.body_a} hits {self.body_b} at {self.time_s:.2f} s into the motion, "
                f"{self.depth_m * 1e3:.1f} mm deep")


@dataclass
class MotionGeometry:
    """The check of one motion: ``clearance`` (None when nothing was near enough to measure), the
    ``collisions`` (the first per pair of bodies, in time order), ``samples`` checked, ``pairs`` computed
    exactly."""

    clearance: Clearance | None
    collisions: list[Collision]
    samples: int
    exact_pairs: int = 0

    @property
    def ok(self) -> bool:
        return not self.collisions

    @property
    def first(self) -> Collision | None:
        return self.collisions[0] if self.collisions else None


def densify(Q: np.ndarray, radii: np.ndarray, spacing_m: float = SAMPLE_SPACING_M) -> tuple[np.ndarray, np.ndarray]:
    """Samples (M, 7) of the joint-linear path through rows ``Q`` (N, 7) so that no point moves more than
    ``spacing_m`` between two (``sum_j radii_j |dq_j|``; ``radii`` (7,) or per interval (N-1, 7)), and for
    each sample its fractional row."""
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    if len(Q) == 1:
        return Q.copy(), np.zeros(1)
    radii = np.asarray(radii, dtype=float)
    dq = (np.abs(np.diff(Q, axis=0)) * (radii if radii.ndim == 2 else radii[None])).sum(axis=1)
    n = np.maximum(1, np.ceil(dq / spacing_m).astype(int))
    rows = np.concatenate([k + np.arange(n[k]) / n[k] for k in range(len(n))] + [[len(Q) - 1.0]])
    k = np.minimum(rows.astype(int), len(Q) - 2)
    f = (rows - k)[:, None]
    return Q[k] * (1 - f) + Q[k + 1] * f, rows


# --------------------------------------------------------------------------------------------
# The checker


def _transform(T: np.ndarray):
    return coal.Transform3s(T[:3, :3], T[:3, 3])


class CollisionChecker:
    """Checks joint paths of ``panda`` against a ``Scene``. One per lab; reuse it (meshes are cached)."""

    def __init__(self, panda: Panda | None = None, camera: bool = True):
        self.arm = ArmModel(panda.tcp if panda is not None else "panda_hand_tcp", camera=camera)
        self._req = coal.DistanceRequest()
        self._res = coal.DistanceResult()
        self._bench = coal.Halfspace(np.array([0.0, 0.0, 1.0]), 0.0)
        self._cache: dict = {}

    # -- bodies ------------------------------------------------------------------------------------
    def item_bodies(self, item: Labware) -> list[_Body]:
        key = id(item)
        if key not in self._cache:
            self._cache[key] = (item, [_part_body(item.name, p) for p in item.shape.parts])
        return self._cache[key][1]

    def check(self, joint_path, scene: Scene, *, widths=None,
              allowed: Iterable[tuple[str, str]] = (), lip_pairs: Iterable[tuple[str, str]] = (),
              times=None, spacing_m: float = SAMPLE_SPACING_M) -> MotionGeometry:
        """Check ``joint_path`` (N, 7) with the world and the held items of ``scene``.

        ``widths`` (N,) the gripper opening at each row (default ``scene.width_m``); ``allowed``: owner pairs
        that may touch (``"item#role"`` for only the parts of that role of an item that stands still);
        ``lip_pairs``: owner pairs that may touch by ``LIP_ALLOWANCE_M`` at a mouth / spout;
        ``times`` (N,) s of each row (for the reports)."""
        Q = np.atleast_2d(np.asarray(joint_path, dtype=float))
        N = len(Q)
        widths = np.full(N, scene.width_m) if widths is None else np.asarray(widths, dtype=float)
        held_bodies = []
        for name in scene.attached:
            tool_T = scene.attached[name]
            for b in self.item_bodies(scene.labware[name]):
                held_bodies.append(_Body(b.name, b.owner, b.geometry, tool_T @ b.local, b.centre, b.radius, b.role))
        radii = self.arm.row_radii(Q, held_bodies) if N > 1 else self.arm.joint_radii(0.0)
        samples, rows = densify(Q, radii, spacing_m)
        w = widths[np.minimum(np.floor(rows + 1e-9).astype(int), N - 1)]
        T_arm, tcps = self.arm.place(samples, w)
        S = len(samples)
        time_of = (lambda s: float(np.interp(rows[s], np.arange(N), times))) if times is not None else \
            (lambda s: float("nan"))

        allowed_set = {frozenset(p) for p in allowed}
        lip_set = {frozenset(p) for p in lip_pairs}
        held_names = set(scene.attached)
        # moving bodies: the arm's, then the held items'
        moving = list(self.arm.bodies) + held_bodies
        nA = len(self.arm.bodies)
        T_mov = np.empty((S, len(moving), 4, 4))
        T_mov[:, :nA] = T_arm
        for m, b in enumerate(held_bodies):
            T_mov[:, nA + m] = tcps @ b.local
        statics = [_Body(BENCH, BENCH, self._bench, np.eye(4), np.zeros(3), 0.0)]
        static_poses = [np.eye(4)]
        for name, item in scene.labware.items():
            if name in held_names:
                continue
            for b in self.item_bodies(item):
                statics.append(b)
                static_poses.append(scene.poses[name] @ b.local)
        T_static = np.array(static_poses)

        # pair lists: (moving i, static j) and (moving i, moving j)
        ms_pairs, mm_pairs = [], []
        for i, a in enumerate(moving):
            for j, b in enumerate(statics):
                if b.owner == BENCH and a.owner in ("panda_link0",):
                    continue
                if frozenset((a.owner, b.owner)) in allowed_set or \
                        frozenset((a.owner, f"{b.owner}#{b.role}")) in allowed_set:
                    continue
                ms_pairs.append((i, j))
        mm_pairs = list(self.arm.self_pairs)
        gripper = set(FINGERS) | {HAND}
        for m, b in enumerate(held_bodies):
            for i, a in enumerate(self.arm.bodies):
                if a.owner in gripper or frozenset((a.owner, b.owner)) in allowed_set:
                    continue
                mm_pairs.append((i, nA + m))
            for m2 in range(m + 1, len(held_bodies)):
                b2 = held_bodies[m2]
                if b2.owner != b.owner and frozenset((b.owner, b2.owner)) not in allowed_set:
                    mm_pairs.append((nA + m, nA + m2))

        # broad phase: lower bounds of every pair's distance at every sample
        c_mov = np.einsum("smij,mj->smi", T_mov[:, :, :3, :3], np.array([b.centre for b in moving])) \
            + T_mov[:, :, :3, 3]
        r_mov = np.array([b.radius for b in moving])
        bounds, pair_of, rsum = [], [], []
        if ms_pairs:
            I = np.array([p[0] for p in ms_pairs])
            J = np.array([p[1] for p in ms_pairs])
            c_st = np.einsum("wij,wj->wi", T_static[:, :3, :3], np.array([b.centre for b in statics])) \
                + T_static[:, :3, 3]
            r_st = np.array([b.radius for b in statics])
            lb = np.linalg.norm(c_mov[:, I] - c_st[J][None], axis=2) - r_mov[I][None] - r_st[J][None]
            bench = J == 0
            if bench.any():  # the bench is a plane: its bound is the height of the sphere's bottom
                lb[:, bench] = c_mov[:, I[bench], 2] - r_mov[I[bench]][None] - scene.bench_height_m
            bounds.append(lb)
            pair_of += [("s", i, j) for i, j in ms_pairs]
            rsum.append(np.where(bench, r_mov[I], r_mov[I] + r_st[J]))
        if mm_pairs:
            I = np.array([p[0] for p in mm_pairs])
            J = np.array([p[1] for p in mm_pairs])
            bounds.append(np.linalg.norm(c_mov[:, I] - c_mov[:, J], axis=2) - r_mov[I][None] - r_mov[J][None])
            pair_of += [("m", i, j) for i, j in mm_pairs]
            rsum.append(r_mov[I] + r_mov[J])
        if not bounds:
            return MotionGeometry(None, [], S)
        LB = np.ascontiguousarray(np.concatenate(bounds, axis=1))  # (S, P); flat below is a view of it
        R_sum = np.concatenate(rsum)
        # a held item and the bodies carried by joint 7 (link 7, the hand, the camera) do not move relative
        # to each other within a phase: their distance is checked once
        # (the fingers too: they move only at the gripper's events, which end the phases)
        on_tool = lambda k: k >= nA or self.arm.parent[k] >= 7  # noqa: E731
        rigid = [p for p, (kind, i, j) in enumerate(pair_of) if kind == "m" and on_tool(i) and on_tool(j)]
        if rigid and S > 1:
            LB[1:, rigid] = math.inf

        req, res = self._req, self._res
        static_T = [coal.Transform3s(np.eye(3), np.array([0.0, 0.0, scene.bench_height_m]))] + \
            [_transform(T) for T in T_static[1:]]
        moving_T: dict = {}
        exact = 0

        def placed(s: int, i: int):
            t = moving_T.get((s, i))
            if t is None:
                t = moving_T[(s, i)] = _transform(T_mov[s, i])
            return t

        def distance(s: int, p: int) -> float:
            nonlocal exact
            exact += 1
            kind, i, j = pair_of[p]
            if kind == "s":
                b, Tb = statics[j], static_T[j]
            else:
                b, Tb = moving[j], placed(s, j)
            res.clear()
            return float(coal.distance(moving[i].geometry, placed(s, i), b.geometry, Tb, req, res))

        def names(p: int) -> tuple[str, str, str, str]:
            kind, i, j = pair_of[p]
            a = moving[i]
            b = statics[j] if kind == "s" else moving[j]
            return a.owner, b.owner, a.role, b.role

        lip = np.zeros(len(pair_of), dtype=bool)
        if lip_set:
            for p in range(len(pair_of)):
                oa, ob, ra, rb = names(p)
                if frozenset((oa, ob)) in lip_set and "mouth" in (ra, rb) and {ra, rb} <= {"spout", "mouth", "body"} \
                        and ({ra, rb} & {"spout"} or ra == rb == "mouth"):
                    lip[p] = True
        # between two samples a pair's distance changes by at most the bodies' motion (spacing_m each); two arm
        # bodies move relative to each other only by the joints between them
        def joint_of(i: int) -> int:
            return 7 if i >= nA else int(min(self.arm.parent[i], 7))

        if S > 1:
            static = self.arm.joint_radii(self.arm.end_effector_extent(held_bodies))
            reach = np.concatenate([np.zeros((S - 1, 1)),
                                    np.cumsum(np.abs(np.diff(samples, axis=0)) * static[None], axis=1)], axis=1)
            ja = np.array([joint_of(i) for _, i, _ in pair_of])
            jb = np.array([joint_of(j) if kind == "m" else 0 for kind, _, j in pair_of])
            rel = np.abs(reach[:, np.maximum(ja, jb)] - reach[:, np.minimum(ja, jb)])
            cap = np.array([spacing_m if kind == "s" else 2.0 * spacing_m for kind, _, _ in pair_of])
            steps = np.minimum(np.where(np.array([k == "s" for k, _, _ in pair_of])[None], cap[None], rel), cap[None])
        else:
            steps = np.zeros((0, len(pair_of)))

        best = math.inf
        best_at = None
        collisions: dict[frozenset, Collision] = {}
        P = LB.shape[1]
        flat = LB.ravel()  # a view: raised below as exact distances bound their neighbours
        order_lb = flat.copy()

        def visit(idx: int) -> None:
            nonlocal best, best_at
            s, p = divmod(int(idx), P)
            d = distance(s, p)
            flat[idx] = math.inf  # done
            # the pair's neighbouring samples are at least d less what the bodies moved since away
            k = NEIGHBOURS
            if s + 1 < S:
                hi = LB[s + 1:s + 1 + k, p]
                np.maximum(hi, d - np.cumsum(steps[s:s + len(hi), p]), out=hi)
            if s > 0:
                lo = LB[max(0, s - k):s, p][::-1]
                np.maximum(lo, d - np.cumsum(steps[s - len(lo):s, p][::-1]), out=lo)
            if lip[p]:
                if d < -LIP_ALLOWANCE_M:
                    self._collide(collisions, names(p), -d, s, time_of)
                return
            if d < -CONTACT_TOLERANCE_M:
                self._collide(collisions, names(p), -d, s, time_of)
            if d < best:
                best, best_at = d, (s, p)

        # seed the best clearance with the likely nearest pairs (a sphere bound is loosest for big bodies:
        # rank by centre distance less half the radii), then visit every bound below it, nearest first
        guess = (order_lb.reshape(S, P) + 0.5 * R_sum[None]).ravel()
        for idx in np.argpartition(guess, min(24, guess.size - 1))[: min(24, guess.size)]:
            if flat[idx] != math.inf:
                visit(int(idx))
        cand = np.flatnonzero(order_lb < max(best, CONTACT_TOLERANCE_M))
        cand = cand[np.argsort(order_lb[cand])]
        for idx in cand:
            if order_lb[idx] >= max(best - CLEARANCE_TOLERANCE_M, 0.0):
                break
            if flat[idx] >= max(best - CLEARANCE_TOLERANCE_M, 0.0):
                continue  # done, or bounded away by a neighbour's exact distance
            visit(int(idx))
        clearance = None
        if best_at is not None:
            s, p = best_at
            oa, ob, _, _ = names(p)
            clearance = Clearance(best, oa, ob, s, time_of(s))
        ordered = sorted(collisions.values(), key=lambda c: (rows[c.sample], -c.depth_m))
        return MotionGeometry(clearance, ordered, S, exact)

    @staticmethod
    def _collide(collisions: dict, names, depth: float, s: int, time_of) -> None:
        oa, ob = names[0], names[1]
        key = frozenset((oa, ob))
        prev = collisions.get(key)
        if prev is None:
            collisions[key] = Collision(oa, ob, depth, s, time_of(s))
        elif s < prev.sample or depth > prev.depth_m:
            # the first contact's time, the deepest penetration of the pair over the motion
            first = s if s < prev.sample else prev.sample
            collisions[key] = Collision(oa, ob, max(depth, prev.depth_m), first, time_of(first))
