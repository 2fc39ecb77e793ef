"""Synthetic, human-like kinesthetic demonstrations for the Panda (there are no recordings of the real lab).

How a recording is made, for one skill:

1. **Designed path.** A hand-designed sequence of tool poses (``Waypoint``) relative to the skill's objects in
   the demonstration scene (``devices/demo_scene.yaml``), joined by constant-screw (ScLERP) motions. The
   pour tilts the beaker about a horizontal axis through its lip; the stirrer turns about the knob's axis;
   view brings the vial before the wrist camera.
2. **Human timing.** Each motion gets a random duration and a minimum-jerk profile whose progress is warped
   by a smooth random speed modulation; one or two pauses of 0.5-2 s stop the hand mid-motion; the hand
   dwells a little at each waypoint and while the gripper moves.
3. **Tremor.** Band-limited noise (0.3-8 Hz) of ``tremor_m`` RMS in position (m, 3-D norm) and
   ``tremor_rad`` RMS in orientation (rad, about the tool point) is added to the designed path.
4. **Tracking.** The Panda model follows the trembling path with damped-least-squares differential IK
   (pinocchio), sample by sample, and the result is recorded in joint space: ``time_s,q1..q7,gripper``
   (s, rad, gripper opening in m: 0.0 closed .. 0.08 open).

Everything is seeded: ``record(skill, seed=s)`` gives the same recording every time.

Conventions: poses are 4x4 in the Panda's base frame (metres); the tool frame is ``panda_hand_tcp`` (z along
the fingers, fingers closing along y). Held vessels hang from a top-down grasp: tool z points down.

Command line (regenerates ``skills/<name>/demonstration.{csv,yaml}`` and, when the learning code is
importable, ``skill.json``)::

    python -m bt_lab.learning.synthetic [SKILL ...] [--out skills] [--seed N] [--scene devices/demo_scene.yaml]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from bt_lab.config.fields import INVALID, Reader, _Invalid
from bt_lab.config.lab import rotation_from_rpy
from bt_lab.config.located import ConfigError, Mark, Problems, YMap, YScalar, load_yaml
from bt_lab.geometry import rotation_about, sclerp, se3_exp, transform, transform_inverse
from bt_lab.robot import Panda, plan_screw_motion
from bt_lab.shipped import shipped_path

if TYPE_CHECKING:
    from bt_lab.learning.skill import Skill

__all__ = [
    "SKILLS", "DEFAULT_SCENE", "DemoScene", "Waypoint", "Script", "Recording",
    "load_demo_scene", "design", "record", "tremor", "write_demonstration", "generate", "main",
]

#: The library's skills, in the order the CLI makes them.
SKILLS = ("pick", "place", "pour", "predispense", "postdispense", "stirrer", "stirrer_magnetite", "view")
OPEN = 0.08  # gripper opening (m) when open
RATE_HZ = 200.0
DEFAULT_SCENE = str(shipped_path("devices") / "demo_scene.yaml")

DESCRIPTIONS = {
    "pick": "pick a scintillation vial from the rack: approach above it, descend, close, lift",
    "place": "place the held vial on its stand: carry above it, lower, open, retreat upwards",
    "pour": "pour from the held beaker into the round-bottom flask: carry over the mouth, tilt 100 deg "
            "about the beaker's lip, hold, tilt back, withdraw",
    "predispense": "carry the held vial under a dispenser's spout and raise it to the outlet",
    "postdispense": "lower the held vial from a dispenser's spout and back away from it",
    "stirrer": "turn the stir plate's speed knob 90 deg (gold nanoparticles): grasp, turn about the knob's "
               "axis, release, retreat",
    "stirrer_magnetite": "turn the stir plate's speed knob 150 deg (magnetite): grasp, turn about the knob's "
                         "axis, release, retreat",
    "view": "bring the vial on its stand before the wrist camera and hold still",
}


# ----------------------------------------------------------------------------------------------------------
# The demonstration scene


@dataclass
class DemoScene:
    """The demonstration scene read from ``devices/demo_scene.yaml``.

    ``objects``: scene object poses (4x4, base frame); ``vessels``: per vessel ``diameter``, ``height``,
    ``grasp_height`` (m; the knob has ``diameter`` and ``grasp_depth``); ``camera_mount``: the wrist camera's
    optical frame in the tool frame (4x4); ``view_distance`` (m) and ``view_elevation`` (rad) of the view
    skill; ``demonstrations``: per skill, the skill's object names mapped to scene object names.
    """

    path: str
    objects: dict[str, np.ndarray]
    bench_top: float
    vessels: dict[str, dict[str, float]]
    camera_mount: np.ndarray
    view_distance: float
    view_elevation: float
    demonstrations: dict[str, dict[str, str]]

    def skill_objects(self, skill: str) -> dict[str, np.ndarray]:
        """The object poses a skill's demonstration was recorded with, by the skill's object names."""
        return {name: self.objects[scene_name].copy()
                for name, scene_name in self.demonstrations[skill].items()}

    def vessel(self, name: str, key: str) -> float:
        return self.vessels[name][key]


_VESSEL_KEYS = {"vial": ("diameter", "height", "grasp_height"), "beaker": ("diameter", "height", "grasp_height"),
                "lid": ("diameter", "height", "grasp_height"), "knob": ("diameter", "grasp_depth")}
_SKILL_OBJECTS = {"pick": ("vial",), "place": ("vial_stand",), "predispense": ("dispenser",),
                  "postdispense": ("dispenser",), "pour": ("flask",), "stirrer": ("stir_plate",),
                  "stirrer_magnetite": ("stir_plate",), "view": ("vial",)}


def load_demo_scene(path: str = DEFAULT_SCENE) -> DemoScene:
    """Read the demonstration scene; raise ``ConfigError`` listing every problem as ``path:line:col: ...``."""
    problems = Problems()
    root = load_yaml(path, problems)
    scene = _SceneReader(path, problems).read(root) if root is not None else None
    problems.raise_if_any()
    assert scene is not None
    return scene


class _SceneReader:
    TOP = ("scene", "bench_top", "objects", "vessels", "wrist_camera", "demonstrations")

    def __init__(self, path: str, problems: Problems):
        self.path, self.problems, self.r = path, problems, Reader(problems)

    def pose(self, node, what, mark):
        r = self.r
        m = r.mapping(node, what, ("position", "yaw", "rpy", "note"), required=("position",), at=mark)
        if m is INVALID:
            return INVALID
        position = r.numbers(m.get("position"), f"{what} position (metres)", 3)
        rpy: tuple[float, float, float] | _Invalid = (0.0, 0.0, 0.0)
        if "yaw" in m and "rpy" in m:
            self.problems.add(m.where_key("rpy"), f"{what}: give either yaw or rpy, not both")
            return INVALID
        if "yaw" in m:
            yaw = r.quantity(m.get("yaw"), f"{what} yaw", "angle")
            rpy = INVALID if yaw is INVALID else (0.0, 0.0, yaw)
        elif "rpy" in m:
            rpy = r.quantities(m.get("rpy"), f"{what} rpy", 3, "angle")
        if "note" in m:
            r.string(m.get("note"), f"{what} note", allow_empty=True)
        if position is INVALID or rpy is INVALID:
            return INVALID
        return transform(rotation_from_rpy(*rpy), np.array(position, dtype=float))

    def read(self, root) -> DemoScene | None:
        r, before = self.r, len(self.problems)
        top = r.mapping(root, "the demonstration scene", self.TOP,
                        required=("objects", "vessels", "wrist_camera", "demonstrations"), at=Mark(self.path))
        if top is INVALID:
            return None
        if "scene" in top:
            r.string(top.get("scene"), "scene")
        bench = r.quantity(top.get("bench_top"), "bench_top", "length") if "bench_top" in top else 0.0
        objects: dict[str, np.ndarray] = {}
        node = top.get("objects")
        if isinstance(node, YMap):
            for k, v in node.items:
                name = r.key_name(k, "an object name")
                pose = self.pose(v, f"object '{name}'", k.mark)
                if name is not INVALID and pose is not INVALID:
                    objects[name] = pose
        elif node is not None:
            self.problems.add(node, f"objects must be a mapping of names to poses, got {node.describe()}")
        vessels: dict[str, dict[str, float]] = {}
        vessels_key = top.key_node("vessels")
        vnode = r.mapping(top.get("vessels"), "vessels", tuple(_VESSEL_KEYS), required=tuple(_VESSEL_KEYS),
                          at=vessels_key.mark if vessels_key else None)
        if vnode is not INVALID:
            for name, keys in _VESSEL_KEYS.items():
                m = r.mapping(vnode.get(name), f"vessel '{name}'", keys, required=keys)
                if m is INVALID:
                    continue
                vals = {key: r.number(m.get(key), f"vessel '{name}' {key} (metres)", positive=True)
                        for key in keys if key in m}
                if all(v is not INVALID for v in vals.values()) and len(vals) == len(keys):
                    vessels[name] = vals
        cam = r.mapping(top.get("wrist_camera"), "wrist_camera",
                        ("model", "tool_frame", "mount", "view_distance", "view_elevation"),
                        required=("mount", "view_distance", "view_elevation"))
        mount: np.ndarray | _Invalid = INVALID
        distance: float | _Invalid = INVALID
        elevation: float | _Invalid = INVALID
        if cam is not INVALID:
            for key in ("model", "tool_frame"):
                if key in cam:
                    r.string(cam.get(key), f"wrist_camera {key}")
            tool_frame = cam.get("tool_frame")
            if isinstance(tool_frame, YScalar) and tool_frame.value != "panda_hand_tcp":
                self.problems.add(tool_frame, "wrist_camera tool_frame must be panda_hand_tcp, the "
                                  "tool frame the demonstrations are recorded in")
            mount = self.pose(cam.get("mount"), "wrist_camera mount", cam.mark)
            distance = r.quantity(cam.get("view_distance"), "wrist_camera view_distance", "length", positive=True)
            elevation = r.quantity(cam.get("view_elevation"), "wrist_camera view_elevation", "angle")
        demos: dict[str, dict[str, str]] = {}
        dnode = r.mapping(top.get("demonstrations"), "demonstrations", SKILLS, required=SKILLS)
        if dnode is not INVALID:
            for skill in SKILLS:
                names = _SKILL_OBJECTS[skill]
                m = r.mapping(dnode.get(skill), f"demonstrations of {skill}", names, required=names)
                if m is INVALID:
                    continue
                entry = {}
                for name in names:
                    scene_name = r.name(m.get(name), f"{skill}'s object {name}")
                    if scene_name is INVALID:
                        continue
                    if scene_name not in objects:
                        self.problems.add(m.where(name), f"{skill}'s object {name}: no object '{scene_name}' in "
                                          f"objects; known: {', '.join(sorted(objects))}")
                        continue
                    entry[name] = scene_name
                demos[skill] = entry
        if len(self.problems) > before or mount is INVALID or distance is INVALID or elevation is INVALID:
            return None
        return DemoScene(self.path, objects, bench, vessels, mount, distance, elevation, demos)


# ----------------------------------------------------------------------------------------------------------
# Designed paths


@dataclass
class Waypoint:
    """A pose the hand moves to by a constant-screw motion, then dwells ``hold_s`` (s, nominal) and sets the
    gripper to ``gripper`` (opening, m). ``label`` names it for tests and messages."""

    pose: np.ndarray
    gripper: float
    hold_s: float = 0.3
    label: str = ""


@dataclass
class Script:
    """One skill's designed demonstration: starts at ``start`` (tool pose) with the gripper at
    ``gripper_start`` and visits ``waypoints`` in order. ``objects`` are the skill's object poses (by the
    skill's object names); ``settings`` are learning overrides for demonstration.yaml; ``features`` holds
    what tests check (e.g. the pour's lip point in the tool frame)."""

    skill: str
    description: str
    objects: dict[str, np.ndarray]
    start: np.ndarray
    gripper_start: float
    waypoints: list[Waypoint]
    settings: dict[str, float] = field(default_factory=dict)
    features: dict = field(default_factory=dict)

    def index(self, label: str) -> int:
        return [w.label for w in self.waypoints].index(label)


_TOP_DOWN = np.diag([1.0, -1.0, -1.0])  # tool z down, tool x along the object's x


def top_down(obj: np.ndarray, height: float) -> np.ndarray:
    """Tool pose of a top-down grasp ``height`` (m) above ``obj``'s origin along its z axis."""
    return transform(obj[:3, :3] @ _TOP_DOWN, obj[:3, 3] + height * obj[:3, 2])


def shifted(G: np.ndarray, d) -> np.ndarray:
    """``G`` translated by ``d`` (m, base frame)."""
    out = np.array(G, dtype=float)
    out[:3, 3] += np.asarray(d, dtype=float)
    return out


def rotation_about_line(point, axis, angle: float) -> np.ndarray:
    """The rigid motion turning ``angle`` rad about the line through ``point`` along ``axis``."""
    R = rotation_about(np.asarray(axis, dtype=float), angle)
    c = np.asarray(point, dtype=float)
    return transform(R, c - R @ c)


def design(skill: str, scene: DemoScene, robot: Panda | None = None) -> Script:
    """The hand-designed path of ``skill`` in ``scene`` (a ``Script``)."""
    if skill not in SKILLS:
        raise ValueError(f"unknown skill {skill!r}; known: {', '.join(SKILLS)}")
    robot = robot or Panda()
    ready = robot.fk(robot.q_ready)
    return _DESIGNS[skill](scene, ready, skill)


def _lifted_vial(scene: DemoScene) -> np.ndarray:
    """Where the pick demonstration ends: the vial lifted out of the rack."""
    vial = scene.objects[scene.demonstrations["pick"]["vial"]]
    return top_down(vial, scene.vessel("vial", "grasp_height") + 0.10)


def _pick(scene, ready, skill):
    vial = scene.skill_objects(skill)["vial"]
    g = scene.vessel("vial", "grasp_height")
    wps = [Waypoint(top_down(vial, g + 0.09), OPEN, 0.5, "above"),
           Waypoint(top_down(vial, g), scene.vessel("vial", "diameter"), 0.3, "grasp"),
           Waypoint(top_down(vial, g + 0.10), scene.vessel("vial", "diameter"), 0.4, "lifted")]
    return Script(skill, DESCRIPTIONS[skill], scene.skill_objects(skill), ready, OPEN, wps)


def _place(scene, ready, skill):
    stand = scene.skill_objects(skill)["vial_stand"]
    g, held = scene.vessel("vial", "grasp_height"), scene.vessel("vial", "diameter")
    wps = [Waypoint(top_down(stand, g + 0.09), held, 0.5, "above"),
           Waypoint(top_down(stand, g + 0.002), OPEN, 0.3, "release"),
           Waypoint(top_down(stand, g + 0.10), OPEN, 0.4, "retreat")]
    return Script(skill, DESCRIPTIONS[skill], scene.skill_objects(skill), _lifted_vial(scene), held, wps)


OUTLET_ABOVE_TOOL = 0.05  # m: the spout's outlet above the tool point (3 cm above a held vial's mouth)


def _predispense(scene, ready, skill):
    spout = scene.skill_objects(skill)["dispenser"]
    held = scene.vessel("vial", "diameter")
    wps = [Waypoint(top_down(spout, -OUTLET_ABOVE_TOOL - 0.08), held, 0.4, "below"),
           Waypoint(top_down(spout, -OUTLET_ABOVE_TOOL), held, 0.8, "at_outlet")]
    return Script(skill, DESCRIPTIONS[skill], scene.skill_objects(skill), _lifted_vial(scene), held, wps)


def _postdispense(scene, ready, skill):
    spout = scene.skill_objects(skill)["dispenser"]
    held = scene.vessel("vial", "diameter")
    at = top_down(spout, -OUTLET_ABOVE_TOOL)
    lowered = top_down(spout, -OUTLET_ABOVE_TOOL - 0.05)
    backed = shifted(lowered, -0.06 * spout[:3, 0])
    # Clear of the spout the hand turns upwards and away: a sharp corner, so "backed" is a segment end
    # well inside the spout's region of interest.
    away = shifted(backed, -0.06 * spout[:3, 0] + 0.12 * spout[:3, 2])
    wps = [Waypoint(lowered, held, 0.3, "lowered"), Waypoint(backed, held, 0.3, "backed"),
           Waypoint(away, held, 0.3, "away")]
    return Script(skill, DESCRIPTIONS[skill], scene.skill_objects(skill), at, held, wps)


POUR_TILT = math.radians(100.0)
POUR_DIRECTION = math.radians(-90.0)  # the lip's direction in the flask's frame, about its z axis
LIP_ABOVE_MOUTH = 0.10  # m


def _pour(scene, ready, skill):
    flask = scene.skill_objects(skill)["flask"]
    beaker = scene.objects["beaker"]
    d, h, g = (scene.vessel("beaker", k) for k in ("diameter", "height", "grasp_height"))
    lip_in_tool = np.array([d / 2, 0.0, -(h - g)])  # the lip on the tool's +x side, above the tool point
    held = d
    start = top_down(beaker, g + 0.10)
    R = flask[:3, :3] @ rotation_about(np.array([0.0, 0.0, 1.0]), POUR_DIRECTION) @ _TOP_DOWN
    lip = flask[:3, 3] + LIP_ABOVE_MOUTH * flask[:3, 2]
    pour_start = transform(R, lip - R @ lip_in_tool)
    # Tilting the beaker's mouth towards its lip is a turn about -y of the tool, through the lip.
    axis = -R[:, 1]
    tilted = rotation_about_line(lip, axis, POUR_TILT) @ pour_start
    over = shifted(pour_start, 0.06 * flask[:3, 2])
    withdrawn = shifted(pour_start, 0.05 * flask[:3, 2] + 0.05 * R[:, 0])
    wps = [Waypoint(over, held, 0.4, "over_flask"),
           Waypoint(pour_start, held, 0.5, "pour_start"),
           Waypoint(tilted, held, 3.0, "tilted"),
           Waypoint(pour_start.copy(), held, 0.4, "tilted_back"),
           Waypoint(withdrawn, held, 0.3, "withdrawn")]
    return Script(skill, DESCRIPTIONS[skill], scene.skill_objects(skill), start, held, wps,
                  features={"lip_in_tool": lip_in_tool, "lip": lip, "tilt_axis": axis, "tilt": POUR_TILT})


STIRRER_TURN = {"stirrer": math.radians(90.0), "stirrer_magnetite": math.radians(150.0)}


def _stirrer(scene, ready, skill):
    knob = scene.skill_objects(skill)["stir_plate"]
    depth, held = scene.vessel("knob", "grasp_depth"), scene.vessel("knob", "diameter")
    z = knob[:3, 2]
    grasp = transform(knob[:3, :3] @ _TOP_DOWN, knob[:3, 3] - depth * z)  # tool z along -z, into the knob
    approach = shifted(grasp, 0.08 * z)
    angle = STIRRER_TURN[skill]
    # Clockwise as the chemist sees the knob from above, i.e. a negative turn about z.
    turned = rotation_about_line(knob[:3, 3], z, -angle) @ grasp
    retreat = shifted(turned, 0.08 * z)
    wps = [Waypoint(approach, OPEN, 0.5, "approach"), Waypoint(grasp, held, 0.3, "grasp"),
           Waypoint(turned, OPEN, 0.3, "turned"), Waypoint(retreat, OPEN, 0.3, "retreat")]
    return Script(skill, DESCRIPTIONS[skill], scene.skill_objects(skill), ready, OPEN, wps,
                  features={"knob_point": knob[:3, 3].copy(), "knob_axis": z.copy(), "turn": -angle})


def view_pose(vial: np.ndarray, scene: DemoScene) -> np.ndarray:
    """The tool pose that puts the vial's middle ``view_distance`` along the wrist camera's optical axis,
    the camera looking down by ``view_elevation`` from the vial's -x side."""
    centre = vial[:3, 3] + 0.5 * scene.vessel("vial", "height") * vial[:3, 2]
    e = scene.view_elevation
    d = vial[:3, :3] @ np.array([math.cos(e), 0.0, -math.sin(e)])
    down = -vial[:3, 2] - float(-vial[:3, 2] @ d) * d
    y = down / np.linalg.norm(down)
    R_cam = np.column_stack([np.cross(y, d), y, d])
    camera = transform(R_cam, centre - scene.view_distance * d)
    return camera @ transform_inverse(scene.camera_mount)


def _view(scene, ready, skill):
    vial = scene.skill_objects(skill)["vial"]
    lid_at = scene.objects["lid_regrasp"]
    held = scene.vessel("lid", "diameter")
    start = top_down(lid_at, scene.vessel("lid", "grasp_height") + 0.10)
    G = view_pose(vial, scene)
    d = G[:3, 2]
    pre = shifted(G, -0.04 * d + 0.03 * np.array([0.0, 0.0, 1.0]))
    wps = [Waypoint(pre, held, 0.2, "pre_view"), Waypoint(G, held, 2.5, "view")]
    return Script(skill, DESCRIPTIONS[skill], scene.skill_objects(skill), start, held, wps,
                  settings={"radius": 0.25},
                  features={"camera_mount": scene.camera_mount.copy(),
                            "vial_centre": vial[:3, 3] + 0.5 * scene.vessel("vial", "height") * vial[:3, 2]})


_DESIGNS = {"pick": _pick, "place": _place, "pour": _pour, "predispense": _predispense,
            "postdispense": _postdispense, "stirrer": _stirrer, "stirrer_magnetite": _stirrer, "view": _view}


# ----------------------------------------------------------------------------------------------------------
# Human timing and tremor


@dataclass
class _Phase:
    """A stretch of the timeline: the hand moves from ``G0`` to ``G1`` along their screw for progress
    ``s0..s1`` (``moving``), or holds ``G0`` while the gripper goes ``grip0 -> grip1``."""

    t0: float
    duration: float
    G0: np.ndarray
    G1: np.ndarray
    s0: float = 0.0
    s1: float = 1.0
    moving: bool = True
    grip0: float = OPEN
    grip1: float = OPEN
    warp: np.ndarray | None = None


def _min_jerk(x):
    return x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)


def _warped(tau, a):
    """Monotone time warp ``tau + sum a_k sin(k pi tau) / (k pi)`` (``sum |a_k| < 1``): uneven speed."""
    out = np.array(tau, dtype=float)
    for k, ak in enumerate(a, start=1):
        out = out + ak * np.sin(k * math.pi * tau) / (k * math.pi)
    return np.clip(out, 0.0, 1.0)


def _motion_duration(G0, G1, rng, speed_m=0.09, speed_rad=0.45):
    """A human's duration (s) for a motion: distance at ~9 cm/s and ~26 deg/s, times a random factor."""
    dp = float(np.linalg.norm(G1[:3, 3] - G0[:3, 3]))
    dR = G0[:3, :3].T @ G1[:3, :3]
    angle = math.acos(max(-1.0, min(1.0, 0.5 * (np.trace(dR) - 1.0))))
    return max(0.8, dp / speed_m + angle / speed_rad) * rng.uniform(0.8, 1.3)


def _timeline(script: Script, rng) -> tuple[list[_Phase], dict[str, tuple[float, float]], list[tuple[float, float]]]:
    """Phases of the demonstration, each waypoint's (arrival, departure) time, and the pauses (start, end)."""
    phases: list[_Phase] = []
    t = rng.uniform(0.4, 0.8)  # the chemist takes hold of the arm
    phases.append(_Phase(0.0, t, script.start, script.start, moving=False,
                         grip0=script.gripper_start, grip1=script.gripper_start))
    G, grip = script.start, script.gripper_start
    moves = []
    for w in script.waypoints:
        d = _motion_duration(G, w.pose, rng)
        a = rng.uniform(-1.0, 1.0, size=3)
        a *= rng.uniform(0.2, 0.6) / np.abs(a).sum()
        moves.append(len(phases))
        phases.append(_Phase(t, d, G, w.pose, warp=a))
        t += d
        hold = w.hold_s * rng.uniform(0.7, 1.3) + rng.uniform(0.05, 0.25)
        phases.append(_Phase(t, hold, w.pose, w.pose, moving=False, grip0=grip, grip1=grip))
        t += hold
        if abs(w.gripper - grip) > 1e-9:
            close = rng.uniform(0.7, 1.0)
            phases.append(_Phase(t, close, w.pose, w.pose, moving=False, grip0=grip, grip1=w.gripper))
            t += close
            settle = rng.uniform(0.2, 0.5)
            phases.append(_Phase(t, settle, w.pose, w.pose, moving=False, grip0=w.gripper, grip1=w.gripper))
            t += settle
        G, grip = w.pose, w.gripper
    # One or two pauses, each stopping the hand part-way along a motion of more than 1.5 s.
    long_moves = [i for i in moves if phases[i].duration > 1.5] or moves
    chosen = rng.choice(long_moves, size=min(len(long_moves), int(rng.integers(1, 3))), replace=False)
    for i in sorted(chosen, reverse=True):
        p = phases[i]
        f = rng.uniform(0.3, 0.7)
        pause = rng.uniform(0.5, 2.0)
        G_mid = sclerp(p.G0, p.G1, f)
        first = _Phase(p.t0, p.duration * f ** 0.8, p.G0, p.G1, 0.0, f, warp=p.warp * 0.5)
        still = _Phase(0.0, pause, G_mid, G_mid, moving=False, grip0=grip, grip1=grip)
        second = _Phase(0.0, p.duration * (1 - f) ** 0.8, p.G0, p.G1, f, 1.0, warp=-p.warp * 0.5)
        phases[i:i + 1] = [first, still, second]
    # Re-time every phase from the start (pauses lengthen the timeline) and carry gripper states over.
    t = 0.0
    grip = script.gripper_start
    pause_spans = []
    for p in phases:
        if p.moving:
            p.grip0 = p.grip1 = grip
        elif p.grip0 != p.grip1:
            grip = p.grip1
        else:
            p.grip0 = p.grip1 = grip
        p.t0 = t
        t += p.duration
    # Waypoint times and pause spans from the final timeline.
    times = {}
    wp_iter = iter(script.waypoints)
    current = None
    for k, p in enumerate(phases):
        if p.moving and p.s1 == 1.0:
            current = next(wp_iter)
            times[current.label] = [p.t0 + p.duration, p.t0 + p.duration]
        elif not p.moving and current is not None and p.G0 is current.pose:
            times[current.label][1] = p.t0 + p.duration
        if p.moving and p.s1 < 1.0:
            pause_spans.append((phases[k + 1].t0, phases[k + 1].t0 + phases[k + 1].duration))
    return phases, {k: (v[0], v[1]) for k, v in times.items()}, pause_spans


def _sample(phases: list[_Phase], times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The designed (noise-free) tool poses ``(n, 4, 4)`` and gripper openings ``(n,)`` at ``times``."""
    poses = np.empty((len(times), 4, 4))
    grip = np.empty(len(times))
    starts = np.array([p.t0 for p in phases])
    which = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, len(phases) - 1)
    for k, p in enumerate(phases):
        idx = np.nonzero(which == k)[0]
        if not len(idx):
            continue
        tau = np.clip((times[idx] - p.t0) / p.duration, 0.0, 1.0)
        if p.moving:
            s = p.s0 + (p.s1 - p.s0) * _min_jerk(_warped(tau, p.warp))
            poses[idx] = sclerp(p.G0, p.G1, s)
            grip[idx] = p.grip0
        else:
            poses[idx] = p.G0
            grip[idx] = p.grip0 + (p.grip1 - p.grip0) * _min_jerk(tau)
    return poses, grip


def tremor(rng, n: int, rate_hz: float, rms_m: float = 1e-3, rms_rad: float = 5e-3,
           band_hz: tuple[float, float] = (0.3, 8.0)) -> np.ndarray:
    """Band-limited hand tremor ``(n, 6)``: position offsets (m, base frame) then small rotations (rad, tool
    frame). White noise filtered to ``band_hz`` and scaled so the 3-D position offset has RMS ``rms_m`` and
    the rotation angle RMS ``rms_rad``."""
    white = rng.standard_normal((n, 6))
    spectrum = np.fft.rfft(white, axis=0)
    f = np.fft.rfftfreq(n, 1.0 / rate_hz)
    lo, hi = band_hz
    gain = ((f >= lo) & (f <= hi)).astype(float)
    # Soft edges (no ringing from a brick-wall filter).
    gain = np.convolve(gain, np.hanning(9) / np.hanning(9).sum(), mode="same")
    noise = np.fft.irfft(spectrum * gain[:, None], n=n, axis=0)
    noise -= noise.mean(axis=0)
    pos, rot = noise[:, :3], noise[:, 3:]
    pos *= rms_m / max(np.sqrt(np.mean(np.sum(pos ** 2, axis=1))), 1e-300)
    rot *= rms_rad / max(np.sqrt(np.mean(np.sum(rot ** 2, axis=1))), 1e-300)
    return np.hstack([pos, rot])


def _with_tremor(poses: np.ndarray, shake: np.ndarray) -> np.ndarray:
    out = poses.copy()
    twist = np.zeros_like(shake)
    twist[:, 3:] = shake[:, 3:]
    out[:, :3, :3] = poses[:, :3, :3] @ se3_exp(twist)[:, :3, :3]
    out[:, :3, 3] += shake[:, :3]
    return out


# ----------------------------------------------------------------------------------------------------------
# Tracking with the Panda


class TrackingError(RuntimeError):
    """The Panda could not follow a designed path (out of reach, a joint limit, a singularity)."""


def _solve_ik(robot: Panda, G: np.ndarray, q_seed: np.ndarray, iterations: int = 100) -> np.ndarray:
    """A natural arm posture for the tool pose ``G``: the screw motion there from ``q_seed`` (the arm was
    led there from its ready pose), refined by damped-least-squares steps."""
    plan = plan_screw_motion(robot, q_seed, G)
    if not plan.success:
        raise TrackingError(f"the start pose at {np.round(G[:3, 3], 3).tolist()} cannot be reached from the "
                            f"ready pose: {plan.message}")
    target = pin.SE3(G)
    q = plan.q_end.copy()
    for _ in range(iterations):
        M, J = robot.fk_and_body_jacobian(q)
        e = pin.log6(M.actInv(target)).vector
        if np.linalg.norm(e[:3]) < 1e-7 and np.linalg.norm(e[3:]) < 1e-7:
            return q
        step = _dls(J, e, q, q, robot, null_gain=0.0)
        q = np.clip(q + step, robot.q_min + 1e-4, robot.q_max - 1e-4)
    raise TrackingError(f"no inverse kinematics for the start pose at {np.round(G[:3, 3], 3).tolist()}")


def _dls(J, e, q, q_rest, robot, null_gain, damping=1e-3):
    JJt = J @ J.T + damping ** 2 * np.eye(6)
    Jp = J.T @ np.linalg.inv(JJt)
    mid = 0.5 * (robot.q_min + robot.q_max)
    half = 0.5 * (robot.q_max - robot.q_min)
    # Posture: towards the rest posture, and firmly away from the outer 15% of each joint's range.
    u = (q - mid) / half
    z = null_gain * (q_rest - q) - 0.05 * np.where(np.abs(u) > 0.85, (u - np.sign(u) * 0.85) * half, 0.0)
    return Jp @ e + (np.eye(len(q)) - Jp @ J) @ z


def track(robot: Panda, targets: np.ndarray, q0: np.ndarray, tol_m: float = 2e-4,
          tol_rad: float = 2e-3) -> tuple[np.ndarray, float]:
    """Follow the tool poses ``targets`` (n, 4, 4) from ``q0`` (an IK solution of ``targets[0]``) with up to
    four DLS steps per sample. Returns the joints (n, 7) and the largest remaining position error (m);
    raises ``TrackingError`` where the error stays above ``tol_m`` / ``tol_rad``."""
    q = np.array(q0, dtype=float)
    joints = np.empty((len(targets), 7))
    worst = 0.0
    q_rest = q.copy()
    for k, G in enumerate(targets):
        target = pin.SE3(G)
        for it in range(4):
            M, J = robot.fk_and_body_jacobian(q)
            e = pin.log6(M.actInv(target)).vector
            ep, er = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
            if ep < 2e-6 and er < 2e-5:
                break
            q = np.clip(q + _dls(J, e, q, q_rest, robot, null_gain=0.002 if it == 0 else 0.0),
                        robot.q_min + 1e-4, robot.q_max - 1e-4)
        M = robot.fk_se3(q)
        err = M.actInv(target)
        ep, er = float(np.linalg.norm(err.translation)), float(np.linalg.norm(pin.log3(err.rotation)))
        if ep > tol_m or er > tol_rad:
            lim = np.minimum(q - robot.q_min, robot.q_max - q)
            j = int(np.argmin(lim))
            raise TrackingError(
                f"the arm cannot follow the path at sample {k} (tool at {np.round(G[:3, 3], 3).tolist()}): "
                f"error {ep * 1000:.2f} mm / {er:.4f} rad; closest joint limit {robot.joint_names[j]} "
                f"({lim[j]:.3f} rad away), manipulability {robot.manipulability(q):.2e}")
        worst = max(worst, ep)
        joints[k] = q
    return joints, worst


# ----------------------------------------------------------------------------------------------------------
# Recordings


@dataclass
class Recording:
    """A synthetic kinesthetic recording of one skill.

    ``times`` (s) at ``rate_hz``; ``joints`` (n, 7) rad; ``gripper`` (n,) opening in m; ``designed`` the
    noise-free designed tool path at the sample times (n, 4, 4); ``targets`` the trembling path the arm was
    led along; ``waypoint_times`` each waypoint's (arrival, departure) in s; ``pauses`` (start, end) in s.
    """

    script: Script
    seed: int
    rate_hz: float
    times: np.ndarray
    joints: np.ndarray
    gripper: np.ndarray
    designed: np.ndarray
    targets: np.ndarray
    waypoint_times: dict[str, tuple[float, float]]
    pauses: list[tuple[float, float]]
    max_tracking_error_m: float

    @property
    def skill(self) -> str:
        return self.script.skill

    def during(self, t0: float, t1: float) -> np.ndarray:
        """Indices of the samples with ``t0 <= time <= t1``."""
        return np.nonzero((self.times >= t0) & (self.times <= t1))[0]


def _skill_rng(seed: int, skill: str):
    return np.random.default_rng([int(seed), SKILLS.index(skill)])


def record(skill: str, scene: DemoScene | None = None, seed: int = 0, rate_hz: float = RATE_HZ,
           robot: Panda | None = None, tremor_m: float = 1e-3, tremor_rad: float = 5e-3) -> Recording:
    """Make the human-like kinesthetic recording of ``skill`` (deterministic for ``seed``)."""
    if not 100.0 <= rate_hz <= 1000.0:
        raise ValueError(f"rate_hz must be within 100..1000 Hz, got {rate_hz}")
    robot = robot or Panda()
    scene = scene or load_demo_scene()
    script = design(skill, scene, robot)
    rng = _skill_rng(seed, skill)
    phases, wp_times, pauses = _timeline(script, rng)
    total = phases[-1].t0 + phases[-1].duration
    n = int(math.floor(total * rate_hz)) + 1
    times = np.arange(n) / rate_hz
    designed, gripper = _sample(phases, times)
    targets = _with_tremor(designed, tremor(rng, n, rate_hz, tremor_m, tremor_rad))
    q0 = _solve_ik(robot, targets[0], robot.q_ready)
    try:
        joints, worst = track(robot, targets, q0)
    except TrackingError as e:
        raise TrackingError(f"{skill}: {e}") from None
    return Recording(script, seed, rate_hz, times, joints, gripper, designed, targets, wp_times, pauses, worst)


def _pose_yaml(G: np.ndarray) -> str:
    """An object pose for demonstration.yaml: position + yaw when it is a pure turn about z, else a matrix."""
    R, p = G[:3, :3], G[:3, 3]
    pos = "[" + ", ".join(f"{v:.6f}" for v in p) + "]"
    if abs(R[2, 2] - 1.0) < 1e-12:
        yaw = math.degrees(math.atan2(R[1, 0], R[0, 0]))
        return f"{{position: {pos}, yaw: {yaw:.6f} deg}}"
    rows = ", ".join("[" + ", ".join(f"{v:.9f}" for v in row) + "]" for row in G)
    return f"{{matrix: [{rows}]}}"


def write_demonstration(rec: Recording, folder: str, command: str | None = None) -> None:
    """Write ``demonstration.csv`` and ``demonstration.yaml`` of ``rec`` into ``folder`` (created)."""
    os.makedirs(folder, exist_ok=True)
    data = np.column_stack([rec.times, rec.joints, rec.gripper])
    header = "time_s,q1,q2,q3,q4,q5,q6,q7,gripper"
    np.savetxt(os.path.join(folder, "demonstration.csv"), data, delimiter=",", header=header, comments="",
               fmt=["%.3f"] + ["%.6f"] * 7 + ["%.4f"])
    s = rec.script
    tremor_mm = 1000 * np.sqrt(np.mean(np.sum((rec.targets[:, :3, 3] - rec.designed[:, :3, 3]) ** 2, axis=1)))
    command = command or f"python -m bt_lab.learning.synthetic {s.skill} --seed {rec.seed}"
    lines = [
        "# Synthetic kinesthetic demonstration (bt_lab.learning.synthetic); do not edit by hand: regenerate.",
        f"# Scene: devices/demo_scene.yaml. {len(rec.times)} samples, {rec.times[-1]:.2f} s, "
        f"tremor {tremor_mm:.2f} mm RMS, "
        f"pauses at " + ", ".join(f"{a:.2f}-{b:.2f} s" for a, b in rec.pauses) + ".",
        f"skill: {s.skill}",
        f"description: {json.dumps(s.description)}",
        "robot: panda",
        "tcp: panda_hand_tcp",
        f"rate_hz: {rec.rate_hz:g}",
        "objects:",
    ]
    lines += [f"  {name}: {_pose_yaml(G)}" for name, G in s.objects.items()]
    if s.settings:
        lines.append("settings: {" + ", ".join(f"{k}: {v:g}" for k, v in s.settings.items()) + "}")
    lines.append(f"generated_by: {json.dumps(command)}")
    with open(os.path.join(folder, "demonstration.yaml"), "w", encoding="utf-8") as f:
        f.write("\n".join(lines) + "\n")


def generate(skills=SKILLS, out: str = "skills", seed: int = 0, scene_path: str = DEFAULT_SCENE,
             learn: bool = True, log=print) -> list[Recording]:
    """Regenerate ``out/<skill>/`` for each skill; learn ``skill.json`` too when ``learn`` and the learning
    code is importable."""
    robot = Panda()
    scene = load_demo_scene(scene_path)
    learner: type[Skill] | None = None
    if learn:
        try:
            from bt_lab.learning import Skill
            learner = Skill
        except ImportError:
            log("learning code not importable: writing demonstrations only (no skill.json)")
    recordings = []
    for skill in skills:
        rec = record(skill, scene, seed=seed, robot=robot)
        folder = os.path.join(out, skill)
        write_demonstration(rec, folder)
        msg = (f"{skill}: {len(rec.times)} samples at {rec.rate_hz:g} Hz, {rec.times[-1]:.1f} s, "
               f"{len(rec.pauses)} pause(s), tracking error <= {rec.max_tracking_error_m * 1000:.3f} mm")
        if learner is not None:
            learned = learner.from_demonstration(folder, robot=robot)
            learned.save(os.path.join(folder, "skill.json"))
            counts = ", ".join(f"{k}: {len(v)}" for k, v in learned.guiding_poses.items())
            msg += f"; learned {len(learned.segment_ends)} segments, guiding poses {counts}"
        log(msg)
        recordings.append(rec)
    return recordings


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m bt_lab.learning.synthetic",
        description="Regenerate the synthetic kinesthetic demonstrations of the skill library.")
    parser.add_argument("skills", nargs="*", metavar="SKILL", help=f"skills to make (default: all of "
                        f"{', '.join(SKILLS)})")
    parser.add_argument("--out", default="skills", help="the skill library folder (default: skills)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    parser.add_argument("--scene", default=DEFAULT_SCENE, help="the demonstration scene file")
    parser.add_argument("--no-learn", action="store_true", help="write the demonstrations only")
    args = parser.parse_args(argv)
    unknown = [s for s in args.skills if s not in SKILLS]
    if unknown:
        print(f"unknown skill(s): {', '.join(unknown)}; known: {', '.join(SKILLS)}", file=sys.stderr)
        return 2
    try:
        generate(args.skills or SKILLS, args.out, args.seed, args.scene, learn=not args.no_learn)
    except ConfigError as e:
        print(e, file=sys.stderr)
        return 2
    except TrackingError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
