"""The robot backends' one interface (``RobotBackend``), its motion status and the path checks.

A behaviour-tree leaf plans a skill (``Skill.plan(...) -> Plan``), then never blocks on the arm:
``initialise()`` calls ``start(plan)``, ``update()`` calls ``poll()``, ``terminate()`` calls ``stop()``.

Conventions: joint angles in rad (the 7 arm joints, ``panda_joint1..7``), gripper widths in m (distance
between the fingers), times in seconds of the injected clock (``bt_lab.clock``). A motion is a joint path
(N, 7) whose first row is where the arm is now, plus gripper events ``(row, "close" | "open")``: on
reaching ``row`` the arm stops there while the gripper acts, then goes on.

Listeners run in the caller's thread, from ``poll()`` (and ``q()``, ``gripper_width()`` for the simulated
arm), never from a vendor library's thread: ``on_gripper(callback(action, q, time_s))`` after each gripper
action ends, ``on_motion(callback(q, time_s))`` on every poll while a motion runs.

One module per vendor beside this one (``sim``, ``franky``, ``panda_python``; ``real`` is what the two
vendor adapters share); ``bt_lab.robot.backends.make_robot`` picks one from its table.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ...clock import Clock, WallClock
from ..limits import robot_model
from ..panda import Panda
from ..timelaw import GRIPPER_ACTIONS, TrajectoryError
from ..timelaw import motion_parts as timelaw_motion_parts

__all__ = ["GRIPPER_ACTIONS", "HAND_OPEN_WIDTH", "MotionState", "MotionStatus", "RobotBackend", "RobotError",
           "check_joint_path", "motion_parts"]

#: The Franka Hand opens to 0.08 m between the fingers.
HAND_OPEN_WIDTH = 0.08


class RobotError(RuntimeError):
    """A motion the backend refuses (bad path, arm busy, protective stop) or a missing vendor library."""


class MotionState(enum.Enum):
    IDLE = "idle"  # nothing started yet
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True)
class MotionStatus:
    """What ``poll()`` says: ``state``, a ``reason`` when FAILED (e.g. "stopped", "robot-stop"),
    ``progress`` in [0, 1] (the share of the motion's planned duration, gripper actions included), and
    ``row``, the (fractional) row of the joint path the arm is at."""

    state: MotionState
    reason: str = ""
    progress: float = 0.0
    row: float = 0.0

    @property
    def running(self) -> bool:
        return self.state is MotionState.RUNNING

    @property
    def done(self) -> bool:
        return self.state is MotionState.DONE

    @property
    def failed(self) -> bool:
        return self.state is MotionState.FAILED


def check_joint_path(robot: Panda, joint_path, q_now=None, max_row_step_rad: float = 0.2,
                     limit_tol: float = 1e-6, model=None) -> np.ndarray:
    """The path as a float (N, 7) array, or a ``RobotError`` naming the first bad row and joint.

    Refused: a wrong shape, non-finite values, a row outside ``[q_min, q_max]`` (``limit_tol`` rad slack),
    a jump of more than ``max_row_step_rad`` between consecutive rows, and a first row farther than that
    from ``q_now`` (the arm would have to jump to the path's start). With ``model`` (a ``RobotModel`` or
    its name) the joint ranges are also those of that arm (the FR3's differ from the Panda URDF's).
    """
    path = np.asarray(joint_path, dtype=float)
    if path.ndim == 1 and path.shape == (robot.n_joints,):
        path = path[None, :]
    if path.ndim != 2 or path.shape[1] != robot.n_joints or len(path) == 0:
        raise RobotError(f"a joint path must be (N, {robot.n_joints}) with N >= 1, got shape {path.shape}")
    bad = ~np.isfinite(path)
    if bad.any():
        row, j = np.argwhere(bad)[0]
        raise RobotError(f"row {row}: {robot.joint_names[j]} is not a finite number")
    q_min, q_max = robot.q_min, robot.q_max
    if model is not None:
        limits = robot_model(model)
        q_min, q_max = np.maximum(q_min, limits.q_min), np.minimum(q_max, limits.q_max)
    low = path < q_min - limit_tol
    high = path > q_max + limit_tol
    if (low | high).any():
        row, j = np.argwhere(low | high)[0]
        raise RobotError(f"row {row}: {robot.joint_names[j]} = {path[row, j]:.4f} rad is outside its limits "
                         f"[{q_min[j]:.4f}, {q_max[j]:.4f}]")
    if q_now is not None:
        gap = np.abs(path[0] - np.asarray(q_now, dtype=float))
        if gap.max() > max_row_step_rad:
            j = int(np.argmax(gap))
            raise RobotError(f"row 0: the path starts {gap[j]:.3f} rad from the arm's {robot.joint_names[j]} "
                             f"(more than {max_row_step_rad} rad); plan from the arm's current q")
    if len(path) > 1:
        steps = np.abs(np.diff(path, axis=0))
        if steps.max() > max_row_step_rad:
            row, j = np.unravel_index(int(np.argmax(steps)), steps.shape)
            raise RobotError(f"row {row + 1}: {robot.joint_names[j]} jumps {steps[row, j]:.3f} rad from the "
                             f"previous row (more than {max_row_step_rad} rad)")
    return path


def motion_parts(plan_or_joint_path, events=()) -> tuple[np.ndarray, list[tuple[int, str]]]:
    """``bt_lab.robot.timelaw.motion_parts`` (the one place a motion is taken apart), its refusals as
    ``RobotError``; the joint path itself is checked by ``check_joint_path``."""
    try:
        path, checked = timelaw_motion_parts(plan_or_joint_path, events)
    except TrajectoryError as exc:
        raise RobotError(str(exc)) from None
    return path, list(checked)


class RobotBackend(ABC):
    """The interface every arm offers. Nothing here blocks for the length of a motion.

    - ``q()`` joint angles (rad, (7,)), ``gripper_width()`` (m).
    - ``start(plan_or_joint_path, events=())`` starts a motion (a ``Plan`` brings its own events); raises
      ``RobotError`` for a bad path or while another motion runs.
    - ``poll() -> MotionStatus``; ``next_deadline()`` the clock time at which the running motion next needs
      attention (None when none runs): a simulated-clock runner may jump straight there.
    - ``stop()`` halts the arm where it is, now; idempotent; a running motion then polls FAILED "stopped".
    - ``recover()`` clears a protective stop so that motions may start again.
    - ``move_gripper(action)`` a gripper-only motion, polled like any other.
    - ``close()`` stops and releases the connection.
    """

    @classmethod
    def make(cls, robot: Panda, clock: Clock | None, host: str | None, **options) -> RobotBackend:
        """The factory's one way in (``bt_lab.robot.backends.make_robot``): a real arm's adapter takes the
        ``host`` (``RealRobot.make``); the simulated arm has none."""
        return cls(robot, clock, **options)  # type: ignore[call-arg, arg-type]

    def __init__(self, clock: Clock | None = None):
        self.clock = clock if clock is not None else WallClock()
        self._gripper_listeners: list[Callable] = []
        self._motion_listeners: list[Callable] = []
        self._grasp_expected_set = False  # expect_grasp() for the next start
        self._grasp_expected: float | None = None

    # -- listeners ----------------------------------------------------------------------------------------
    def on_gripper(self, callback: Callable[[str, np.ndarray, float], None]) -> None:
        """Call ``callback(action, q, time_s)`` after each gripper action ends (e.g. attach the object
        nearest the fingers on "close")."""
        self._gripper_listeners.append(callback)

    def on_motion(self, callback: Callable[[np.ndarray, float], None]) -> None:
        """Call ``callback(q, time_s)`` on every poll while a motion runs."""
        self._motion_listeners.append(callback)

    def _emit_gripper(self, action: str, q: np.ndarray, time_s: float) -> None:
        for callback in list(self._gripper_listeners):
            callback(action, np.array(q, dtype=float), float(time_s))

    def _emit_motion(self, q: np.ndarray, time_s: float) -> None:
        for callback in list(self._motion_listeners):
            callback(np.array(q, dtype=float), float(time_s))

    # -- the interface --------------------------------------------------------------------------------------
    @abstractmethod
    def q(self) -> np.ndarray:
        ...

    @abstractmethod
    def gripper_width(self) -> float:
        ...

    @abstractmethod
    def start(self, plan_or_joint_path, events: Sequence[tuple[int, str]] = ()) -> None:
        ...

    @abstractmethod
    def poll(self) -> MotionStatus:
        ...

    @abstractmethod
    def next_deadline(self) -> float | None:
        ...

    @abstractmethod
    def stop(self) -> None:
        ...

    @abstractmethod
    def recover(self) -> None:
        ...

    #: A grasp narrower than this share of the expected width (or, with none expected, than
    #: ``EMPTY_HAND_M``) missed: the fingers closed on nothing or on something else.
    GRASP_MIN_FRACTION = 0.7
    EMPTY_HAND_M = 0.002

    def expect_grasp(self, width_m: float | None) -> None:
        """The next motion's "close" should end with the fingers ``width_m`` (m) apart (the grasped thing's
        grasp width; None: anything but an empty hand). A narrower grasp fails that motion with
        "missed grasp: width W mm, expected V mm". Applies to the next ``start`` only."""
        self._grasp_expected = None if width_m is None else float(width_m)
        self._grasp_expected_set = True

    def _take_grasp_expectation(self) -> tuple[bool, float | None]:
        """(set, width) for the motion starting now; the expectation is used up."""
        set_, width = self._grasp_expected_set, self._grasp_expected
        self._grasp_expected_set, self._grasp_expected = False, None
        return set_, width

    def _missed_grasp(self, width_m: float, expected_m: float | None) -> str | None:
        """The failure reason when a grasp of ``width_m`` missed, else None."""
        if expected_m is not None:
            if width_m < self.GRASP_MIN_FRACTION * expected_m:
                return f"missed grasp: width {width_m * 1e3:.1f} mm, expected {expected_m * 1e3:.1f} mm"
            return None
        if width_m < self.EMPTY_HAND_M:
            return f"missed grasp: width {width_m * 1e3:.1f} mm, expected an object between the fingers"
        return None

    def move_gripper(self, action: str) -> None:
        """Start a gripper action where the arm stands; poll it like a motion."""
        self.start(self.q()[None, :], events=[(0, action)])

    def close(self) -> None:
        self.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
