"""The original Panda through ``panda-python`` (libfranka 0.9): a worker thread streams the trajectory."""

from __future__ import annotations

import importlib
import threading

import numpy as np

from ...clock import Clock
from ..panda import Panda
from ..timelaw import Trajectory
from .base import HAND_OPEN_WIDTH, MotionState, MotionStatus, RobotError
from .real import RealRobot, connect, import_vendor

__all__ = ["PandaPythonRobot"]


class PandaPythonRobot(RealRobot):
    """The original Panda through ``panda-python`` (libfranka 0.9), streaming the motion's ``Trajectory``.

    panda-py runs its controller in its own 1 kHz thread; a worker thread of ours sets the joint
    controller's reference to the trajectory's ``(q, dq)`` (position and velocity feedforward) at
    ``frequency_hz``, holds the arm at each event row while the (blocking) libfranka gripper acts, and
    lets the controller settle at each piece's end. The worker is paced by ``threading.Event.wait``, which
    releases the GIL, never by ``ctx.ok()``'s sleep (which holds it and would starve the tick thread); a
    piece that does not settle within ``settle_time_s`` after its end fails with a message.
    """

    def __init__(self, host: str | None, robot: Panda | None = None, clock: Clock | None = None,
                 speed_scale: float = 0.3, gripper_speed: float = 0.05, grasp_force: float = 20.0,
                 frequency_hz: float = 200.0, settle_tol_rad: float = 0.005, settle_time_s: float = 1.0,
                 max_row_step_rad: float = 0.2, panda_py_module=None, model: str = "panda",
                 tool_speed: float = 0.25):
        super().__init__(host, robot, clock, speed_scale, gripper_speed, grasp_force, max_row_step_rad, model,
                         tool_speed)
        self._pp = panda_py_module if panda_py_module is not None else import_vendor(
            "panda_py", "panda-python", "panda-python")
        self.frequency_hz = float(frequency_hz)
        self.settle_tol_rad = settle_tol_rad
        self.settle_time_s = settle_time_s
        self._arm = connect(host, lambda: self._pp.Panda(host), "panda-python")
        libfranka = getattr(self._pp, "libfranka", None) or importlib.import_module("panda_py.libfranka")
        self._hand = connect(host, lambda: libfranka.Gripper(host), "panda-python")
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
