"""The FR3 (or a Panda) through ``franky-control``: franky's own control thread and gripper futures, polled."""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from ...clock import Clock
from ..limits import robot_model
from ..panda import Panda
from ..timelaw import Trajectory
from .base import MotionState, MotionStatus, RobotError
from .real import RealRobot, connect, import_vendor

__all__ = ["REALTIME", "FrankyRobot"]


REALTIME = ("enforce", "ignore")


class FrankyRobot(RealRobot):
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

    def __init__(self, host: str | None, robot: Panda | None = None, clock: Clock | None = None,
                 speed_scale: float = 0.3, gripper_speed: float = 0.05, grasp_force: float = 20.0,
                 waypoint_period_s: float = 0.1, max_row_step_rad: float = 0.2, model: str = "fr3",
                 realtime: str = "enforce", tool_speed: float = 0.25, settle_tol_rad: float = 0.002,
                 settle_time_s: float = 2.0, franky_module=None):
        super().__init__(host, robot, clock, speed_scale, gripper_speed, grasp_force, max_row_step_rad, model,
                         tool_speed)
        if realtime not in REALTIME:
            raise RobotError(f"robot realtime must be one of {', '.join(REALTIME)}, got {realtime!r}")
        self._franky = franky_module if franky_module is not None else import_vendor(
            "franky", "franky-control", "franky")
        f = self._franky
        self.waypoint_period_s = float(waypoint_period_s)
        self.settle_tol_rad = float(settle_tol_rad)
        self.settle_time_s = float(settle_time_s)
        self.realtime = realtime
        config = getattr(f, "RealtimeConfig", None)
        if config is not None:
            mode = config.Ignore if realtime == "ignore" else config.Enforce
            self._arm = connect(host, lambda: f.Robot(host, realtime_config=mode), "franky")
        else:
            self._arm = connect(host, lambda: f.Robot(host), "franky")
        self._arm.relative_dynamics_factor = self.speed_scale
        self._use_model_limits()
        self._hand = connect(host, lambda: f.Gripper(host), "franky")
        self._job: dict | None = None  # the running motion: its pieces and where it is in them
        self.recoveries = 0

    def _use_model_limits(self) -> None:
        """franky re-times between waypoints with its own joint limits (franky 2.0: the Panda's table,
        whatever the arm). Set them to the tighter of its table and the model's, and time our trajectory
        with that same table, so both keep the robot model's limits times ``speed_scale``."""
        own = robot_model("panda")  # what franky 2.0 applies when it cannot be asked
        tables: dict[str, Any] = {}  # franky's limit objects (.max, .set), or None where it has none
        for attr in ("joint_velocity_limit", "joint_acceleration_limit", "joint_jerk_limit"):
            limit = getattr(self._arm, attr, None)
            tables[attr] = limit
        try:
            current: dict[str, np.ndarray] | None = {a: np.asarray(lim.max, dtype=np.float64)
                                                     for a, lim in tables.items()}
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
                assert job is not None, "a running status has its job"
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
