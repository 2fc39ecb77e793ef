"""Demonstrations on disk: one folder per skill (format in docs/skills.md).

A folder ``skills/<name>/`` holds ``demonstration.yaml`` (what was demonstrated, the task-relevant object
poses, gripper events) and either ``demonstration.csv`` (a joint-space kinesthetic recording,
``time_s,q1..q7,gripper``; tool poses come from the Panda's forward kinematics) or ``poses.csv`` (stacked
4x4 tool poses, for arms we have no model of). Poses are 4x4 in the robot base frame, metres.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from ruamel.yaml import YAML

from bt_lab.config.units import QuantityError, parse_quantity
from bt_lab.geometry import rotation_about, transform

__all__ = [
    "Demonstration",
    "DemonstrationError",
    "load_demonstration",
    "save_demonstration",
    "read_pose_csv",
    "write_pose_csv",
    "object_pose",
    "gripper_events_from_width",
]

from .layout import JOINTS, META, POSES  # noqa: E402  (the skill folder's file names)

JOINT_HEADER = ["time_s", "q1", "q2", "q3", "q4", "q5", "q6", "q7", "gripper"]
#: A finger opening (m) below this counts as closed: half of the Panda hand's 0.08 m stroke.
GRIPPER_HALF_OPEN = 0.04


class DemonstrationError(ValueError):
    """A demonstration that cannot be read; the message names the file."""


@dataclass
class Demonstration:
    """A kinesthetic demonstration ``D = (G, O)``.

    ``poses`` (n, 4, 4) tool poses and ``times`` (n,) seconds; ``objects`` the task-relevant object poses
    during the demonstration, by name; ``gripper_events`` (pose index, ``"close"`` | ``"open"``);
    ``joints`` (n, 7) rad when recorded in joint space, with ``gripper`` (n,) finger opening in metres.
    """

    name: str
    poses: np.ndarray
    times: np.ndarray
    objects: dict[str, np.ndarray]
    gripper_events: list[tuple[int, str]] = field(default_factory=list)
    joints: np.ndarray | None = None
    gripper: np.ndarray | None = None
    tcp: str = "panda_hand_tcp"
    description: str = ""
    settings: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    source: Path | None = None


def read_pose_csv(path) -> np.ndarray:
    """Poses from a stacked 4x4 CSV (4 rows of 4 comma-separated numbers per pose)."""
    path = Path(path)
    try:
        rows = np.loadtxt(path, delimiter=",", ndmin=2)
    except (OSError, ValueError) as exc:
        raise DemonstrationError(f"{path}: cannot read poses: {exc}") from None
    if rows.shape[1] != 4 or rows.shape[0] % 4:
        raise DemonstrationError(f"{path}: expected rows of 4 numbers, 4 rows per pose; got {rows.shape}")
    poses = rows.reshape(-1, 4, 4)
    bad = np.flatnonzero(np.abs(poses[:, 3] - [0, 0, 0, 1]).max(axis=1) > 1e-9)
    if len(bad):
        raise DemonstrationError(f"{path}:{4 * bad[0] + 4}: pose {bad[0]} has a last row other than 0,0,0,1")
    return poses


def write_pose_csv(path, poses) -> None:
    np.savetxt(path, np.asarray(poses).reshape(-1, 4), delimiter=",", fmt="%.12g")


def object_pose(spec, where: str = "") -> np.ndarray:
    """A 4x4 pose from ``{position: [x, y, z], yaw: "30 deg"}``, ``{position, rpy: [r, p, y]}`` (fixed axes
    x, y, z) or ``{matrix: [[...], ...]}``. Angles are strings with units or numbers in radians."""

    def angle(v):
        if isinstance(v, (int, float)):
            return float(v)
        try:
            return parse_quantity(v, "angle")
        except QuantityError as exc:
            raise DemonstrationError(f"{where}: {exc}") from None

    if not isinstance(spec, dict):
        raise DemonstrationError(f"{where}: an object pose is a mapping with position and yaw, rpy or matrix")
    unknown = set(spec) - {"position", "yaw", "rpy", "matrix"}
    if unknown:
        raise DemonstrationError(f"{where}: unknown keys {sorted(unknown)} (expected position, yaw, rpy, matrix)")
    if "matrix" in spec:
        G = np.asarray(spec["matrix"], dtype=float)
        if G.shape != (4, 4):
            raise DemonstrationError(f"{where}: matrix must be 4x4")
        return G
    p = np.asarray(spec.get("position", [0, 0, 0]), dtype=float)
    if p.shape != (3,):
        raise DemonstrationError(f"{where}: position must be [x, y, z] in metres")
    if "rpy" in spec:
        r, pi, y = (angle(v) for v in spec["rpy"])
        R = rotation_about([0, 0, 1], y) @ rotation_about([0, 1, 0], pi) @ rotation_about([1, 0, 0], r)
    else:
        R = rotation_about([0, 0, 1], angle(spec.get("yaw", 0.0)))
    return transform(R, p)


def gripper_events_from_width(width: np.ndarray, threshold: float = GRIPPER_HALF_OPEN) -> list[tuple[int, str]]:
    """Pose indices where the finger opening crosses ``threshold``: ``close`` going down, ``open`` going up."""
    closed = np.asarray(width) < threshold
    flips = np.flatnonzero(closed[1:] != closed[:-1]) + 1
    return [(int(k), "close" if closed[k] else "open") for k in flips]


def _yaml() -> YAML:
    y = YAML(typ="safe", pure=True)
    y.default_flow_style = None
    return y


def load_demonstration(path, robot=None) -> Demonstration:
    """Read a demonstration folder (or its ``demonstration.yaml``). Joint recordings are turned into tool
    poses with forward kinematics of ``robot`` (default: ``Panda(tcp)`` with the file's tool frame)."""
    path = Path(path)
    folder = path if path.is_dir() else path.parent
    meta_path = folder / META
    if not meta_path.is_file():
        raise DemonstrationError(f"{folder}: no {META} (see docs/skills.md)")
    try:
        meta = _yaml().load(meta_path.read_text(encoding="utf-8")) or {}
    except Exception as exc:  # ruamel raises many kinds; all mean the same to the user
        raise DemonstrationError(f"{meta_path}: not valid YAML: {exc}") from None
    if not isinstance(meta, dict):
        raise DemonstrationError(f"{meta_path}: expected a mapping at the top level")
    name = str(meta.get("skill") or folder.name)
    tcp = str(meta.get("tcp", "panda_hand_tcp"))
    objects_spec = meta.get("objects") or {}
    if not isinstance(objects_spec, dict) or not objects_spec:
        raise DemonstrationError(f"{meta_path}: 'objects' must name at least one task-relevant object")
    objects = {str(k): object_pose(v, f"{meta_path}: objects.{k}") for k, v in objects_spec.items()}

    joints = gripper = None
    if (folder / JOINTS).is_file():
        csv = folder / JOINTS
        with open(csv, encoding="utf-8") as fh:
            header = fh.readline().strip().split(",")
        if header[:8] != JOINT_HEADER[:8]:
            raise DemonstrationError(f"{csv}:1: header must start with {','.join(JOINT_HEADER[:8])}")
        try:
            data = np.loadtxt(csv, delimiter=",", skiprows=1, ndmin=2)
        except ValueError as exc:
            raise DemonstrationError(f"{csv}: {exc}") from None
        times, joints = data[:, 0], data[:, 1:8]
        gripper = data[:, 8] if data.shape[1] > 8 else None
        if robot is None:
            from bt_lab.robot import Panda

            robot = Panda(tcp=tcp)
        poses = np.array([robot.fk(q) for q in joints])
    elif (folder / POSES).is_file():
        poses = read_pose_csv(folder / POSES)
        times = np.asarray(meta.get("times") or np.arange(len(poses)), dtype=float)
    else:
        raise DemonstrationError(f"{folder}: neither {JOINTS} nor {POSES} found")
    if len(poses) < 2:
        raise DemonstrationError(f"{folder}: a demonstration needs at least two poses")

    events: list[tuple[int, str]] = []
    for k, ev in enumerate(meta.get("gripper_events") or []):
        action = str(ev.get("action", ""))
        if action not in ("close", "open"):
            raise DemonstrationError(f"{meta_path}: gripper_events[{k}].action must be close or open")
        if "index" in ev:
            idx = int(ev["index"])
        else:
            idx = int(np.searchsorted(times, float(ev["time_s"])))
        events.append((min(max(idx, 0), len(poses) - 1), action))
    if not events and gripper is not None:
        events = gripper_events_from_width(gripper)
    return Demonstration(
        name=name, poses=poses, times=times, objects=objects, gripper_events=sorted(events),
        joints=joints, gripper=gripper, tcp=tcp, description=str(meta.get("description", "")),
        settings=dict(meta.get("settings") or {}), meta=meta, source=folder,
    )


def save_demonstration(demo: Demonstration, folder, extra_meta: dict | None = None) -> Path:
    """Write ``demonstration.yaml`` and ``demonstration.csv`` (joints) or ``poses.csv`` into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    meta: dict[str, Any] = {
        "skill": demo.name,
        "description": demo.description,
        "robot": "panda",
        "tcp": demo.tcp,
        "objects": {k: {"matrix": np.round(v, 9).tolist()} for k, v in demo.objects.items()},
    }
    if demo.joints is None or demo.gripper is None:
        meta["gripper_events"] = [{"index": int(i), "action": a} for i, a in demo.gripper_events]
    if demo.settings:
        meta["settings"] = demo.settings
    meta.update(extra_meta or {})
    buf = io.StringIO()
    _yaml().dump(meta, buf)
    (folder / META).write_text(buf.getvalue(), encoding="utf-8")
    if demo.joints is not None:
        grip = demo.gripper if demo.gripper is not None else np.full(len(demo.joints), 0.08)
        data = np.column_stack([demo.times, demo.joints, grip])
        np.savetxt(folder / JOINTS, data, delimiter=",", header=",".join(JOINT_HEADER), comments="",
                   fmt=["%.4f"] + ["%.6f"] * 7 + ["%.4f"])
    else:
        write_pose_csv(folder / POSES, demo.poses)
    return folder
