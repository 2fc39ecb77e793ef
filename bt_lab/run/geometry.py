"""The geometry pre-flight: the protocol's motions run forward through the bench, item by item.

Walking the skill leaves in the order pre-flight plans them (``preflight.skill_leaves_in_order``), it keeps
a ``Scene``: where each labware item stands, what the hand holds and how far the gripper is open. Each
motion is checked by ``bt_lab.robot.collision.CollisionChecker`` (samples dense enough that no point of the
arm or what it holds moves more than 5 mm between two checks), phase by phase between its gripper events:

- **close**: the item whose grasp point is nearest the tool point (within ``GRASP_REACH_M``) is grasped;
  a movable one is attached to the tool, with whatever stands on it (a lid goes with its vial); the
  gripper's opening becomes the item's grasp width. A close on nothing refuses the motion: what the hand
  would carry there is not in the lab file's labware, so nothing it carries could be checked.
- **open**: what the hand holds is let go; the grasped item stands at the leaf's object pose when it is
  within ``PLACE_SNAP_M`` of it (a place leaves it at the place pose), else where it was released.

Allowed contacts: the fingers with the items the motion closes on or lets go, those items with the
surfaces they stand on (the bench, a stand, the vial a lid is put on), an item with what stands on it,
and by up to 2 mm a held vessel's lip with the spout or the mouth of the leaf's object (the dispenser
it is filled from, the flask it pours into). Everything else is a collision.

What is checked is the motion as the arm executes it: its ``Trajectory`` (``bt_lab.robot.timelaw``, the
lab's ``robot.model`` at the ``SimulatedRobot``'s speed scale), its spline's path timed by its ``s(t)``
(``phase_samples``), densified as ever to 5 mm, not the planner's rows; times are the trajectory's, the arm standing
still for 0.8 s per gripper action.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bt_lab.config.labware import lowest_z
from bt_lab.robot.collision import BENCH, FINGERS, HAND, Collision, CollisionChecker, MotionGeometry, Scene
from bt_lab.robot.timelaw import TrajectoryError, trajectory
from bt_lab.tree import registry

__all__ = ["GeometryResult", "check_geometry", "motion_geometry", "GeometryGuard", "protocol_guard", "resume_guard",
           "geometry_fields", "GRASP_REACH_M", "PLACE_SNAP_M", "motion_trajectory", "phase_samples"]

GRASP_REACH_M = 0.03   # as bt_lab.sim.world: the fingers hold what has its grasp point this close
PLACE_SNAP_M = 0.05    # a released item stands at the place pose this close to its base
OPEN_WIDTH_M = 0.08
SUPPORT_GAP_M = 0.003  # an item stands on a surface this close under its lowest point
SPEED_SCALE, GRIPPER_TIME_S = 0.3, 0.8  # the simulated arm's defaults (bt_lab.robot.backends.sim.SimulatedRobot)


def _first_collision(g: MotionGeometry) -> Collision:
    """The first collision of a motion that has one (said where the motion is not ``ok``)."""
    first = g.first
    assert first is not None, "a motion that is not ok has a collision"
    return first


@dataclass
class GeometryResult:
    """One motion's geometry: the check (None when it could not be checked, with ``note``) and the scene
    before it (what the run-time check of a re-planned motion starts from)."""

    geometry: MotionGeometry | None
    scene_before: Scene
    note: str = ""
    #: a refusal that is not a collision: the gripper closes on nothing ("" when none)
    grasp_problem: str = ""
    #: the scene after the motion (None: as before it)
    scene_after: Scene | None = None

    @property
    def ok(self) -> bool:
        return (self.geometry is None or self.geometry.ok) and not self.grasp_problem

    @property
    def failure(self) -> str | None:
        """``collision``, ``grasp`` (closes on nothing) or None."""
        if self.geometry is not None and not self.geometry.ok:
            return "collision"
        return "grasp" if self.grasp_problem else None

    def refusal(self) -> str:
        """Why the motion is refused, after "<skill> at <object> " ("" when it is not)."""
        if self.geometry is not None and not self.geometry.ok:
            return "collides: " + _first_collision(self.geometry).describe()
        return self.grasp_problem

    def clearance_text(self) -> str:
        g = self.geometry
        if g is None:
            return f"geometry not checked ({self.note})" if self.note else ""
        if g.collisions:
            return "COLLISION " + _first_collision(g).describe()
        if self.grasp_problem:
            return "NO GRASP: " + self.grasp_problem
        if g.clearance is None:
            return "clearance: nothing near"
        c = g.clearance
        return f"clearance {c.distance_m * 1e3:6.1f} mm ({c.body_a} - {c.body_b})"


def _highest_z(part, pose) -> float:
    flip = np.diag([1.0, 1.0, -1.0, 1.0])
    return -lowest_z(part, flip @ pose)


def _bottom(item, pose) -> float:
    return min(lowest_z(p, pose) for p in item.shape.parts)


def _supports(scene: Scene, name: str) -> set[str]:
    """What item ``name`` stands on at its pose in ``scene``: the bench and the items whose top lies within
    ``SUPPORT_GAP_M`` of its lowest point, under its footprint."""
    item, pose = scene.labware[name], scene.poses[name]
    low = _bottom(item, pose)
    out = set()
    if abs(low - scene.bench_height_m) <= SUPPORT_GAP_M:
        out.add(BENCH)
    centre, radius = item.shape.bounding_sphere()
    c = pose[:3, :3] @ centre + pose[:3, 3]
    for other, w in scene.labware.items():
        if other == name or other in scene.attached:
            continue
        P = scene.poses[other]
        oc, orad = w.shape.bounding_sphere()
        o = P[:3, :3] @ oc + P[:3, 3]
        if math.hypot(*(c[:2] - o[:2])) > radius + orad:
            continue
        top = max(_highest_z(p, P) for p in w.shape.parts)
        if abs(top - low) <= SUPPORT_GAP_M:
            out.add(other)
    return out


def _grasp_point(item, pose) -> np.ndarray:
    return pose[:3, 3] + (item.grasp_height_m or 0.0) * pose[:3, 2]


def _stack(scene: Scene, name: str) -> list[str]:
    """``name`` and what stands on it, recursively (a vial and its lid)."""
    out = [name]
    for top, under in scene.on.items():
        if under == name and top not in out:
            out += _stack(scene, top)
    return out


def _target_item(lab, obj: str | None) -> str | None:
    item = lab.labware_at(obj) if obj is not None else None
    return item.name if item is not None else None


def motion_trajectory(panda, plan, model: str = "panda"):
    """The ``Trajectory`` the arm executes for ``plan`` (``bt_lab.robot.timelaw``, as the simulated arm and
    the real backends time it: ``model``'s limits times ``SPEED_SCALE``, the tool under 0.25 m/s)."""
    return trajectory(plan, model=model, speed_scale=SPEED_SCALE, robot=panda)


def phase_samples(traj, row0: int, row1: int, per_knot: int = 4, step_s: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """The configurations (M, 7) the arm passes through between the stops at rows ``row0`` and ``row1``,
    and when (M,) on the trajectory (s from its start, gripper actions not counted).

    A piece of a trajectory is a spline ``p(s)`` through its knots timed by ``s(t)``: the configurations
    are the spline at its knots and ``per_knot - 1`` points between each two (the joint-linear path through
    them is within 5e-4 rad of the spline, for the collision checker to densify to its spacing), where the
    trajectory's 1 kHz ``s(t)`` reaches them, and the trajectory every ``step_s`` s besides, so that the
    time of a point between two samples is known to better than ``step_s``."""
    for piece in traj._pieces:
        if piece.row0 == row0 and piece.row1 == row1:
            break
    else:
        return traj.joint_path[row1][None, :].copy(), np.array([traj.time_at_row(row1)])
    knots = piece.spline.s
    if len(knots) < 2 or piece.duration <= 0.0:
        return traj.joint_path[row1][None, :].copy(), np.array([piece.t0])
    sub = np.linspace(0.0, 1.0, per_knot + 1)[:-1]
    s = np.concatenate([(knots[:-1, None] + np.diff(knots)[:, None] * sub[None]).ravel(), knots[-1:]])
    tau = np.linspace(0.0, piece.duration, max(2, int(math.ceil(piece.duration * 1000.0)) + 1))
    s_of_t = np.maximum.accumulate(piece.s_state(tau)[0])
    t = np.interp(s, s_of_t, tau)
    t[0], t[-1] = 0.0, piece.duration
    # and every ``step_s``, so that a time found between two of them is off by less than that
    extra = tau[::int(round(step_s * 1000.0))]
    t = np.unique(np.concatenate([t, extra]))
    s = np.interp(t, tau, s_of_t)
    q = piece.spline.eval(s)
    q[0], q[-1] = traj.joint_path[row0], traj.joint_path[row1]
    return q, piece.t0 + t


def motion_geometry(checker: CollisionChecker, scene: Scene, panda, plan, lab, obj: str | None,
                    problems: list | None = None) -> tuple[MotionGeometry, Scene]:
    """Check one planned motion (``plan.joint_path`` with ``plan.events``) for the leaf's object ``obj``
    from ``scene``; returns the check and the scene after the motion. What is checked is the motion's
    ``Trajectory`` (its samples and times, the arm standing still for each gripper action), not the rows.
    A gripper close on nothing is appended to ``problems`` (when given) as a sentence."""
    path = np.atleast_2d(np.asarray(plan.joint_path, dtype=float))
    events = sorted((int(r), a) for r, a in getattr(plan, "events", []))
    try:
        traj = motion_trajectory(panda, plan, getattr(getattr(lab, "robot", None), "model", "panda"))
    except TrajectoryError:  # the arm refuses it at start() with the reason; check the rows meanwhile
        traj = None
    scene = scene.copy()
    target = _target_item(lab, obj)
    place_pose = lab.objects[obj].pose if obj in lab.objects else None

    # which items this motion closes on or lets go, found by running its events on a copy first
    involved: set[str] = set()
    preview = scene.copy()
    for row, action in events:
        nothing = _event(preview, panda, path[row], action, place_pose, involved)
        if nothing and problems is not None:
            when = (traj.time_at_row(row) if traj is not None else float("nan")) \
                + GRIPPER_TIME_S * sum(1 for r, _ in events if r < row)  # the arm reaches the row
            problems.append(f"closes on nothing at {when:.2f} s into the motion: {nothing}; "
                            "declare what it picks in the lab file's labware")
    allowed = set()
    for name in involved:
        # a carried item: all of it (the hand too: see bt_lab.robot.collision); an item grasped and not
        # carried (a stir plate): only its knob, not the housing under it
        touched = name if scene.labware[name].movable else f"{name}#knob"
        for finger in FINGERS + (HAND,):
            allowed.add((finger, touched))
        for s in (scene, preview):
            if name in s.poses and name not in s.attached:
                allowed |= {(name, sup) for sup in _supports(s, name)}
    allowed |= {(top, under) for top, under in list(scene.on.items()) + list(preview.on.items())}

    lips = set()
    if target is not None:
        for name in set(scene.attached) | set(preview.attached) | involved:
            if scene.labware[name].is_vessel:
                lips.add((name, target))

    total = MotionGeometry(None, [], 0, 0)
    start, done = 0, 0  # the phase's first row; the gripper actions done before it
    for row, action in events + [(len(path) - 1, None)]:
        if traj is not None:
            part, times = phase_samples(traj, start, row)
            times = times + done * GRIPPER_TIME_S
        else:
            part, times = path[start:row + 1], None
        g = checker.check(part, scene, allowed=allowed, lip_pairs=lips, times=times)
        offset = total.samples
        total = _merge(total, g, offset)
        if action is not None:
            _event(scene, panda, path[row], action, place_pose, set())
            done += 1
        start = row
    return total, scene


def _merge(a: MotionGeometry, b: MotionGeometry, offset: int) -> MotionGeometry:
    from dataclasses import replace

    clearance = a.clearance
    if b.clearance is not None and (clearance is None or b.clearance.distance_m < clearance.distance_m):
        clearance = replace(b.clearance, sample=b.clearance.sample + offset)
    seen = {frozenset((c.body_a, c.body_b)) for c in a.collisions}
    collisions = list(a.collisions) + [replace(c, sample=c.sample + offset) for c in b.collisions
                                       if frozenset((c.body_a, c.body_b)) not in seen]
    return MotionGeometry(clearance, collisions, a.samples + b.samples, a.exact_pairs + b.exact_pairs)


def _event(scene: Scene, panda, q, action: str, place_pose, involved: set) -> str:
    """Run a gripper event on ``scene``; returns why a close grasps nothing ("" otherwise)."""
    tool = panda.fk(q)
    if action == "close":
        best, best_d = None, GRASP_REACH_M
        nearest, nearest_d = None, math.inf
        for name, item in scene.labware.items():
            if item.grasp_width_m is None or name in scene.attached:
                continue
            d = float(np.linalg.norm(_grasp_point(item, scene.poses[name]) - tool[:3, 3]))
            if d <= best_d:
                best, best_d = name, d
            if d < nearest_d:
                nearest, nearest_d = name, d
        if best is None:
            scene.width_m = 0.0
            why = f"no labware item's grasp point is within {GRASP_REACH_M * 1e3:.0f} mm of the tool point"
            if scene.attached:
                why += f" (the hand still holds {', '.join(scene.attached)})"
            elif nearest is not None:
                why += f" (the nearest is {nearest}'s, {nearest_d * 1e3:.0f} mm away)"
            return why
        involved.add(best)
        item = scene.labware[best]
        assert item.grasp_width_m is not None, "only items with a grasp width were candidates"
        scene.width_m = float(item.grasp_width_m)
        if item.movable:
            inv = np.linalg.inv(tool)
            for name in _stack(scene, best):
                scene.attached[name] = inv @ scene.poses[name]
            scene.on.pop(best, None)
    elif action == "open":
        scene.width_m = OPEN_WIDTH_M
        if not scene.attached:
            return ""
        held = list(scene.attached)
        main = held[0]
        involved.add(main)
        poses = {n: tool @ scene.attached[n] for n in held}
        if place_pose is not None and np.linalg.norm(poses[main][:3, 3] - place_pose[:3, 3]) <= PLACE_SNAP_M:
            fix = np.asarray(place_pose) @ np.linalg.inv(poses[main])
            poses = {n: fix @ p for n, p in poses.items()}
        scene.attached.clear()
        scene.poses.update(poses)
        # a lid put on a vial goes with it from now on
        for under in _supports(scene, main) - {BENCH}:
            if scene.labware[under].is_vessel or scene.labware[under].movable:
                scene.on[main] = under
                break
    return ""


def check_geometry(checks, lab, panda, checker: CollisionChecker | None = None) -> list[GeometryResult]:
    """Run the motions of ``checks`` (``preflight.MotionCheck``, in order) forward through the lab's
    labware; sets each check's ``geometry`` and returns the results."""
    if checker is None:
        checker = CollisionChecker(panda, camera=lab.camera is not None)
    scene = Scene.of_lab(lab, OPEN_WIDTH_M)
    out = []
    for c in checks:
        before = scene.copy()
        if c.plan is None or not c.plan.success:
            result = GeometryResult(None, before, "the motion was not planned")
        else:
            problems: list[str] = []
            g, scene = motion_geometry(checker, scene, panda, c.plan, lab, c.object, problems)
            result = GeometryResult(g, before, grasp_problem="; ".join(problems), scene_after=scene.copy())
        c.geometry = result
        out.append(result)
    return out


def geometry_fields(check) -> dict:
    """The journal fields of a check's geometry: smallest clearance (m) and its bodies, the collision."""
    result = getattr(check, "geometry", None)
    if result is None or result.geometry is None:
        return {}
    g = result.geometry
    out: dict[str, object] = {}
    if g.clearance is not None:
        out.update(clearance_m=round(g.clearance.distance_m, 6),
                   clearance_bodies=[g.clearance.body_a, g.clearance.body_b])
    if g.collisions:
        c = _first_collision(g)
        out.update(collision={"bodies": [c.body_a, c.body_b], "time_s": round(c.time_s, 3),
                              "depth_m": round(c.depth_m, 6)})
    if result.grasp_problem:
        out.update(grasp_problem=result.grasp_problem)
    return out


def _path_key(path: str) -> tuple:
    return tuple(int(p) if p.isdigit() else p for p in path.split("/")[1:])


class GeometryGuard:
    """The run-time check of a motion a leaf re-plans from where the arm is: the same check, from the scene
    pre-flight expected before that leaf. ``guard(path, plan, obj)`` is None when the motion is clear, else
    the reason ("collides: ...", "closes on nothing ...").

    A leaf pre-flight did not walk (a later child of a selector: pre-flight walks the first) is checked from
    the scene expected when its branch starts: after the last walked leaf before it in the tree, leaving
    out the leaves of the selector's earlier children (they failed). ``selectors``: the selectors' paths."""

    def __init__(self, lab, panda, checks=(), checker: CollisionChecker | None = None, scenes=None,
                 selectors=()):
        self.lab, self.panda = lab, panda
        self.checker = checker
        #: the scene pre-flight expects before each leaf, by leaf path
        self.scenes = dict(scenes or {})
        self.scenes.update({c.path: c.geometry.scene_before for c in checks
                            if getattr(c, "geometry", None) is not None})
        #: (path key, scene after) of each walked leaf, in the walk's order
        self.walked = [(_path_key(c.path), c.geometry.scene_after or c.geometry.scene_before) for c in checks
                       if getattr(c, "geometry", None) is not None]
        self.selectors = {_path_key(p) for p in selectors}

    def scene_for(self, path: str) -> Scene:
        """The scene the check of leaf ``path``'s motion starts from."""
        scene = self.scenes.get(path)
        if scene is not None:
            return scene
        key = _path_key(path)
        for walked, after in reversed(self.walked):
            if walked >= key:
                continue
            common = 0
            while common < min(len(walked), len(key)) and walked[common] == key[common]:
                common += 1
            if key[:common] in self.selectors:
                continue  # in an earlier child of a selector that leaf's branch follows
            return after
        return Scene.of_lab(self.lab, OPEN_WIDTH_M)

    def __call__(self, path: str, plan, obj: str | None) -> str | None:
        scene = self.scene_for(path)
        if self.checker is None:
            self.checker = CollisionChecker(self.panda, camera=self.lab.camera is not None)
        problems: list[str] = []
        g, _ = motion_geometry(self.checker, scene, self.panda, plan, self.lab, obj, problems)
        if not g.ok:
            return "collides: " + _first_collision(g).describe()
        return problems[0] if problems else None


def resume_guard(protocol, lab, skills, panda, q_now) -> GeometryGuard:
    """The run-time check for a resumed run. A resume skips pre-flight (what finished is not planned
    again), so every leaf still to run re-plans from where the arm is; this walks the protocol's motions
    forward once more (planned from ``q_now``: the scene before each leaf depends only on where the
    gripper closes and opens, at the skills' guiding poses) so that each of those re-planned motions is
    checked from the scene expected before its leaf, against the lab file as it is now."""
    from .preflight import preflight

    return protocol_guard(protocol, lab, panda, preflight(protocol, lab, skills, panda, q_now))


def protocol_guard(protocol, lab, panda, checks) -> GeometryGuard:
    """The ``GeometryGuard`` of a run of ``protocol`` from pre-flight's ``checks``."""
    selectors = []

    def walk(spec):
        t = registry.node_type(spec.type)
        if t is not None and t.fallback:
            selectors.append(spec.path)
        for child in spec.children or ():
            walk(child)

    walk(protocol.root)
    return GeometryGuard(lab, panda, checks, selectors=selectors)
