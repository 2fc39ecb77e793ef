"""Robot backends: one start/poll/stop interface over the simulated arm, panda-python and franky.

A behaviour-tree leaf plans a skill (``Skill.plan(...) -> Plan``), then never blocks on the arm:
``initialise()`` calls ``start(plan)``, ``update()`` calls ``poll()``, ``terminate()`` calls ``stop()``.

Conventions: joint angles in rad (the 7 arm joints, ``panda_joint1..7``), gripper widths in m (distance
between the fingers), times in seconds of the injected clock (``bt_lab.clock``). A motion is a joint path
(N, 7) whose first row is where the arm is now, plus gripper events ``(row, "close" | "open")``: on
reaching ``row`` the arm stops there while the gripper acts, then goes on.

Listeners run in the caller's thread, from ``poll()`` (and ``q()``, ``gripper_width()`` for the simulated
arm), never from a vendor library's thread: ``on_gripper(callback(action, q, time_s))`` after each gripper
action ends, ``on_motion(callback(q, time_s))`` on every poll while a motion runs.
"""

from __future__ import annotations

import dataclasses
import enum
import importlib
import math
import threading
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ..clock import Clock, WallClock
from .panda import Panda
from .limits import robot_model
from .timelaw import MIN_SPEED_SCALE, Trajectory, TrajectoryError, trajectory

__all__ = [
    "GRIPPER_ACTIONS",
    "FrankyRobot",
    "MotionState",
    "MotionStatus",
    "PandaPythonRobot",
    "RobotBackend",
    "RobotError",
    "SimulatedRobot",
    "check_joint_path",
    "make_robot",
]

GRIPPER_ACTIONS = ("close", "open")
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


def _motion_parts(plan_or_joint_path, events) -> tuple[np.ndarray, list[tuple[int, str]], list[int]]:
    """(joint path, events, segment ends) from a ``Plan`` or a bare joint path."""
    segment_ends: list[int] = []
    if hasattr(plan_or_joint_path, "joint_path"):
        plan = plan_or_joint_path
        if not getattr(plan, "success", True):
            raise RobotError(f"refusing to run a failed plan: {getattr(plan, 'message', '') or plan.failure}")
        path = plan.joint_path
        events = list(events) or list(getattr(plan, "events", []))
        segment_ends = [int(r) for r in getattr(plan, "segment_ends", [])]
    else:
        path = plan_or_joint_path
    checked = []
    n = len(np.atleast_2d(np.asarray(path)))
    for event in events:
        try:
            row, action = event
            row = int(row)
        except (TypeError, ValueError):
            raise RobotError(f"a gripper event is (row, 'close' | 'open'), got {event!r}") from None
        if action not in GRIPPER_ACTIONS:
            raise RobotError(f"unknown gripper action {action!r} at row {row}; expected 'close' or 'open'")
        if not 0 <= row < n:
            raise RobotError(f"gripper event {action!r} at row {row} is outside the path's {n} rows")
        checked.append((row, action))
    # Stable sort: two events at one row keep their order.
    checked.sort(key=lambda e: e[0])
    return path, checked, segment_ends


class RobotBackend:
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

    def __init__(self, clock: Clock | None = None):
        self.clock = clock if clock is not None else WallClock()
        self._gripper_listeners: list[Callable] = []
        self._motion_listeners: list[Callable] = []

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
    def q(self) -> np.ndarray:
        raise NotImplementedError

    def gripper_width(self) -> float:
        raise NotImplementedError

    def start(self, plan_or_joint_path, events: Sequence[tuple[int, str]] = ()) -> None:
        raise NotImplementedError

    def poll(self) -> MotionStatus:
        raise NotImplementedError

    def next_deadline(self) -> float | None:
        raise NotImplementedError

    def stop(self) -> None:
        raise NotImplementedError

    def recover(self) -> None:
        raise NotImplementedError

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
        set_, width = getattr(self, "_grasp_expected_set", False), getattr(self, "_grasp_expected", None)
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


# ---------------------------------------------------------------------------------------------------------
# The simulated arm
# ---------------------------------------------------------------------------------------------------------

@dataclass
class _Phase:
    """One piece of a motion's timeline: the arm moving between two rows, or the gripper acting at a row."""

    kind: str  # "move" | "grip"
    t0: float  # clock time it begins
    t1: float  # clock time it ends
    row0: int
    row1: int
    action: str = ""
    m0: float = 0.0  # the trajectory's own time at the phase's start (a move)
    width_after: float | None = None  # a grip's true opening once it ended (what the fingers closed on)


class SimulatedRobot(RobotBackend):
    """A Franka that executes each motion's ``Trajectory`` (``bt_lab.robot.timelaw``) exactly: the same
    jerk-limited trajectory the real backends send, for the robot ``model`` ("panda" | "fr3") times
    ``speed_scale``, with the tool point under ``tool_speed`` (m/s).

    Nothing runs in a thread: the state at clock time ``t`` is computed from ``clock.now()`` whenever it is
    asked for, so a ``SimulatedClock`` may jump and the arm is exactly where the trajectory puts it.
    Gripper actions take ``gripper_time_s`` each; the arm is at rest at each event row while the gripper
    acts (the trajectory stops there).
    """

    def __init__(self, robot: Panda, clock: Clock | None = None, q0=None, speed_scale: float = 0.3,
                 gripper_time_s: float = 0.8, tool_speed: float = 0.25, max_row_step_rad: float = 0.2,
                 open_width: float = HAND_OPEN_WIDTH, closed_width: float = 0.0, model: str = "panda"):
        super().__init__(clock)
        self.robot = robot
        try:
            self.model = robot_model(model)
        except ValueError as exc:
            raise RobotError(str(exc)) from None
        q0 = robot.q_ready if q0 is None else np.asarray(q0, dtype=float)
        self._q_hold = check_joint_path(robot, q0, model=self.model)[0].copy()
        if not MIN_SPEED_SCALE <= speed_scale <= 1.0:
            raise RobotError(f"speed_scale must be in [{MIN_SPEED_SCALE:g}, 1], got {speed_scale:g}")
        self.speed_scale = float(speed_scale)
        self.gripper_time_s = float(gripper_time_s)
        self.tool_speed = tool_speed
        self.max_row_step_rad = max_row_step_rad
        self.open_width = float(open_width)
        self.closed_width = float(closed_width)
        self._width_hold = self.open_width
        self._timed: Trajectory | None = None
        self._phases: list[_Phase] = []
        self._next_phase = 0  # first phase whose end has not been handled yet
        self._status = MotionStatus(MotionState.IDLE)
        self._fault: str | None = None
        self.recoveries = 0  # automatic error recoveries run

    # -- starting ---------------------------------------------------------------------------------------------
    def start(self, plan_or_joint_path, events=()) -> None:
        self._advance()
        if self._status.running:
            raise RobotError("the arm is already moving; stop() it or wait for poll() to say DONE")
        if self._fault is not None:
            raise RobotError(f"the arm is in a protective stop ({self._fault}); call recover() first")
        path, events, _ = _motion_parts(plan_or_joint_path, events)
        path = check_joint_path(self.robot, path, self._q_hold, self.max_row_step_rad, model=self.model)
        traj = self._trajectory(path, events)
        t = self.clock.now()
        phases: list[_Phase] = []
        pause = 0.0
        row = 0
        pieces = list(zip(traj.pieces, traj.piece_rows))
        grips = {}
        for event_row, action in events:
            grips.setdefault(event_row, []).append(action)
        for action in grips.get(0, []):  # events at the first row: the gripper acts before the arm moves
            phases.append(_Phase("grip", t + pause, t + pause + self.gripper_time_s, 0, 0, action))
            pause += self.gripper_time_s
        for (m0, m1), (row0, row1) in pieces:
            if row1 > row0:
                phases.append(_Phase("move", t + pause + m0, t + pause + m1, row0, row1, m0=m0))
            for action in grips.get(row1, []) if row1 > 0 else []:
                start = t + pause + m1
                phases.append(_Phase("grip", start, start + self.gripper_time_s, row1, row1, action))
                pause += self.gripper_time_s
            row = row1
        if not phases:  # a one-row path and no events: nothing to do
            phases.append(_Phase("move", t, t, 0, 0))
        self._timed, self._phases, self._next_phase = traj, phases, 0
        self._grasp_check = self._take_grasp_expectation()
        self._t_start, self._width_start = t, self._width_hold
        self._status = MotionStatus(MotionState.RUNNING, progress=0.0, row=0.0)
        self._advance()

    def _trajectory(self, path, events):
        """The motion's ``Trajectory`` (``bt_lab.robot.timelaw``), the same one every backend executes."""
        try:
            return trajectory(path, model=self.model, speed_scale=self.speed_scale, events=events,
                              robot=self.robot, tool_speed=self.tool_speed)
        except TrajectoryError as exc:
            raise RobotError(str(exc)) from None

    # -- state from the clock ------------------------------------------------------------------------------
    def _pose_at(self, t: float) -> tuple[np.ndarray, float, float]:
        """(q, gripper width, fractional row) of the running motion at clock time ``t``."""
        width = self._width_start
        phase = self._phases[-1]
        for candidate in self._phases:
            if t < candidate.t1:
                phase = candidate
                break
            if candidate.kind == "grip":
                width = candidate.width_after if candidate.width_after is not None \
                    else self._width_after(candidate.action)
        traj = self._timed
        if phase.kind == "move":
            if t <= phase.t0 or phase.t1 <= phase.t0:
                row = phase.row0 if t <= phase.t0 else phase.row1
                return traj.joint_path[row].copy(), width, float(row)
            # The trajectory's own time: the phase's start on it plus the time since the phase began.
            motion_t = phase.m0 + (min(t, phase.t1) - phase.t0)
            row = min(max(traj.row_at(motion_t), phase.row0), phase.row1)
            return traj.q_at(motion_t), width, float(row)
        if t >= phase.t1:  # the last phase, already over
            return traj.joint_path[phase.row0].copy(), width, float(phase.row0)
        span = phase.t1 - phase.t0
        frac = min(max((t - phase.t0) / span, 0.0), 1.0) if span > 0 else 1.0
        target = self._width_after(phase.action)
        return traj.joint_path[phase.row0].copy(), width + frac * (target - width), float(phase.row0)

    def _width_after(self, action: str) -> float:
        return self.closed_width if action == "close" else self.open_width

    def _closed_on(self) -> float:
        """The fingers' opening (m) once a "close" has ended: the true width of what they hold. The bare
        simulated arm holds nothing (``closed_width``); the simulated lab's arm asks its world."""
        return self.closed_width

    def _advance(self) -> None:
        """Bring the status up to the clock: fire the gripper listeners of every action that has ended."""
        if not self._status.running:
            return
        now = self.clock.now()
        while self._next_phase < len(self._phases) and self._phases[self._next_phase].t1 <= now:
            phase = self._phases[self._next_phase]
            self._next_phase += 1
            if phase.kind == "grip":
                self._width_hold = self._width_after(phase.action)
                self._emit_gripper(phase.action, self._timed.joint_path[phase.row0], phase.t1)
                if phase.action == "close":
                    self._width_hold = phase.width_after = self._closed_on()
                    checked, expected = getattr(self, "_grasp_check", (False, None))
                    reason = self._missed_grasp(self._width_hold, expected) if checked else None
                    if reason is not None:  # the arm stays at the grasp row, the hand as it closed
                        self._q_hold = self._timed.joint_path[phase.row0].copy()
                        total = self._phases[-1].t1 - self._t_start
                        progress = (phase.t1 - self._t_start) / total if total > 0 else 1.0
                        self._status = MotionStatus(MotionState.FAILED, reason, progress, float(phase.row0))
                        return
        end = self._phases[-1].t1
        total = end - self._t_start
        if self._next_phase >= len(self._phases):
            self._q_hold = self._timed.joint_path[-1].copy()
            self._status = MotionStatus(MotionState.DONE, progress=1.0, row=float(len(self._timed.joint_path) - 1))
            return
        _, _, row = self._pose_at(now)
        progress = min(max((now - self._t_start) / total, 0.0), 1.0) if total > 0 else 1.0
        self._status = MotionStatus(MotionState.RUNNING, progress=progress, row=row)

    def q(self) -> np.ndarray:
        self._advance()
        if self._status.running:
            return self._pose_at(self.clock.now())[0]
        return self._q_hold.copy()

    def gripper_width(self) -> float:
        self._advance()
        if self._status.running:
            return float(self._pose_at(self.clock.now())[1])
        return self._width_hold

    def poll(self) -> MotionStatus:
        self._advance()
        if self._status.running:
            self._emit_motion(self.q(), self.clock.now())
        return self._status

    def next_deadline(self) -> float | None:
        self._advance()
        if not self._status.running:
            return None
        return self._phases[self._next_phase].t1

    # -- stopping ---------------------------------------------------------------------------------------------
    def _halt(self, reason: str) -> None:
        self._advance()
        if not self._status.running:
            return
        now = self.clock.now()
        q, width, row = self._pose_at(now)
        self._q_hold, self._width_hold = q, float(width)
        total = self._phases[-1].t1 - self._t_start
        progress = min(max((now - self._t_start) / total, 0.0), 1.0) if total > 0 else 1.0
        self._status = MotionStatus(MotionState.FAILED, reason, progress, row)

    def stop(self) -> None:
        """Halt the arm (and the gripper) at their interpolated state now; a running motion FAILS "stopped"."""
        self._halt("stopped")

    def inject_stop(self, reason: str = "robot-stop", auto_recover: bool = True) -> None:
        """A fault: the robot's reflex / protective stop. A running motion FAILS with ``reason`` and the arm
        holds where it is (the gripper keeps what it holds). With ``auto_recover`` the backend then runs
        its automatic error recovery at once, as the real backends do, so the next motion may start from
        here; without it nothing starts until ``recover()`` (a stop that needs the operator)."""
        self._halt(reason)
        self._fault = None if auto_recover else reason
        if auto_recover:
            self.recoveries += 1

    def recover(self) -> None:
        self._fault = None

    def close(self) -> None:
        self.stop()

    # -- simulator only -------------------------------------------------------------------------------------
    def set_state(self, q, gripper_width: float | None = None) -> None:
        """Simulator only (not part of ``RobotBackend``): put the arm at rest at joint angles ``q`` (rad,
        (7,)) with the fingers ``gripper_width`` apart (m; None keeps the width), as a resumed simulated run
        finds the arm where the killed one left it. Raises ``RobotError`` while a motion runs, or for
        angles outside the joint limits."""
        self._advance()
        if self._status.running:
            raise RobotError("set_state: the arm is moving; stop() it first")
        q = check_joint_path(self.robot, q)[0].copy()
        if gripper_width is not None:
            width = float(gripper_width)
            low, high = sorted((self.closed_width, self.open_width))
            if not (np.isfinite(width) and low - 1e-9 <= width <= high + 1e-9):
                raise RobotError(f"set_state: gripper width {gripper_width!r} m is outside {low:g}..{high:g} m")
            self._width_hold = width
        self._q_hold = q
        self._timed, self._phases, self._next_phase = None, [], 0
        self._status = MotionStatus(MotionState.IDLE)


# ---------------------------------------------------------------------------------------------------------
# Real arms
# ---------------------------------------------------------------------------------------------------------

def _import_vendor(module: str, package: str, robot: str):
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise RobotError(
            f"the {robot} backend needs the '{package}' package (import {module!r} failed: {exc}); "
            f"install it with `pip install {package}` on the computer wired to the robot"
        ) from None


def _connect(host: str, make, library: str):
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


class _RealRobot(RobotBackend):
    """What the two vendor adapters share: path checks, the trajectory, the event schedule, listener queue."""

    poll_interval_s = 0.05

    def __init__(self, host: str, robot: Panda | None, clock: Clock | None, speed_scale: float,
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
        path, events, _ = _motion_parts(plan_or_joint_path, events)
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


REALTIME = ("enforce", "ignore")


class FrankyRobot(_RealRobot):
    """The FR3 (or a Panda with a matching wheel) through ``franky-control``, without threads of ours.

    franky runs each motion in its own control thread (``Robot.move(motion, asynchronous=True)``) and its
    gripper calls have ``*_async`` variants that return futures; ``poll()`` only looks at them and starts the
    next piece. Each piece of the motion's ``Trajectory`` goes to franky as a ``JointWaypointMotion``
    through the trajectory's own states (position and velocity) every ``waypoint_period_s``, each waypoint
    reached no sooner than the trajectory reaches it, at rest at the piece's end. The trajectory keeps
    within the robot ``model``'s limits and franky's own table (the Panda's, the one franky 2.0 applies),
    times ``speed_scale``, with a margin, so franky's Ruckig never meets a waypoint it must refuse; franky's
    ``relative_dynamics_factor`` is ``speed_scale``.

    A piece is over when the arm is within ``settle_tol_rad`` of its last row (franky's motion ends with its
    commands; the arm arrives a little later), or fails after ``settle_time_s``.

    ``realtime`` ("enforce" | "ignore") is franky's ``RealtimeConfig``: "ignore" connects without a
    realtime kernel (a simulator, a test bench). On a robot error mid-motion (a reflex) the backend runs
    franky's automatic error recovery at once, so the arm holds where it stopped, and never touches the
    gripper: the motion fails with the robot's error text and a new one may start from where the arm is.
    """

    def __init__(self, host: str, robot: Panda | None = None, clock: Clock | None = None,
                 speed_scale: float = 0.3, gripper_speed: float = 0.05, grasp_force: float = 20.0,
                 waypoint_period_s: float = 0.1, max_row_step_rad: float = 0.2, model: str = "fr3",
                 realtime: str = "enforce", tool_speed: float = 0.25, settle_tol_rad: float = 0.002,
                 settle_time_s: float = 2.0, franky_module=None):
        super().__init__(host, robot, clock, speed_scale, gripper_speed, grasp_force, max_row_step_rad, model,
                         tool_speed)
        if realtime not in REALTIME:
            raise RobotError(f"robot realtime must be one of {', '.join(REALTIME)}, got {realtime!r}")
        self._franky = franky_module if franky_module is not None else _import_vendor(
            "franky", "franky-control", "franky")
        f = self._franky
        self.waypoint_period_s = float(waypoint_period_s)
        self.settle_tol_rad = float(settle_tol_rad)
        self.settle_time_s = float(settle_time_s)
        self.realtime = realtime
        config = getattr(f, "RealtimeConfig", None)
        if config is not None:
            mode = config.Ignore if realtime == "ignore" else config.Enforce
            self._arm = _connect(host, lambda: f.Robot(host, realtime_config=mode), "franky")
        else:
            self._arm = _connect(host, lambda: f.Robot(host), "franky")
        self._arm.relative_dynamics_factor = self.speed_scale
        self._use_model_limits()
        self._hand = _connect(host, lambda: f.Gripper(host), "franky")
        self._job: dict | None = None  # the running motion: its pieces and where it is in them
        self.recoveries = 0

    def _use_model_limits(self) -> None:
        """franky re-times between waypoints with its own joint limits (franky 2.0: the Panda's table,
        whatever the arm). Set them to the tighter of its table and the model's, and time our trajectory
        with that same table, so both keep the robot model's limits times ``speed_scale``."""
        own = robot_model("panda")  # what franky 2.0 applies when it cannot be asked
        tables = {}
        for attr in ("joint_velocity_limit", "joint_acceleration_limit", "joint_jerk_limit"):
            limit = getattr(self._arm, attr, None)
            tables[attr] = limit
        try:
            current = {a: np.asarray(lim.max, dtype=float) for a, lim in tables.items()}
        except Exception:  # noqa: BLE001 - a franky without readable limits: assume its documented table
            current = None
        if current is not None and all(v.shape == (7,) for v in current.values()):
            own = dataclasses.replace(own, name="franky", v_max=current["joint_velocity_limit"],
                                      a_max=current["joint_acceleration_limit"],
                                      j_max=current["joint_jerk_limit"])
        self.model = self.model.within(own)
        for attr, value in (("joint_velocity_limit", self.model.v_max),
                            ("joint_acceleration_limit", self.model.a_max), ("joint_jerk_limit", self.model.j_max)):
            try:
                tables[attr].set([float(x) for x in value])
            except Exception:  # noqa: BLE001 - read-only here: the trajectory keeps within both anyway
                pass

    def q(self) -> np.ndarray:
        return np.array(self._arm.current_joint_state.position, dtype=float)

    def gripper_width(self) -> float:
        return float(self._hand.width)

    def _measured_grasp_width(self) -> float:
        """The fingers' opening (m) after a grasp: the hand's own width."""
        return self.gripper_width()

    def _waypoint_motion(self, traj: Trajectory, row0: int, row1: int):
        f = self._franky
        t0 = traj.time_at_row(row0) if row0 > 0 else 0.0
        t1 = traj.time_at_row(row1)
        n = max(1, int(math.ceil((t1 - t0) / self.waypoint_period_s - 1e-9)))
        times = t0 + (t1 - t0) * np.arange(1, n + 1) / n
        q, dq, _ = traj._state(times)
        dq[-1] = 0.0
        q[-1] = traj.joint_path[row1]
        duration = getattr(f, "Duration", None)
        waypoints = []
        for k in range(n):
            state = f.JointState(position=q[k].tolist(), velocity=dq[k].tolist())
            if duration is not None:
                ms = int(math.floor((times[k] - (times[k - 1] if k else t0)) * 1000.0))
                waypoints.append(f.JointWaypoint(state, minimum_time=duration(max(ms, 1))))
            else:
                waypoints.append(f.JointWaypoint(state))
        return f.JointWaypointMotion(waypoints)

    def start(self, plan_or_joint_path, events=()) -> None:
        self.poll()
        traj, events = self._prepare(plan_or_joint_path, events)
        pieces = self._pieces(traj, events)
        self._job = {"traj": traj, "pieces": pieces, "piece": 0, "action": 0, "future": None,
                     "phase": "start", "t0": self.clock.now(), "grasp": self._take_grasp_expectation()[1]}
        self._status = MotionStatus(MotionState.RUNNING)
        try:
            self._step()
        except Exception as exc:  # noqa: BLE001 - franky raises libfranka's errors on move()
            self._robot_error(exc)

    def _step(self) -> None:
        """Advance the job as far as the robot allows without waiting: start each piece's motion, then its
        gripper actions one after another, then the next piece."""
        job = self._job
        while job is not None:
            row0, row1, actions = job["pieces"][job["piece"]]
            if job["phase"] == "start":
                if row1 > row0:
                    self._arm.move(self._waypoint_motion(job["traj"], row0, row1), asynchronous=True)
                    job["phase"] = "moving"
                else:
                    job["phase"] = "grip"
            if job["phase"] == "moving":
                if not self._arm.join_motion(timeout=0.0):  # True once the motion has finished
                    return
                job["phase"], job["settle_t0"] = "settle", time.monotonic()
            if job["phase"] == "settle":
                # franky's motion ends when the commands do; the arm follows a few ms behind. The next
                # piece (or motion) starts from where the arm is, so wait until it has arrived.
                if row1 > row0:
                    err = np.abs(self.q() - job["traj"].joint_path[row1])
                    if err.max() > self.settle_tol_rad:
                        if time.monotonic() - job["settle_t0"] <= self.settle_time_s:
                            return
                        j = int(np.argmax(err))
                        self._fail(f"the arm did not settle at row {row1} within {self.settle_time_s:g} s: "
                                   f"{self.robot.joint_names[j]} is {err[j]:.4f} rad off (tolerance "
                                   f"{self.settle_tol_rad:g} rad)")
                        return
                job["phase"] = "grip"
            if job["future"] is not None:
                if not job["future"].wait(0.0):
                    return
                ok, action = job["future"].get(), actions[job["action"]]
                job["future"] = None
                if not ok and action != "close":
                    self._fail(f"gripper {action} failed")
                    return
                self._pending_gripper.append((action, job["traj"].joint_path[row1].copy(), self.clock.now()))
                job["action"] += 1
                if action == "close":  # franky's own verdict is ignored: the width says what was grasped
                    self._flush_listeners()
                    reason = self._missed_grasp(self._measured_grasp_width(), job["grasp"])
                    if reason is not None:
                        self._fail(reason)
                        return
            if job["action"] < len(actions):
                if actions[job["action"]] == "close":
                    # Close until the fingers stop, whatever is between them; the width is checked after.
                    job["future"] = self._hand.grasp_async(job["grasp"] or 0.0, self.gripper_speed,
                                                           self.grasp_force, epsilon_inner=1.0,
                                                           epsilon_outer=1.0)
                else:
                    job["future"] = self._hand.open_async(self.gripper_speed)
                continue
            job["piece"], job["action"], job["phase"] = job["piece"] + 1, 0, "start"
            if job["piece"] >= len(job["pieces"]):
                self._job = None
                self._status = MotionStatus(MotionState.DONE, progress=1.0,
                                            row=float(len(job["traj"].joint_path) - 1))
                return

    def _fail(self, reason: str) -> None:
        self._job = None
        self._status = MotionStatus(MotionState.FAILED, reason, self._status.progress, self._status.row)

    def _robot_error(self, exc: BaseException) -> None:
        """A reflex or another libfranka error: fail the motion with its text, then run the automatic error
        recovery so the arm holds where it is and the next motion may start. The gripper is left alone:
        whatever it holds, it keeps."""
        reason = f"robot error: {exc}"
        self._fail(reason)
        try:
            self._arm.recover_from_errors()
            self.recoveries += 1
        except Exception as again:  # noqa: BLE001 - the recovery itself failed: say so in the reason
            self._status = MotionStatus(MotionState.FAILED, f"{reason}; automatic recovery failed: {again}",
                                        self._status.progress, self._status.row)

    def poll(self) -> MotionStatus:
        if self._status.running:
            try:
                self._step()
            except Exception as exc:  # franky re-raises the control thread's error here
                self._robot_error(exc)
            if self._status.running:
                job = self._job
                elapsed = self.clock.now() - job["t0"]
                progress = min(elapsed / max(job["traj"].duration, 1e-9), 0.99)
                self._status = MotionStatus(MotionState.RUNNING, progress=progress,
                                            row=float(job["pieces"][job["piece"]][0]))
                self._emit_motion(self.q(), self.clock.now())
        self._flush_listeners()
        return self._status

    def stop(self) -> None:
        if not self._status.running:
            return
        future = self._job["future"] if self._job else None
        self._arm.stop()
        if future is not None:
            self._hand.stop()
        # The preempted motion's thread ends with "Move command preempted"; take that error now, or the
        # next start() would fail with it.
        try:
            self._arm.join_motion(timeout=1.0)
        except Exception:  # noqa: BLE001 - the preemption itself
            pass
        self._fail("stopped")

    def recover(self) -> None:
        self._arm.recover_from_errors()

    def close(self) -> None:
        self.stop()


class PandaPythonRobot(_RealRobot):
    """The original Panda through ``panda-python`` (libfranka 0.9), streaming the motion's ``Trajectory``.

    panda-py runs its controller in its own 1 kHz thread; a worker thread of ours sets the joint
    controller's reference to the trajectory's ``(q, dq)`` (position and velocity feedforward) at
    ``frequency_hz``, holds the arm at each event row while the (blocking) libfranka gripper acts, and
    lets the controller settle at each piece's end. The worker is paced by ``threading.Event.wait``, which
    releases the GIL, never by ``ctx.ok()``'s sleep (which holds it and would starve the tick thread); a
    piece that does not settle within ``settle_time_s`` after its end fails with a message.
    """

    def __init__(self, host: str, robot: Panda | None = None, clock: Clock | None = None,
                 speed_scale: float = 0.3, gripper_speed: float = 0.05, grasp_force: float = 20.0,
                 frequency_hz: float = 200.0, settle_tol_rad: float = 0.005, settle_time_s: float = 1.0,
                 max_row_step_rad: float = 0.2, panda_py_module=None, model: str = "panda",
                 tool_speed: float = 0.25):
        super().__init__(host, robot, clock, speed_scale, gripper_speed, grasp_force, max_row_step_rad, model,
                         tool_speed)
        self._pp = panda_py_module if panda_py_module is not None else _import_vendor(
            "panda_py", "panda-python", "panda-python")
        self.frequency_hz = float(frequency_hz)
        self.settle_tol_rad = settle_tol_rad
        self.settle_time_s = settle_time_s
        self._arm = _connect(host, lambda: self._pp.Panda(host), "panda-python")
        libfranka = getattr(self._pp, "libfranka", None) or importlib.import_module("panda_py.libfranka")
        self._hand = _connect(host, lambda: libfranka.Gripper(host), "panda-python")
        self._stop_event = threading.Event()
        self._worker: threading.Thread | None = None

    def q(self) -> np.ndarray:
        return np.array(self._arm.q, dtype=float)

    def gripper_width(self) -> float:
        return float(self._hand.read_once().width)

    def _controller(self):
        controllers = getattr(self._pp, "controllers", None) or importlib.import_module("panda_py.controllers")
        ctrl = controllers.JointPosition()  # panda-py 1.x: set_control(q, dq)
        return ctrl, ctrl.set_control

    def start(self, plan_or_joint_path, events=()) -> None:
        self.poll()
        traj, events = self._prepare(plan_or_joint_path, events)
        pieces = self._pieces(traj, events)
        self._stop_event.clear()
        self._status = MotionStatus(MotionState.RUNNING)
        self._t0 = self.clock.now()
        grasp = self._take_grasp_expectation()[1]
        self._worker = threading.Thread(target=self._run, args=(traj, pieces, grasp), name="panda-py motion",
                                        daemon=True)
        self._worker.start()

    def _set_status(self, status: MotionStatus) -> None:
        with self._lock:
            if self._status.running:
                self._status = status

    def _run(self, traj: Trajectory, pieces, grasp: float | None = None) -> None:
        try:
            ctrl, set_reference = self._controller()
            self._arm.start_controller(ctrl)  # the first reference (row 0, where the arm is) follows at once
            zero = np.zeros(7)
            period = 1.0 / self.frequency_hz
            for row0, row1, actions in pieces:
                if row1 > row0:
                    t_begin = traj.time_at_row(row0) if row0 > 0 else 0.0
                    t_end = traj.time_at_row(row1)
                    t_start = ctrl.get_time()
                    while True:
                        if self._stop_event.is_set():
                            return
                        t = min(t_begin + ctrl.get_time() - t_start, t_end)
                        set_reference(traj.q_at(t), traj.velocity_at(t) if t < t_end else zero)
                        if t >= t_end:
                            if np.abs(self.q() - traj.joint_path[row1]).max() < self.settle_tol_rad:
                                break
                            late = ctrl.get_time() - t_start - (t_end - t_begin)
                            if late > self.settle_time_s:
                                err = np.abs(self.q() - traj.joint_path[row1])
                                j = int(np.argmax(err))
                                raise RobotError(
                                    f"the arm did not settle at row {row1} within {self.settle_time_s:g} s: "
                                    f"{self.robot.joint_names[j]} is {err[j]:.4f} rad off (tolerance "
                                    f"{self.settle_tol_rad:g} rad)")
                        progress = t / max(traj.duration, 1e-9)
                        self._set_status(MotionStatus(MotionState.RUNNING, progress=min(progress, 0.99),
                                                      row=traj.row_at(t)))
                        # Event.wait releases the GIL while it waits, so the tick thread runs meanwhile.
                        self._stop_event.wait(period)
                for action in actions:
                    if self._stop_event.is_set():
                        return
                    if action == "close":  # close whatever is there; the width says what was grasped
                        self._hand.grasp(grasp or 0.0, self.gripper_speed, self.grasp_force, 1.0, 1.0)
                        reason = self._missed_grasp(float(self._hand.read_once().width), grasp)
                        if reason is not None:
                            self._set_status(MotionStatus(MotionState.FAILED, reason, self._status.progress,
                                                          float(row1)))
                            return
                    elif not self._hand.move(HAND_OPEN_WIDTH, self.gripper_speed):
                        self._set_status(MotionStatus(MotionState.FAILED, f"gripper {action} failed",
                                                      self._status.progress, float(row1)))
                        return
                    with self._lock:
                        self._pending_gripper.append((action, traj.joint_path[row1].copy(), self.clock.now()))
            self._set_status(MotionStatus(MotionState.DONE, progress=1.0, row=float(len(traj.joint_path) - 1)))
        except Exception as exc:  # a libfranka error surfaces here, from the calls above
            self._set_status(MotionStatus(MotionState.FAILED, f"robot error: {exc}", self._status.progress,
                                          self._status.row))
        finally:
            if not self._stop_event.is_set():
                try:
                    self._arm.stop_controller()
                except Exception:  # noqa: BLE001 - the arm already stopped on its own error
                    pass

    def poll(self) -> MotionStatus:
        with self._lock:
            status = self._status
        if status.running:
            self._emit_motion(self.q(), self.clock.now())
        self._flush_listeners()
        return status

    def stop(self) -> None:
        with self._lock:
            running = self._status.running
            if running:
                self._status = MotionStatus(MotionState.FAILED, "stopped", self._status.progress,
                                            self._status.row)
        if not running:
            return
        self._stop_event.set()
        # Stopping the controller leaves the arm holding where it is under libfranka's own control.
        self._arm.stop_controller()
        try:
            self._hand.stop()
        except Exception:  # noqa: BLE001 - no gripper action was running
            pass
        if self._worker is not None:
            self._worker.join(timeout=0.5)

    def recover(self) -> None:
        self._arm.recover()

    def close(self) -> None:
        self.stop()


# ---------------------------------------------------------------------------------------------------------

ROBOT_BACKENDS = ("sim", "panda-python", "franky")


def make_robot(lab_robot_backend: str, robot: Panda, clock: Clock | None = None, host: str | None = None,
               **options) -> RobotBackend:
    """The backend a lab file names: "sim" | "panda-python" | "franky". ``options`` go to its constructor."""
    if lab_robot_backend == "sim":
        return SimulatedRobot(robot, clock, **options)
    if lab_robot_backend == "panda-python":
        return PandaPythonRobot(host, robot, clock, **options)
    if lab_robot_backend == "franky":
        return FrankyRobot(host, robot, clock, **options)
    raise RobotError(f"unknown robot backend {lab_robot_backend!r}; expected one of {', '.join(ROBOT_BACKENDS)}")
