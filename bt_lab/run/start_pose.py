"""Bringing a real arm to the lab's start joints before a run, with a checked joint motion.

A real arm (or franky-sim, which starts at q = (0, 0, 0, -1.57, 0, 1.57, 0.785)) stands wherever it was
left. Pre-flight plans every motion from the start joints (the Panda's ready pose), so before the run the
arm goes there along a straight line in joint space, timed by the same ``Trajectory`` as every motion,
after checking that the line keeps within the joint ranges of the robot model and is clear of the lab's
labware, the bench and the arm itself (``start_move_guard``). It runs after the pre-flight, so a protocol
that is refused never moves the arm. An arm farther than
``max_rad`` (any joint) from the start joints is not moved: the run refuses, saying how far and which
joint, for the operator to bring it nearer by hand (a long joint move could sweep through the bench).
"""

from __future__ import annotations

import time

import numpy as np

from bt_lab.robot.backends.base import RobotError, check_joint_path

__all__ = ["StartPoseError", "bring_to_start", "start_move_guard"]


class StartPoseError(RuntimeError):
    """The arm cannot be brought to the start joints."""


def start_move_guard(lab, panda, checker=None):
    """``guard(path, width_m)``: None when the straight joint move ``path`` (N, 7), the gripper ``width_m``
    open, is clear of the lab's labware, the bench and the arm itself, else what it would hit (the
    geometry pre-flight's checker, ``bt_lab.robot.collision``; the hand holds nothing)."""
    from bt_lab.robot.collision import CollisionChecker, Scene

    state = {"checker": checker}

    def guard(path, width_m: float) -> str | None:
        if state["checker"] is None:
            state["checker"] = CollisionChecker(panda, camera=lab.camera is not None)
        path = np.asarray(path, dtype=float)
        times = np.linspace(0.0, 1.0, len(path))  # the times are not reported: where along the move is
        g = state["checker"].check(path, Scene.of_lab(lab, float(width_m)), times=times)
        if g.ok:
            return None
        c = g.first
        return f"{c.body_a} would hit {c.body_b} {c.time_s * 100:.0f} % of the way, {c.depth_m * 1e3:.1f} mm deep"

    return guard


def bring_to_start(robot_backend, q_start, *, max_rad: float = 1.6, tol_rad: float = 1e-3,
                   step_rad: float = 0.05, timeout_s: float = 120.0, sleep=time.sleep, guard=None) -> bool:
    """Move ``robot_backend`` to ``q_start`` (rad) unless it is within ``tol_rad`` already; True if it moved.

    Blocks until the motion ends (before any tree ticks). Raises ``StartPoseError`` when the arm is farther
    than ``max_rad``, when the straight line leaves the joint ranges, when ``guard(path, gripper width)``
    (``start_move_guard``) finds a collision on it, or when the motion fails; the arm is not moved then.
    """
    q_now = np.asarray(robot_backend.q(), dtype=float)
    q_start = np.asarray(q_start, dtype=float)
    gap = np.abs(q_start - q_now)
    if gap.max() <= tol_rad:
        return False
    names = robot_backend.robot.joint_names
    j = int(np.argmax(gap))
    if gap.max() > max_rad:
        raise StartPoseError(
            f"the arm stands {gap[j]:.3f} rad from the start joints at {names[j]} (more than {max_rad} rad): "
            f"bring it nearer the ready pose {np.round(q_start, 3).tolist()} by hand, then run again")
    n = max(2, int(np.ceil(gap.max() / step_rad)) + 1)
    path = np.linspace(q_now, q_start, n)
    try:
        check_joint_path(robot_backend.robot, path, q_now, model=getattr(robot_backend, "model", None))
        hit = guard(path, robot_backend.gripper_width()) if guard is not None else None
        if hit is not None:
            raise StartPoseError(f"the move to the start joints {np.round(q_start, 3).tolist()} would collide: "
                                 f"{hit}; bring the arm nearer them by hand, then run again")
        robot_backend.start(path)
    except RobotError as exc:
        raise StartPoseError(f"cannot move the arm to the start joints: {exc}") from None
    deadline = time.monotonic() + timeout_s
    while True:
        status = robot_backend.poll()
        if not status.running:
            break
        if time.monotonic() > deadline:
            robot_backend.stop()
            raise StartPoseError(f"the move to the start joints took more than {timeout_s:g} s")
        sleep(0.01)
    if not status.done:
        raise StartPoseError(f"the move to the start joints failed: {status.reason}")
    return True
