"""The 3D view of a run: a self-contained meshcat page (``scene.html``) and a live meshcat view.

``write_scene(folder)`` draws the Panda (its visual meshes, from the ``example-robot-data`` URDF through
pinocchio's ``MeshcatVisualizer``) and the lab's objects, and animates every motion of the run folder
(``motion_path`` events of ``journal.jsonl``, joint paths in ``data/motions/NNNN.csv``) one after the
other on one timeline. Nothing is fetched from the network: meshcat's JS bundle and every mesh are
inside the page.

Conventions:

* The animation's clock: each motion plays on the trajectory the arm executes
  (``bt_lab.robot.timelaw.trajectory``, with ``SimulatedRobot``'s defaults: its speed scale and tool speed, the
  arm at rest at gripper events, each gripper action its ``gripper_time_s``), stretched to the motion's journal
  duration (``motion_path`` to its ``action_finished``) when the journal has it; a motion that failed (stopped) is
  cut where the journal ended it. Motions are placed back to back with ``GAP_S`` of stillness between them: the
  run clock between motions (waiting, dispensing, heating) is compressed away; the page's overlay gives each
  motion's run-clock time.
* Frames: ``FRAME_RATE`` keyframes per second of motion (``ceil(duration * FRAME_RATE) + 1`` per
  motion, the last one at the motion's end), every robot link and every carried object a keyframe at
  each frame.
* Scene paths: ``/meshcat/panda/visuals/<visual geometry>`` (e.g. ``panda_link3_0``),
  ``/meshcat/lab/<object name>`` (the lab's objects, shapes in the object's frame),
  ``/meshcat/lab_labels/<object name>`` (their name tags), ``/meshcat/bench``.
* The objects' shapes are illustrative (a vial is a small cylinder, the flask a sphere and a neck, ...):
  the lab file gives poses (where the tool goes), not the vessels' geometry.
* Gripper fingers: 0.04 m each when open, 0.0 m when closed. On "close", the vial, lid or beaker
  nearest the tool (within ``CARRY_RADIUS_M``, the motion's own object first) moves with the hand
  until "open".

``LiveView`` (``bt-lab run --viz``) serves the same scene from a meshcat server on 127.0.0.1 only and
moves the arm with ``show(q, t)``.
"""

from __future__ import annotations

import base64
import csv
import functools
import gzip
import html
import json
import math
import os
import select
import subprocess
import sys
import tempfile
import time
import webbrowser
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from string import Template
from typing import IO, Any

import numpy as np

from bt_lab.robot.backends.base import HAND_OPEN_WIDTH
from bt_lab.robot.backends.sim import SimulatedRobot

from . import events as ev
from .journal import read_journal

__all__ = [
    "CARRY_RADIUS_M",
    "FRAME_RATE",
    "GAP_S",
    "LiveView",
    "RunMotion",
    "ViewError",
    "view_command",
    "simulated_arm_defaults",
    "motion_frames",
    "read_motions",
    "read_scene_commands",
    "scene_is_stale",
    "write_scene",
]

#: Keyframes per second of motion in scene.html.
FRAME_RATE = 25
#: The animation's pause between two motions (s); it stands for all the run clock between them.
GAP_S = 0.6
#: Finger joint positions (m, per finger: the hand's width is twice this), the backends' hand widths halved.
FINGER_OPEN_M = HAND_OPEN_WIDTH / 2.0
FINGER_CLOSED_M = 0.0
#: A carried object is grasped only this close to the tool point (m).
CARRY_RADIUS_M = 0.05
SCENE_FILE = "scene.html"


class ViewError(Exception):
    """A run folder that cannot be drawn (not a run folder, no motions, a bad motion file, no lab)."""


# ------------------------------------------------------------------------------------------------
# Reading a run folder


@dataclass
class RunMotion:
    """One motion of a run. ``joint_path`` (N, 7) rad; ``events`` [(row, "close"|"open")];
    ``start_s``/``end_s`` run clock (s), ``end_s`` None when the journal has no end for it;
    ``ok`` whether it finished (None: unknown)."""

    index: int
    action_id: str
    file: str
    joint_path: np.ndarray
    events: list[tuple[int, str]]
    skill: str
    object: str
    start_s: float
    end_s: float | None
    ok: bool | None


def read_motions(folder) -> list[RunMotion]:
    """Every motion of a run folder, in journal order. Raises ``ViewError`` for a folder that is not a
    run folder or a motion file that cannot be read (``path:line: message``)."""
    folder = Path(folder)
    journal = folder / "journal.jsonl"
    if not folder.is_dir():
        raise ViewError(f"{folder}: not a directory")
    if not journal.is_file():
        raise ViewError(f"{folder}: not a run folder (no journal.jsonl)")
    events = [ev.parse(e) for e in read_journal(folder)]  # read_journal gives only lines parse takes
    motions: list[RunMotion] = []
    for i, mp in enumerate(events):
        if not isinstance(mp, ev.MotionPath):
            continue
        rel = mp.file
        if not rel:
            raise ViewError(f"{journal}:{i + 1}: motion_path without a file")
        path = _read_joint_path(folder / rel)
        end_s, ok = None, None
        for later in events[i + 1:]:
            if isinstance(later, ev.ActionFinished) and later.action_id == mp.get("action_id"):
                end_s, ok = float(later.get("time")), bool(later.get("ok", True))
                break
            if isinstance(later, (ev.MotionPath, ev.RunResumed)):
                break
        motions.append(RunMotion(
            index=len(motions), action_id=str(mp.get("action_id", "")), file=str(rel), joint_path=path,
            events=[(int(r), str(a)) for r, a in mp.get("events", [])], skill=str(mp.get("skill", "")),
            object=str(mp.get("object", "")), start_s=float(mp.get("time", 0.0)), end_s=end_s, ok=ok))
    return motions


def _read_joint_path(path: Path) -> np.ndarray:
    if not path.is_file():
        raise ViewError(f"{path}: motion file not found")
    rows = []
    with open(path, newline="", encoding="utf-8") as fh:
        for line_no, row in enumerate(csv.reader(fh), start=1):
            if line_no == 1 and row and row[0].strip() == "q1":
                continue
            if not row:
                continue
            try:
                values = [float(x) for x in row]
            except ValueError:
                raise ViewError(f"{path}:{line_no}: not a row of numbers: {','.join(row)[:60]}") from None
            if len(values) != 7:
                raise ViewError(f"{path}:{line_no}: expected 7 joint angles, got {len(values)}")
            rows.append(values)
    if not rows:
        raise ViewError(f"{path}: no joint rows")
    return np.array(rows, dtype=float)


def _run_started(folder: Path) -> dict:
    """The line of the journal's first ``run_started``, else ``{}``."""
    for line in read_journal(folder):
        if isinstance(ev.parse(line), ev.RunStarted):  # read_journal gives only lines parse takes
            return line
    return {}


# ------------------------------------------------------------------------------------------------
# The robot: pinocchio's full model (fingers included) with its visual geometry


@functools.lru_cache(maxsize=2)
def _robot_models(urdf: str):
    """(model, visual_model) of the Panda with its two finger joints; meshes resolved in the wheel's share."""
    import pinocchio as pin

    share = Path(urdf).resolve().parents[4]  # <share>/example-robot-data/robots/panda_description/urdf/x
    model = pin.buildModelFromUrdf(urdf)
    visual = pin.buildGeomFromUrdf(model, urdf, pin.GeometryType.VISUAL, package_dirs=[str(share)])
    return model, visual


def _urdf() -> str:
    from bt_lab.robot.panda import panda_urdf_path

    return str(panda_urdf_path())


class _Kinematics:
    """Placements of the Panda's visual meshes and of its tool frame for (arm q, finger opening)."""

    def __init__(self, urdf: str, tcp: str = "panda_hand_tcp"):
        import pinocchio as pin

        self.pin = pin
        self.model, self.visual = _robot_models(urdf)
        self.data = self.model.createData()
        self.visual_data = pin.GeometryData(self.visual)
        if not self.model.existFrame(tcp):
            tcp = "panda_hand_tcp"
        self.tcp_id = self.model.getFrameId(tcp)
        self.names = [g.name for g in self.visual.geometryObjects]
        self.scales = [np.asarray(g.meshScale, dtype=float) for g in self.visual.geometryObjects]

    def full_q(self, q: np.ndarray, finger: float) -> np.ndarray:
        full = np.zeros(self.model.nq)
        full[:7] = q
        full[7:] = finger
        return full

    def placements(self, q: np.ndarray, finger: float) -> tuple[list[np.ndarray], np.ndarray]:
        """(4x4 pose of each visual mesh, scale applied; 4x4 tool pose), base frame, metres."""
        pin = self.pin
        full = self.full_q(q, finger)
        pin.forwardKinematics(self.model, self.data, full)
        pin.updateGeometryPlacements(self.model, self.data, self.visual, self.visual_data)
        poses = []
        for k, scale in enumerate(self.scales):
            T = self.visual_data.oMg[k].homogeneous.copy()
            T[:3, :3] = T[:3, :3] * scale[None, :]
            poses.append(T)
        tool = pin.updateFramePlacement(self.model, self.data, self.tcp_id).homogeneous.copy()
        return poses, tool


# ------------------------------------------------------------------------------------------------
# Timeline: each motion sampled at FRAME_RATE


@dataclass
class _MotionFrames:
    motion: RunMotion
    duration_s: float  # of the animation of this motion
    q: np.ndarray  # (F, 7)
    finger: np.ndarray  # (F,)
    grips: list[tuple[int, str]]  # (frame within this motion, action) where a gripper action ends
    start_frame: int = 0


@functools.lru_cache(maxsize=1)
def simulated_arm_defaults() -> dict[str, float]:
    """``SimulatedRobot``'s own defaults (``speed_scale``, ``tool_speed``, ``gripper_time_s``): the view
    plays a motion as the simulated arm ran it."""
    import inspect

    params = inspect.signature(SimulatedRobot.__init__).parameters
    return {k: float(params[k].default) for k in ("speed_scale", "tool_speed", "gripper_time_s")}


def _motion_time_law(panda, motion: RunMotion):
    """(Trajectory, phases, modelled duration s) of a motion as the simulated arm executes it; phases are
    ("move", t0, t1, row0, row1, m0) (``m0``: the piece's start on the trajectory's own time) and
    ("grip", t0, t1, row, action, 0), times in s from the motion's start."""
    from bt_lab.robot.timelaw import trajectory

    arm = simulated_arm_defaults()
    path = motion.joint_path
    events = sorted((r, a) for r, a in motion.events if 0 <= r < len(path))
    traj = trajectory(path, model="panda", speed_scale=arm["speed_scale"], events=events, robot=panda,
                      tool_speed=arm["tool_speed"])
    grip_s = arm["gripper_time_s"]
    grips: dict[int, list[str]] = {}
    for row, action in events:
        grips.setdefault(row, []).append(action)
    # (kind, t0, t1, row0, row1 of a move | the action of a grip, the move's start on the trajectory)
    phases: list[tuple[str, float, float, int, int | str, float]] = []
    pause = 0.0
    for action in grips.get(0, []):  # events at the first row: the gripper acts before the arm moves
        phases.append(("grip", pause, pause + grip_s, 0, action, 0.0))
        pause += grip_s
    for (m0, m1), (row0, row1) in zip(traj.pieces, traj.piece_rows):
        if row1 > row0:
            phases.append(("move", pause + m0, pause + m1, row0, row1, m0))
        for action in grips.get(row1, []) if row1 > 0 else []:
            phases.append(("grip", pause + m1, pause + m1 + grip_s, row1, action, 0.0))
            pause += grip_s
    return traj, phases, pause + traj.duration


def _finger_after(action: str) -> float:
    return FINGER_CLOSED_M if action == "close" else FINGER_OPEN_M


def motion_frames(panda, motion: RunMotion, fps: int = FRAME_RATE, finger0: float = FINGER_OPEN_M) -> _MotionFrames:
    """The motion sampled at ``fps``: joint angles and finger opening at frames ``k / fps``.

    The modelled time law is stretched to the journal's duration when the motion finished; a failed
    motion is cut at the journal's duration (the arm stopped there)."""
    traj, phases, modelled = _motion_time_law(panda, motion)
    journal = None if motion.end_s is None else max(motion.end_s - motion.start_s, 0.0)
    scale, duration = 1.0, modelled
    if journal is not None and motion.ok and modelled > 0 and journal > 0:
        scale, duration = journal / modelled, journal
    elif journal is not None and motion.ok is False:
        duration = min(journal, modelled)
    n = int(math.ceil(duration * fps - 1e-9)) + 1
    path = traj.joint_path
    q = np.zeros((n, 7))
    finger = np.zeros(n)
    grips: list[tuple[int, str]] = []
    grip_actions = [p[4] for p in phases if p[0] == "grip"]
    grips_before = 0
    for k in range(n):
        t = min(k / fps, duration) / scale  # time on the modelled law
        width, qk, grips_done = finger0, path[0], 0
        for kind, t0, t1, a, b, m0 in phases:
            if t >= t1:  # this phase is over
                if kind == "grip":
                    width = _finger_after(b)
                    grips_done += 1
                    qk = path[a]
                else:
                    qk = path[b]
                continue
            if kind == "move":
                qk = traj.q_at(m0 + (t - t0))
            else:
                frac = min(max((t - t0) / (t1 - t0), 0.0), 1.0)
                width, qk = width + frac * (_finger_after(b) - width), path[a]
            break
        for g in range(grips_before, grips_done):
            grips.append((k, grip_actions[g]))
        grips_before = grips_done
        q[k], finger[k] = qk, width
    return _MotionFrames(motion, duration, q, finger, grips)


# ------------------------------------------------------------------------------------------------
# The lab's objects as shapes


@dataclass
class _Shape:
    parts: list  # [(meshcat geometry, 4x4 offset in the object's frame)]
    colour: int
    opacity: float = 1.0
    movable: bool = False
    height: float = 0.05  # of the label above the pose (m)


def _upright(offset_z: float = 0.0, x: float = 0.0) -> np.ndarray:
    """meshcat cylinders stand along their y axis: turn y to z, then shift."""
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
    T[:3, 3] = [x, 0.0, offset_z]
    return T


def _shift(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [x, y, z]
    return T


def _object_shape(name: str) -> _Shape:
    """A shape for a lab object, chosen by its name (see the module's docstring)."""
    import meshcat.geometry as mg

    n = name.lower()
    if "dispenser" in n or "spout" in n:
        return _Shape([(mg.Cylinder(0.06, 0.004), _upright(0.05)), (mg.Box([0.03, 0.03, 0.03]), _shift(z=0.095))],
                      0x9e9e9e, height=0.13)
    if "flask" in n:
        return _Shape([(mg.Cylinder(0.03, 0.012), _upright(-0.015)), (mg.Sphere(0.049), _shift(z=-0.079))],
                      0xc6e2ff, 0.45, height=0.04)
    if "beaker" in n:
        return _Shape([(mg.Cylinder(0.095, 0.035), _upright(0.0))], 0xd6f0ff, 0.4, movable=True, height=0.07)
    if "stir" in n and "plate" in n:
        return _Shape([(mg.Box([0.14, 0.14, 0.068]), _shift(x=0.075, z=-0.016)),
                       (mg.Cylinder(0.012, 0.01), _shift(x=0.0))], 0x5a5a5a, height=0.04)
    if n.startswith("lid") or "_lid" in n:
        if n.endswith("_pick"):
            return _Shape([(mg.Cylinder(0.012, 0.015), _upright(0.0))], 0x303030, movable=True, height=0.03)
        return _Shape([(mg.Cylinder(0.002, 0.017), _upright(-0.006))], 0x8080ff, 0.35, height=0.03)
    if "vial" in n:
        if "stand" in n or "rack" in n or "place" in n:
            return _Shape([(mg.Cylinder(0.004, 0.025), _upright(-0.032))], 0x70c070, 0.5, height=0.05)
        return _Shape([(mg.Cylinder(0.06, 0.0135), _upright(0.0))], 0xe8f4ff, 0.6, movable=True, height=0.05)
    if "camera" in n:
        return _Shape([(mg.Box([0.03, 0.02, 0.02]), _shift())], 0x303060, 0.8, height=0.03)
    return _Shape([(mg.Sphere(0.01), _shift())], 0xffa000, 0.7, height=0.03)


def _label_png(text: str) -> bytes:
    import cv2

    width, height = 512, 64
    img = np.full((height, width, 3), 255, np.uint8)
    scale = 1.4
    (w, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 2)
    if w > width - 16:
        scale *= (width - 16) / w
    cv2.putText(img, text, (8, 44), cv2.FONT_HERSHEY_SIMPLEX, scale, (20, 20, 20), 2, cv2.LINE_AA)
    ok, buf = cv2.imencode(".png", img)
    return bytes(buf) if ok else b""


# ------------------------------------------------------------------------------------------------
# Building the scene as meshcat commands


class _CommandRecorder:
    """A meshcat "window" that keeps each command (msgpack bytes) instead of sending it to a server."""

    def __init__(self):
        self.commands: list[bytes] = []

    def send(self, command) -> None:
        import umsgpack

        self.commands.append(umsgpack.packb(command.lower()))


def _visualizer(window):
    import meshcat

    return meshcat.Visualizer(window=window)


def _draw_robot(vis, urdf: str):
    """Load the Panda's meshes at /meshcat/panda/visuals with pinocchio's MeshcatVisualizer."""
    import warnings

    from pinocchio.visualize import MeshcatVisualizer

    model, visual = _robot_models(urdf)
    viz = MeshcatVisualizer(model, None, visual)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        viz.initViewer(viewer=vis)
        viz.loadViewerModel(rootNodeName="panda")
    return viz


@functools.lru_cache(maxsize=2)
def _robot_commands(urdf: str) -> tuple[bytes, ...]:
    """The robot's set_object commands (the meshes; the same for every run)."""
    rec = _CommandRecorder()
    _draw_robot(_visualizer(rec), urdf)
    return tuple(rec.commands)


def _draw_camera_and_bench(vis) -> None:
    import meshcat.geometry as mg

    # The camera's "rotated" node is y-up: world (x, y, z) is (x, z, -y) there.
    vis["/Cameras/default/rotated/<object>"].set_property("position", [1.5, 0.9, -0.7])
    vis["bench"].set_object(mg.Box([1.4, 1.6, 0.01]), mg.MeshLambertMaterial(color=0xb89b72))
    vis["bench"].set_transform(_shift(x=0.25, z=-0.005))


def _draw_lab(vis, lab) -> dict[str, _Shape]:
    """Every lab object at its pose, with a name tag; returns the shapes by name."""
    import meshcat.geometry as mg

    shapes = {}
    for name, obj in lab.objects.items():
        shape = _object_shape(name)
        shapes[name] = shape
        node = vis["lab"][name]
        for k, (geometry, offset) in enumerate(shape.parts):
            material = mg.MeshPhongMaterial(color=shape.colour, transparent=shape.opacity < 1.0,
                                            opacity=shape.opacity)
            node[f"part{k}"].set_object(geometry, material)
            node[f"part{k}"].set_transform(offset)
        node.set_transform(np.asarray(obj.pose, dtype=float))
        png = _label_png(name)
        if png:
            texture = mg.ImageTexture(image=mg.PngImage(png))
            label = vis["lab_labels"][name]
            # A flat box: three.js maps the texture upright on its +x face, top along the box's y axis,
            # which is turned to world z; the text then reads left to right seen from +x (the camera).
            label.set_object(mg.Box([0.0005, 0.015, 0.12]), mg.MeshBasicMaterial(map=texture))
            T = _shift(*(np.asarray(obj.pose)[:3, 3] + [0.0, 0.0, shape.height]))
            T[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
            label.set_transform(T)
    return shapes


def _grasped(own: str, movable: list[str], poses: dict[str, np.ndarray], tool_at: np.ndarray) -> str | None:
    """The object the fingers close on: the motion's own object, else the nearest movable one, if within
    ``CARRY_RADIUS_M`` of the tool point (a knob turned by the fingers carries nothing)."""
    def distance(name):
        return float(np.linalg.norm(poses[name][:3, 3] - tool_at))
    if own in movable and distance(own) <= CARRY_RADIUS_M:
        return own
    near = min(movable, key=distance)
    return near if distance(near) <= CARRY_RADIUS_M else None


def _carried_tracks(frames: list[_MotionFrames], kin: _Kinematics, lab, shapes) -> dict[str, list[np.ndarray]]:
    """Poses (per frame of the whole animation) of every object that the gripper carries at some time."""
    if lab is None:
        return {}
    poses = {name: np.asarray(obj.pose, dtype=float).copy() for name, obj in lab.objects.items()}
    movable = [n for n, s in shapes.items() if s.movable]
    tracks: dict[str, list[np.ndarray]] = {}
    timeline: list[dict[str, np.ndarray]] = []
    held: tuple[str, np.ndarray] | None = None
    for mf in frames:
        grips = dict(mf.grips)
        for k in range(len(mf.q)):
            _, tool = kin.placements(mf.q[k], mf.finger[k])
            if held is not None:
                poses[held[0]] = tool @ held[1]
            action = grips.get(k)
            if action == "close" and held is None and movable:
                pick = _grasped(mf.motion.object, movable, poses, tool[:3, 3])
                if pick is not None:
                    held = (pick, np.linalg.inv(tool) @ poses[pick])
                    tracks.setdefault(pick, [])
            elif action == "open":
                held = None
            timeline.append({n: poses[n].copy() for n in tracks} if tracks else {})
    for name in tracks:
        start = np.asarray(lab.objects[name].pose, dtype=float)
        tracks[name] = [frame.get(name, start) for frame in timeline]
    return tracks


def _quaternion_xyzw(T: np.ndarray) -> list[float]:
    """The rotation of a 4x4 pose as three.js wants it: [x, y, z, w] (columns normalised: drops any scale)."""
    import pinocchio as pin

    R = T[:3, :3] / np.linalg.norm(T[:3, :3], axis=0)[None, :]
    return pin.Quaternion(R).coeffs().tolist()


def _animation(vis, frames: list[_MotionFrames], kin: _Kinematics, carried: dict[str, list[np.ndarray]],
               fps: int):
    """One meshcat animation: every visual mesh (and carried object) keyed at every frame."""
    from meshcat.animation import Animation, AnimationTrack

    anim = Animation(default_framerate=fps)
    keys: dict[str, tuple[list, list, list]] = {}
    gap = int(round(GAP_S * fps))
    frame_no = 0
    index = 0
    for mf in frames:
        mf.start_frame = frame_no
        for k in range(len(mf.q)):
            poses, _ = kin.placements(mf.q[k], mf.finger[k])
            for name, T in zip(kin.names, poses):
                times, positions, quaternions = keys.setdefault(f"panda/visuals/{name}", ([], [], []))
                times.append(frame_no + k)
                positions.append(T[:3, 3].tolist())
                quaternions.append(_quaternion_xyzw(T))
            for name, track in carried.items():
                T = track[index]
                times, positions, quaternions = keys.setdefault(f"lab/{name}", ([], [], []))
                times.append(frame_no + k)
                positions.append(T[:3, 3].tolist())
                quaternions.append(_quaternion_xyzw(T))
            index += 1
        frame_no += len(mf.q) - 1 + gap
    for path, (times, positions, quaternions) in keys.items():
        frame_vis = anim.at_frame(vis[path], 0)
        clip = frame_vis.get_clip()
        clip.tracks["position"] = AnimationTrack("position", "vector3", list(times), positions)
        clip.tracks["quaternion"] = AnimationTrack("quaternion", "quaternion", list(times), quaternions)
    return anim


# ------------------------------------------------------------------------------------------------
# The page



def _template(name: str) -> str:
    """A template of the page (package data: ``bt_lab/run/templates/``)."""
    return resources.files(__package__).joinpath("templates").joinpath(name).read_text(encoding="utf-8")


def _meshcat_js() -> str:
    import meshcat

    path = Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js"
    return path.read_text(encoding="utf-8")


def _packed(command: bytes, compress: bool) -> str:
    """A command as the page holds it: base64 of the (gzipped) msgpack bytes."""
    return base64.b64encode(gzip.compress(command, 6, mtime=0) if compress else command).decode("ascii")


@functools.lru_cache(maxsize=4)
def _robot_packed(urdf: str, compress: bool) -> tuple[str, ...]:
    return tuple(_packed(c, compress) for c in _robot_commands(urdf))


def _json_in_script(value) -> str:
    """JSON that cannot end its <script> element early."""
    return json.dumps(value, separators=(",", ":")).replace("</", "<\\/")


def _load_lab(folder: Path, lab):
    from bt_lab.config.lab import load_lab

    if lab is None:
        lab = _run_started(folder).get("lab")
        if not lab:
            raise ViewError(f"{folder / 'journal.jsonl'}: no run_started event naming the lab file; pass the lab")
    if isinstance(lab, (str, os.PathLike)):
        path = Path(lab)
        if not path.is_file():
            raise ViewError(f"{path}: the run's lab file is not there (pass the lab file with --lab)")
        try:
            return load_lab(str(path))
        except Exception as exc:  # ConfigError: already path:line:col
            raise ViewError(str(exc)) from None
    return lab


def write_scene(folder, lab=None, *, fps: int = FRAME_RATE, compress: bool = True) -> Path:
    """Write ``folder/scene.html`` (see the module's docstring) and return its path.

    ``lab``: a ``Lab``, a lab file's path, or None for the lab named by the journal's ``run_started``.
    ``compress`` gzips each meshcat command inside the page (the browser unpacks it with
    ``DecompressionStream``; about a third of the size). Raises ``ViewError`` (clear message) for a folder
    that is not a run folder, holds no motions, or whose lab file cannot be read.
    """
    from bt_lab.robot.panda import Panda

    folder = Path(folder)
    motions = read_motions(folder)
    if not motions:
        raise ViewError(f"{folder}: the run holds no motions (no motion_path events in journal.jsonl)")
    lab = _load_lab(folder, lab)
    urdf = _urdf()
    panda = Panda(tcp=lab.robot.tcp, urdf=urdf)
    kin = _Kinematics(urdf, lab.robot.tcp)

    frames: list[_MotionFrames] = []
    finger = FINGER_OPEN_M
    for motion in motions:
        mf = motion_frames(panda, motion, fps, finger)
        finger = float(mf.finger[-1])
        frames.append(mf)

    rec = _CommandRecorder()
    vis = _visualizer(rec)
    _draw_camera_and_bench(vis)
    shapes = _draw_lab(vis, lab)
    carried = _carried_tracks(frames, kin, lab, shapes)
    # The arm at the first motion's first row until the animation plays.
    poses, _ = kin.placements(frames[0].q[0], frames[0].finger[0])
    for name, T in zip(kin.names, poses):
        vis["panda/visuals"][name].set_transform(T)
    anim = _animation(vis, frames, kin, carried, fps)
    vis.set_animation(anim, play=True, repetitions=1)
    scene_commands = rec.commands[:]
    # meshes first, then the scene (the camera, lab and arm pose), the animation last
    packed = list(_robot_packed(urdf, compress)) + [_packed(c, compress) for c in scene_commands]

    started = _run_started(folder)
    protocol = str(started.get("protocol", "")) or folder.name
    total_s = sum(mf.duration_s for mf in frames)
    span_s = max((m.end_s if m.end_s is not None else m.start_s) for m in motions) - motions[0].start_s
    manifest: dict[str, Any] = {
        "fps": fps,
        "gzip": bool(compress),
        "gap_s": GAP_S,
        "frames": sum(len(mf.q) for mf in frames),
        "animated_paths": sorted(path.lower() for path in anim.clips),
        "objects": sorted(lab.objects),
        "robot_meshes": list(kin.names),
        "motions": [{
            "index": mf.motion.index, "action_id": mf.motion.action_id, "skill": mf.motion.skill,
            "object": mf.motion.object, "file": mf.motion.file, "rows": int(len(mf.motion.joint_path)),
            "events": [[r, a] for r, a in mf.motion.events],
            "run_clock_start_s": mf.motion.start_s, "run_clock_end_s": mf.motion.end_s, "ok": mf.motion.ok,
            "duration_s": round(mf.duration_s, 4), "frames": int(len(mf.q)),
            "frame_start": mf.start_frame, "frame_end": mf.start_frame + len(mf.q) - 1,
        } for mf in frames],
        "carried": sorted(carried),
    }
    rows = "\n".join(
        f"<tr><td>{m['index'] + 1}</td><td>{html.escape(m['skill'])}</td><td>{html.escape(m['object'])}</td>"
        f"<td>{m['run_clock_start_s']:.1f}</td><td>{m['frame_start'] / fps:.1f}</td></tr>"
        for m in manifest["motions"])
    title = f"bt-lab view: {protocol} ({folder.name}), {len(motions)} motions, waiting compressed"
    summary = (f"{len(motions)} motions, {total_s:.1f} s of arm motion played back to back; the run clock between "
               f"them ({max(span_s - total_s, 0.0):.0f} s of {span_s:.0f} s) is compressed to {GAP_S} s pauses. "
               "Play, pause and scrub under Animations (the controls at the top right).")
    page = Template(_template("view.html")).substitute(
        title=html.escape(title), heading=html.escape(f"{protocol}: {folder.name}"), summary=html.escape(summary),
        rows=rows, meshcat_js=_meshcat_js(), manifest=_json_in_script(manifest),
        commands=_json_in_script(packed), loader_js=_template("view_loader.js"))
    out = folder / SCENE_FILE
    tmp = out.with_suffix(".html.tmp")
    tmp.write_text(page, encoding="utf-8")
    os.replace(tmp, out)
    return out


def scene_is_stale(folder) -> bool:
    """Whether ``folder/scene.html`` is missing or older than the journal, a motion file or this module."""
    folder = Path(folder)
    scene = folder / SCENE_FILE
    if not scene.is_file():
        return True
    made = scene.stat().st_mtime
    sources = [folder / "journal.jsonl", Path(__file__)] + list((folder / "data" / "motions").glob("*.csv")) \
        + list((Path(__file__).parent / "templates").glob("view*"))
    lab = _run_started(folder).get("lab")
    if lab:
        sources.append(Path(lab))
    return any(p.is_file() and p.stat().st_mtime > made for p in sources)


def read_scene_commands(path) -> tuple[dict, list[dict]]:
    """(manifest, decoded meshcat commands) of a scene.html: for tests and inspection."""
    import re

    import umsgpack

    text = Path(path).read_text(encoding="utf-8")
    def block(name):
        m = re.search(rf'<script type="application/json" id="{name}">(.*?)</script>', text, re.S)
        if m is None:
            raise ViewError(f"{path}: no {name} block; not a bt-lab scene")
        return json.loads(m.group(1))
    manifest = block("bt-lab-manifest")
    commands = []
    for b64 in block("bt-lab-commands"):
        raw = base64.b64decode(b64)
        commands.append(umsgpack.unpackb(gzip.decompress(raw) if manifest.get("gzip") else raw))
    return manifest, commands


# ------------------------------------------------------------------------------------------------
# bt-lab view


def view_command(folder, open_browser: bool = False, lab=None, force: bool = False, out=None, err=None) -> int:
    """``bt-lab view DIR [--open] [--lab FILE] [--force]``: write DIR/scene.html when it is missing or stale
    (always with ``force`` or a ``lab``), print its path, and open it in the web browser with
    ``open_browser``. 0 when done; 2 (a message on ``err``, no traceback) when DIR is not a run folder,
    holds no motions, or a motion or lab file is bad."""
    out = out or sys.stdout
    err = err or sys.stderr
    folder = Path(folder)
    try:
        if force or lab or scene_is_stale(folder):
            path = write_scene(folder, lab=lab)
        else:
            read_motions(folder)  # still a run folder with motions?
            path = folder / SCENE_FILE
    except ViewError as exc:
        print(f"bt-lab view: error: {exc}", file=err)
        return 2
    print(path, file=out)
    if open_browser:
        webbrowser.open(path.resolve().as_uri())
    return 0


# ------------------------------------------------------------------------------------------------
# The live view: meshcat's server, bound to 127.0.0.1


class _ZmqWindow:
    """A meshcat "window" over ZMQ that never blocks longer than ``timeout_s``; after a failure it is dead."""

    def __init__(self, zmq_url: str, timeout_s: float = 2.0):
        import zmq

        self._zmq = zmq
        self.context: Any = zmq.Context.instance()  # zmq's Context is generic over its socket type
        self.socket = self.context.socket(zmq.REQ)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.RCVTIMEO, int(timeout_s * 1000))
        self.socket.setsockopt(zmq.SNDTIMEO, int(timeout_s * 1000))
        self.socket.connect(zmq_url)
        self.dead: str | None = None

    def _request(self, frames: list[bytes]) -> bytes:
        if self.dead:
            raise ConnectionError(self.dead)
        try:
            self.socket.send_multipart(frames)
            return self.socket.recv()
        except self._zmq.ZMQError as exc:
            self.dead = f"the meshcat server stopped answering ({exc})"
            raise ConnectionError(self.dead) from None

    def send(self, command) -> None:
        import umsgpack

        data = command.lower()
        self._request([data["type"].encode(), data["path"].encode(), umsgpack.packb(data)])

    def send_raw(self, packed: bytes) -> None:
        import umsgpack

        data = umsgpack.unpackb(packed)
        self._request([data["type"].encode(), data.get("path", "").encode(), packed])

    def close(self) -> None:
        self.socket.close(0)


#: the run's pid, handed to the view's server process so that it exits when the run is gone
PARENT_ENV = "BT_LAB_VIEW_PARENT"


def _serve_loopback() -> int:
    """The live view's server process: meshcat's ZMQ/websocket bridge with its web server on 127.0.0.1.

    meshcat's own ``ZMQWebSocketBridge`` binds ZMQ to 127.0.0.1 but calls tornado's ``listen(port)``
    without an address, which listens on every interface; here ``listen`` is pinned to 127.0.0.1."""
    import tornado.web
    from meshcat.servers import zmqserver

    class LoopbackApplication(tornado.web.Application):
        def listen(self, port, address=None, **kwargs):
            return super().listen(port, address="127.0.0.1", **kwargs)

    class LoopbackBridge(zmqserver.ZMQWebSocketBridge):
        def make_app(self):
            return LoopbackApplication([
                (r"/static/(.*)", zmqserver.StaticFileHandlerNoCache,
                 {"path": zmqserver.VIEWER_ROOT, "default_filename": zmqserver.VIEWER_HTML}),
                (r"/", zmqserver.WebSocketHandler, {"bridge": self}),
            ])

    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the run's Ctrl-C (a pause) is not for the view
    parent = int(os.environ.get(PARENT_ENV, "0") or 0)

    def watch_parent() -> None:  # the run died (whatever killed it): so does its view
        while True:
            time.sleep(0.5)
            if parent and os.getppid() != parent:
                os._exit(0)

    threading.Thread(target=watch_parent, name="parent watch", daemon=True).start()
    bridge = LoopbackBridge(host="127.0.0.1")
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)
    sys.stdout = open(os.devnull, "w")  # nobody reads our stdout any more: never block on a full pipe
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass
    return 0


class LiveView:
    """The run shown live in meshcat (``bt-lab run --viz``), served on 127.0.0.1 only.

    ``start() -> url | None`` starts the server process (``python -m bt_lab.run.view --serve``) and draws
    the Panda and the lab's objects; None when it could not (``error`` says why; the run goes on without
    a view). ``show(q, t, gripper_width=None)`` moves the arm to joint angles ``q`` (rad, (7,)) at run clock
    ``t`` (s); at most ``max_rate_hz`` updates a second of wall time reach the browser (the latest pose wins,
    ``flush()`` sends a held one). ``gripper(action, q, t)`` fits ``RobotBackend.on_gripper``. ``close()``
    stops the server. Every method is a no-op once the view has failed; none raises.
    """

    def __init__(self, lab=None, *, tcp: str = "panda_hand_tcp", max_rate_hz: float = 30.0,
                 start_timeout_s: float = 20.0, wall: Callable[[], float] = time.monotonic,
                 warn: Callable[[str], None] | None = None):
        self.lab = lab
        self.tcp = getattr(getattr(lab, "robot", None), "tcp", tcp)
        self.min_interval_s = 1.0 / max_rate_hz if max_rate_hz > 0 else 0.0
        self.start_timeout_s = start_timeout_s
        self.wall = wall
        self.warn = warn or (lambda text: print(f"bt-lab: {text}", file=sys.stderr))
        self.url: str | None = None
        self.zmq_url: str | None = None
        self.error: str | None = None
        self.last_time: float | None = None
        self.server_pid: int | None = None  # the server process we started, for diagnostics
        self._proc: subprocess.Popen | None = None
        self._window: _ZmqWindow | None = None
        self._vis: Any = None  # meshcat's Visualizer (meshcat is untyped)
        self._kin: _Kinematics | None = None
        self._log: IO[bytes] | None = None  # the server's stderr, kept for a failure's message
        self._finger = FINGER_OPEN_M
        self._pending: tuple[np.ndarray, float] | None = None
        self._last_sent = -math.inf

    @property
    def running(self) -> bool:
        return self._window is not None and self.error is None

    # -- starting ---------------------------------------------------------------------------------
    def start(self) -> str | None:
        try:
            self._start_server()
            assert self.zmq_url is not None, "the started server said its zmq url"
            self._window = _ZmqWindow(self.zmq_url)
            self._vis = _visualizer(self._window)
            urdf = _urdf()
            self._kin = _Kinematics(urdf, self.tcp)
            for packed in _robot_commands(urdf):
                self._window.send_raw(packed)
            _draw_camera_and_bench(self._vis)
            if self.lab is not None:
                _draw_lab(self._vis, self.lab)
        except Exception as exc:  # no view is no reason to stop a run
            self._fail(f"the 3D view could not start: {exc}")
            return None
        return self.url

    def _start_server(self) -> None:
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self._log = tempfile.TemporaryFile()
        # in the run's process group (a kill of the group takes it along), and it watches its parent:
        # when the run dies, even by kill -9, the server exits (_serve_loopback)
        env[PARENT_ENV] = str(os.getpid())
        self._proc = subprocess.Popen([sys.executable, "-u", "-m", "bt_lab.run.view", "--serve"],
                                      stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=self._log,
                                      env=env)
        self.server_pid = self._proc.pid
        deadline = self.wall() + self.start_timeout_s
        lines: dict[str, str] = {}
        buffer = b""
        while "web_url" not in lines:
            left = deadline - self.wall()
            if left <= 0:
                raise RuntimeError(f"the meshcat server did not start within {self.start_timeout_s:.0f} s")
            stdout = self._proc.stdout
            assert stdout is not None, "started with stdout=PIPE"
            ready, _, _ = select.select([stdout], [], [], min(left, 0.2))
            if ready:
                chunk = os.read(stdout.fileno(), 4096)
                if not chunk:
                    self._proc.wait(timeout=5)
                    raise RuntimeError(f"the meshcat server exited ({self._proc.returncode}): {self._server_log()}")
                buffer += chunk
                *done, buffer = buffer.split(b"\n")
                for line in done:
                    key, _, value = line.decode("utf-8", "replace").strip().partition("=")
                    lines[key] = value
            elif self._proc.poll() is not None:
                raise RuntimeError(f"the meshcat server exited ({self._proc.returncode}): {self._server_log()}")
        self.zmq_url, self.url = lines["zmq_url"], lines["web_url"]

    def _server_log(self) -> str:
        try:
            log = self._log
            assert log is not None, "the server was started with this log"
            log.seek(0)
            text = log.read().decode("utf-8", "replace").strip().splitlines()
            return text[-1] if text else "no message"
        except Exception:
            return "no message"

    def _fail(self, message: str) -> None:
        if self.error is None:
            self.error = message
            self.warn(message + "; the run goes on without it")
        self._stop_server()

    # -- updates ----------------------------------------------------------------------------------
    def show(self, q, t: float | None = None, gripper_width: float | None = None) -> None:
        """Move the arm to ``q`` (rad) at run clock ``t`` (s); ``gripper_width`` (m, between the fingers)."""
        if not self.running:
            return
        if gripper_width is not None:
            self._finger = min(max(float(gripper_width) / 2.0, FINGER_CLOSED_M), FINGER_OPEN_M)
        self._pending = (np.array(q, dtype=float), float(t) if t is not None else math.nan)
        if self.wall() - self._last_sent >= self.min_interval_s:
            self.flush()

    def gripper(self, action: str, q, t: float | None = None) -> None:
        """``RobotBackend.on_gripper`` listener: the fingers closed or opened at ``q``."""
        if not self.running:
            return
        self._finger = FINGER_CLOSED_M if action == "close" else FINGER_OPEN_M
        self._pending = (np.array(q, dtype=float), float(t) if t is not None else math.nan)
        self.flush()

    def flush(self) -> None:
        """Send the latest pose now, whatever the rate limit."""
        if not self.running or self._pending is None:
            return
        q, t = self._pending
        self._pending = None
        try:
            assert self._kin is not None, "running: start() made the kinematics"
            poses, _ = self._kin.placements(q, self._finger)
            for name, T in zip(self._kin.names, poses):
                self._vis["panda/visuals"][name].set_transform(T)
        except Exception as exc:
            self._fail(f"the 3D view stopped: {exc}")
            return
        self._last_sent = self.wall()
        self.last_time = t

    # -- stopping ---------------------------------------------------------------------------------
    def _stop_server(self) -> None:
        if self._window is not None:
            try:
                self._window.close()
            except Exception:
                pass
            self._window = None
        proc, self._proc = self._proc, None
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
        if proc is not None and proc.stdout is not None:
            proc.stdout.close()
        log, self._log = self._log, None
        if log is not None:
            log.close()

    def close(self) -> None:
        """Send the last pose and stop the server; idempotent."""
        if self.running:
            self.flush()
        self._stop_server()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


if __name__ == "__main__":
    if sys.argv[1:] == ["--serve"]:
        sys.exit(_serve_loopback())
    print("this module's own entry is --serve (the view's loopback server); write a run's view with "
          "'bt-lab view DIR'", file=sys.stderr)
    sys.exit(2)
