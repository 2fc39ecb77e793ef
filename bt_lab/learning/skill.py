"""A skill learned from one demonstration: guiding poses relative to the task's objects (docs/skills.md).

Learning: filter the demonstration, segment it into constant screws (gripper events are forced segment
ends, so the gripper acts exactly at a guiding pose), take the sparse sequence (first pose, then each
segment's end), keep the sparse poses inside each object's region of interest (a sphere of ``radius``
about the object's position; a pose inside two spheres goes to the nearer object) and express them
relative to their object: ``GP_i = <O_i^-1 G_l>``. ``object_order`` is the order in which the
demonstration enters the objects' spheres; the guiding poses are visited in the demonstration's order.

Transfer to a new task instance ``O'``: each guiding pose becomes ``O'_i O_i^-1 G`` (paired by object
name, never by visiting order). Planning joins the robot's current pose, the guiding poses, and the step
from one object's last guiding pose to the next object's first, all with constant-screw motions.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bt_lab.geometry import transform_inverse

from .demonstration import JOINTS, META, POSES, Demonstration, load_demonstration
from .segmentation import filter_poses, segment

__all__ = ["Skill", "SkillError", "DEFAULT_SETTINGS", "SKILL_FILE"]

from .layout import SKILL_FILE  # noqa: E402  (the learned skill's file name)

#: The paper's settings (eps_p in m, eps_phi a quaternion chord, radius in m) and the reference filter.
DEFAULT_SETTINGS = {"eps_p": 0.01, "eps_phi": 0.15, "radius": 0.15, "delta_p": 0.005, "delta_phi": 0.01}


class SkillError(ValueError):
    """A skill that cannot be learned, loaded or applied; the message says why."""


@dataclass
class Skill:
    """A learned skill. ``guiding_poses[name]`` are 4x4 poses relative to object ``name``; ``object_order``
    is the visiting order; ``events`` are ``(visit, action)``: on reaching the ``visit``-th guiding pose in
    visiting order (``-1``: before the first), do ``"close"`` or ``"open"``."""

    name: str
    guiding_poses: dict[str, list[np.ndarray]]
    demo_objects: dict[str, np.ndarray]
    object_order: list[str]
    segment_ends: list[int]
    events: list[tuple[int, str]] = field(default_factory=list)
    guiding_indices: dict[str, list[int]] = field(default_factory=dict)
    settings: dict = field(default_factory=lambda: dict(DEFAULT_SETTINGS))
    n_poses: int = 0
    source: dict = field(default_factory=dict)

    # -- learning ------------------------------------------------------------------------------------------
    @classmethod
    def learn(cls, poses, objects: dict, eps_p: float = 0.01, eps_phi: float = 0.15, radius: float = 0.15,
              gripper_events=(), name: str = "", delta_p: float = 0.005, delta_phi: float = 0.01) -> Skill:
        """Learn from tool poses (n, 4, 4) and the demonstration's object poses ``{name: 4x4}``."""
        poses = np.asarray(poses, dtype=float)
        n = len(poses)
        if n < 2:
            raise SkillError("a demonstration needs at least two poses")
        if not objects:
            raise SkillError("a skill needs at least one task-relevant object")
        demo_objects = {str(k): np.asarray(v, dtype=float) for k, v in objects.items()}
        events = sorted((int(i), str(a)) for i, a in gripper_events)
        for i, a in events:
            if not 0 <= i < n or a not in ("close", "open"):
                raise SkillError(f"bad gripper event ({i}, {a!r}) for a demonstration of {n} poses")

        forced = sorted({0, n - 1, *(i for i, _ in events)})
        kept = np.union1d(filter_poses(poses, delta_p, delta_phi), forced)
        position = {int(k): j for j, k in enumerate(kept)}
        breaks = [position[i] for i in forced]
        ends: list[int] = []
        for lo, hi in zip(breaks[:-1], breaks[1:]):
            if hi > lo:
                ends += [lo + e for e in segment(poses[kept[lo:hi + 1]], eps_p, eps_phi) if e > 0]
        segment_ends = [int(kept[e]) for e in ends]

        sparse = [0] + segment_ends
        names = list(demo_objects)
        centres = np.array([demo_objects[k][:3, 3] for k in names])
        owner: dict[int, str] = {}
        for idx in sparse:
            d = np.linalg.norm(centres - poses[idx, :3, 3], axis=1)
            j = int(np.argmin(d))
            if d[j] <= radius:
                owner[idx] = names[j]
        if not owner:
            raise SkillError(f"no pose of the demonstration comes within r = {radius} m of any object "
                             f"({', '.join(names)})")
        order: list[str] = []
        for idx in sparse:
            if idx in owner and owner[idx] not in order:
                order.append(owner[idx])
        indices = {k: [i for i in sparse if owner.get(i) == k] for k in order}
        guiding = {k: [transform_inverse(demo_objects[k]) @ poses[i] for i in indices[k]] for k in order}

        visits = sorted(i for k in order for i in indices[k])  # chronological, as visits() walks them
        skill_events = []
        for i, action in events:
            at = [v for v, idx in enumerate(visits) if idx <= i]
            skill_events.append((max(at, key=lambda v: visits[v]) if at else -1, action))
        settings = {"eps_p": eps_p, "eps_phi": eps_phi, "radius": radius, "delta_p": delta_p,
                    "delta_phi": delta_phi}
        return cls(name=name, guiding_poses=guiding, demo_objects=demo_objects, object_order=order,
                   segment_ends=segment_ends, events=skill_events, guiding_indices=indices,
                   settings=settings, n_poses=n)

    @classmethod
    def from_demonstration(cls, path, robot=None, **settings) -> Skill:
        """Learn from a demonstration folder (``demonstration.yaml`` + joints or poses). Joint recordings go
        through the Panda's forward kinematics. Settings: the defaults, then the file's, then ``settings``."""
        demo = path if isinstance(path, Demonstration) else load_demonstration(path, robot=robot)
        merged = {**DEFAULT_SETTINGS, **demo.settings, **settings}
        skill = cls.learn(demo.poses, demo.objects, gripper_events=demo.gripper_events, name=demo.name, **merged)
        if demo.source is not None:
            skill.source = {"folder": str(demo.source), "sha256": demonstration_digest(demo.source)}
        return skill

    # -- use -----------------------------------------------------------------------------------------------
    @property
    def segments(self) -> int:
        return len(self.segment_ends)

    def visits(self) -> list[tuple[str, np.ndarray]]:
        """The guiding poses in visiting order, each relative to its object.

        The visiting order is the demonstration's own (chronological) order. When every object is visited
        once this is the paper's ``<GP_1, ..., GP_v>``; when the demonstration comes back to an object
        (say, it retreats past the bowl after pouring), the return visit stays at the end instead of being
        pulled forward to the object's first visit."""
        if self.guiding_indices:
            tagged = [(i, k, j) for k in self.object_order for j, i in enumerate(self.guiding_indices[k])]
            return [(k, self.guiding_poses[k][j]) for _, k, j in sorted(tagged)]
        return [(k, G) for k in self.object_order for G in self.guiding_poses[k]]

    def transfer(self, new_objects: dict) -> list[tuple[str, np.ndarray]]:
        """(object name, world pose) in visiting order for a new task instance: ``O'_i O_i^-1 G``."""
        missing = [k for k in self.object_order if k not in new_objects]
        if missing:
            raise SkillError(f"skill {self.name!r} needs the pose of {', '.join(missing)} "
                             f"(its objects: {', '.join(self.object_order)})")
        return [(k, np.asarray(new_objects[k], dtype=float) @ G) for k, G in self.visits()]

    def plan(self, robot, q_start, new_objects: dict, **options):
        """The whole joint path for a new task instance: the approach from ``q_start`` to the first guiding
        pose, the constant-screw moves between guiding poses and between objects, and the gripper events at
        their demonstrated points (``plan.events``: (row of the joint path, action))."""
        from bt_lab.robot import plan_through

        targets = self.transfer(new_objects)
        plan = plan_through(robot, q_start, [G for _, G in targets], **options)
        reached = len(plan.segment_ends)
        for visit, action in self.events:
            if visit < 0:
                plan.events.append((0, action))
            elif visit < reached:
                plan.events.append((plan.segment_ends[visit], action))
        if not plan.success and plan.failed_segment is not None:
            obj = targets[plan.failed_segment][0]
            what = "the approach" if plan.failed_segment == 0 else f"guiding pose {plan.failed_segment + 1}"
            plan.message = f"skill {self.name!r}, {what} (at {obj}): {plan.message}"
        return plan

    # -- files ---------------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        mat = lambda G: np.round(np.asarray(G), 12).tolist()  # noqa: E731
        return {
            "format": "bt-lab skill 1",
            "name": self.name,
            "settings": self.settings,
            "n_poses": self.n_poses,
            "segment_ends": self.segment_ends,
            "object_order": self.object_order,
            "demo_objects": {k: mat(v) for k, v in self.demo_objects.items()},
            "guiding_poses": {k: [mat(G) for G in v] for k, v in self.guiding_poses.items()},
            "guiding_indices": self.guiding_indices,
            "events": [{"visit": v, "action": a} for v, a in self.events],
            "source": self.source,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Skill:
        if d.get("format") != "bt-lab skill 1":
            raise SkillError(f"not a bt-lab skill file (format {d.get('format')!r})")
        arr = lambda x: np.asarray(x, dtype=float)  # noqa: E731
        return cls(
            name=d["name"],
            guiding_poses={k: [arr(G) for G in v] for k, v in d["guiding_poses"].items()},
            demo_objects={k: arr(v) for k, v in d["demo_objects"].items()},
            object_order=list(d["object_order"]),
            segment_ends=[int(i) for i in d["segment_ends"]],
            events=[(int(e["visit"]), str(e["action"])) for e in d.get("events", [])],
            guiding_indices={k: [int(i) for i in v] for k, v in d.get("guiding_indices", {}).items()},
            settings=dict(d.get("settings", {})),
            n_poses=int(d.get("n_poses", 0)),
            source=dict(d.get("source", {})),
        )

    def save(self, path) -> Path:
        """Write the skill as JSON; ``path`` is a file or a skill folder (then ``skill.json`` in it)."""
        path = Path(path)
        if path.is_dir():
            path = path / SKILL_FILE
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n", encoding="utf-8")
        return path

    @classmethod
    def load(cls, path) -> Skill:
        path = Path(path)
        if path.is_dir():
            path = path / SKILL_FILE
        try:
            return cls.from_dict(json.loads(path.read_text(encoding="utf-8")))
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
            raise SkillError(f"{path}: cannot read the skill: {exc}") from None


def demonstration_digest(folder) -> str:
    """SHA-256 over a demonstration folder's files, to tell whether a learned skill is stale."""
    h = hashlib.sha256()
    for name in (META, JOINTS, POSES):
        p = Path(folder) / name
        if p.is_file():
            h.update(name.encode())
            h.update(p.read_bytes())
    return h.hexdigest()
