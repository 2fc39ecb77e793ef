"""What the real arms' adapters (``franky``, ``panda_python``) share: the vendor import and connection
with errors that say what to do, and ``RealRobot`` (path checks, the trajectory, the pieces between
gripper stops, the listener queue filled by a vendor's thread and emptied in the caller's)."""

from __future__ import annotations

import importlib
import threading

import numpy as np

from ...clock import Clock
from ..limits import robot_model
from ..panda import Panda
from ..timelaw import MIN_SPEED_SCALE, Trajectory, TrajectoryError, trajectory
from .base import MotionState, MotionStatus, RobotBackend, RobotError, check_joint_path, motion_parts

__all__ = ["RealRobot", "connect", "import_vendor"]


def import_vendor(module: str, package: str, robot: str):
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise RobotError(
            f"the {robot} backend needs the '{package}' package (import {module!r} failed: {exc}); "
            f"install it with `pip install {package}` on the computer wired to the robot"
        ) from None


def connect(host: str | None, make, library: str):
    """``make()`` (the vendor's robot or gripper for ``host``), a refused or failed connection turned into a
    ``RobotError`` that says where and what to check (franky-sim on a loopback address, else the arm)."""
    try:
        return make()
    except Exception as exc:  # noqa: BLE001 - the vendor's exception types differ between versions
        if str(host).startswith("127.") or host == "localhost":
            hint = (f"nothing answers there: start franky-sim first (`franky-sim -s mujoco --hostname {host}` in "
                    f"another terminal) and wait until it listens")
        else:
            hint = ("check that the arm is switched on and unlocked, that FCI is enabled in Desk, and that this "
                    "computer reaches it (robot.host in the lab file)")
        raise RobotError(f"cannot connect to the arm at {host} through {library} ({type(exc).__name__}: {exc}); "
                         f"{hint}") from None


class RealRobot(RobotBackend):
    """What the two vendor adapters share: path checks, the trajectory, the event schedule, listener queue."""

    poll_interval_s = 0.05

    @classmethod
    def make(cls, robot: Panda, clock: Clock | None, host: str | None, **options) -> RobotBackend:
        return cls(host, robot, clock, **options)

    def __init__(self, host: str | None, robot: Panda | None, clock: Clock | None, speed_scale: float,
                 gripper_speed: float, grasp_force: float, max_row_step_rad: float, model: str = "panda",
                 tool_speed: float = 0.25):
        super().__init__(clock)
        if not host:
            raise RobotError("a real robot needs its FCI host name or IP address (lab file: robot.host)")
        self.host = host
        self.robot = robot if robot is not None else Panda()
        if not MIN_SPEED_SCALE <= speed_scale <= 1.0:
            raise RobotError(f"speed_scale must be in [{MIN_SPEED_SCALE:g}, 1], got {speed_scale:g}")
        try:
            self.model = robot_model(model)
        except ValueError as exc:
            raise RobotError(str(exc)) from None
        self.speed_scale = float(speed_scale)
        self.tool_speed = float(tool_speed)
        self.gripper_speed = float(gripper_speed)
        self.grasp_force = float(grasp_force)
        self.max_row_step_rad = max_row_step_rad
        self._lock = threading.Lock()
        self._status = MotionStatus(MotionState.IDLE)
        self._pending_gripper: list[tuple[str, np.ndarray, float]] = []

    def _prepare(self, plan_or_joint_path, events) -> tuple[Trajectory, list[tuple[int, str]]]:
        if self._status.running:
            raise RobotError("the arm is already moving; stop() it or wait for poll() to say DONE")
        path, events = motion_parts(plan_or_joint_path, events)
        path = check_joint_path(self.robot, path, self.q(), self.max_row_step_rad, model=self.model)
        try:
            traj = trajectory(path, model=self.model, speed_scale=self.speed_scale, events=events,
                              robot=self.robot, tool_speed=self.tool_speed)
        except TrajectoryError as exc:
            raise RobotError(str(exc)) from None
        return traj, events

    @staticmethod
    def _pieces(traj: Trajectory, events: list[tuple[int, str]]) -> list[tuple[int, int, list[str]]]:
        """The motion as (first row, last row, gripper actions at the last row) pieces: the trajectory's
        pieces between stops, with a leading zero-length piece for actions at row 0."""
        actions: dict[int, list[str]] = {}
        for row, action in events:
            actions.setdefault(row, []).append(action)
        pieces = []
        if actions.get(0):
            pieces.append((0, 0, list(actions[0])))
        for row0, row1 in traj.piece_rows:
            if row1 > row0:
                pieces.append((row0, row1, list(actions.get(row1, []))))
        if not pieces:
            pieces.append((0, 0, []))
        return pieces

    def _flush_listeners(self) -> None:
        with self._lock:
            pending, self._pending_gripper = self._pending_gripper, []
        for action, q, t in pending:
            self._emit_gripper(action, q, t)

    def next_deadline(self) -> float | None:
        # A real arm is polled on the runner's tick; ask again soon.
        return self.clock.now() + self.poll_interval_s if self._status.running else None
