"""The simulated arm: a Franka that executes each motion's ``Trajectory`` exactly, on the injected clock."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...clock import Clock
from ..limits import robot_model
from ..panda import Panda
from ..timelaw import MIN_SPEED_SCALE, Trajectory, TrajectoryError, trajectory
from .base import HAND_OPEN_WIDTH, MotionState, MotionStatus, RobotBackend, RobotError, check_joint_path, motion_parts

__all__ = ["SimulatedRobot"]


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
        self._grasp_check: tuple[bool, float | None] = (False, None)  # the running motion's expect_grasp

    # -- starting ---------------------------------------------------------------------------------------------
    def start(self, plan_or_joint_path, events=()) -> None:
        self._advance()
        if self._status.running:
            raise RobotError("the arm is already moving; stop() it or wait for poll() to say DONE")
        if self._fault is not None:
            raise RobotError(f"the arm is in a protective stop ({self._fault}); call recover() first")
        path, events = motion_parts(plan_or_joint_path, events)
        path = check_joint_path(self.robot, path, self._q_hold, self.max_row_step_rad, model=self.model)
        traj = self._trajectory(path, events)
        t = self.clock.now()
        phases: list[_Phase] = []
        pause = 0.0
        pieces = list(zip(traj.pieces, traj.piece_rows))
        grips: dict[int, list[str]] = {}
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
        assert traj is not None, "a motion is running"
        if phase.kind == "move":
            if t <= phase.t0 or phase.t1 <= phase.t0:
                end_row = phase.row0 if t <= phase.t0 else phase.row1
                return traj.joint_path[end_row].copy(), width, float(end_row)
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
        traj = self._timed
        assert traj is not None, "a running status has its motion"
        while self._next_phase < len(self._phases) and self._phases[self._next_phase].t1 <= now:
            phase = self._phases[self._next_phase]
            self._next_phase += 1
            if phase.kind == "grip":
                self._width_hold = self._width_after(phase.action)
                self._emit_gripper(phase.action, traj.joint_path[phase.row0], phase.t1)
                if phase.action == "close":
                    self._width_hold = phase.width_after = self._closed_on()
                    checked, expected = self._grasp_check
                    reason = self._missed_grasp(self._width_hold, expected) if checked else None
                    if reason is not None:  # the arm stays at the grasp row, the hand as it closed
                        self._q_hold = traj.joint_path[phase.row0].copy()
                        total = self._phases[-1].t1 - self._t_start
                        progress = (phase.t1 - self._t_start) / total if total > 0 else 1.0
                        self._status = MotionStatus(MotionState.FAILED, reason, progress, float(phase.row0))
                        return
        end = self._phases[-1].t1
        total = end - self._t_start
        if self._next_phase >= len(self._phases):
            self._q_hold = traj.joint_path[-1].copy()
            self._status = MotionStatus(MotionState.DONE, progress=1.0, row=float(len(traj.joint_path) - 1))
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
