"""Time laws for joint paths: when the arm should be at each row of a planned path.

A joint path (N, 7) is followed row to row along straight lines in joint space. The time law picks the
speed along that polyline, the *path parameter* ``s``, so that:

- no joint moves faster than ``speed_scale * v_max`` (rad/s), anywhere, not only at the rows;
- with ``a_max`` given, the path parameter accelerates and brakes at most as fast as every joint's
  ``a_max`` (rad/s^2) allows: a trapezoidal profile per segment, at rest at the path's ends and at
  ``stop_rows`` (gripper events, the joints between screw motions);
- with ``robot`` given, the tool point moves at most ``tool_speed`` (m/s) and the tool turns at most
  ``tool_turn_rate`` (rad/s), measured on the chord between the rows' tool poses.

Units: ``s`` is in seconds of travel at the fastest allowed speed, so the path speed ``ds/dt`` is 1 where a
limit is reached and the joint velocity in segment ``k`` is ``(q[k+1] - q[k]) / ds[k] * ds/dt``.

The acceleration bound is along the path (tangential). Where the polyline bends at a row the joint
velocity changes direction; the planner's rows are close together, so these kinks are small, and at stop
rows the arm is at rest anyway.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "PANDA_A_MAX",
    "TimedPath",
    "path_timing",
    "time_parametrise",
]

#: The Panda's joint acceleration limits, rad/s^2 (Franka's robot and interface specifications).
PANDA_A_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])


@dataclass
class TimedPath:
    """A joint path with its time law. ``times[i]`` (s, from the motion's start) is when row ``i`` is reached.

    ``ds`` (N-1,) are the segments' lengths in path-parameter units, ``speed`` (N,) the path speed
    ``ds/dt`` at each row (0 = at rest, 1 = at a limit), ``accel`` (N-1,) the largest path acceleration
    allowed in each segment (``inf`` when no acceleration limit was given).
    """

    joint_path: np.ndarray
    times: np.ndarray
    ds: np.ndarray
    speed: np.ndarray
    accel: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def row_at(self, t: float) -> float:
        """The (fractional) row reached at time ``t``: 2.5 is half-way between rows 2 and 3."""
        t = float(t)
        if t <= 0.0 or len(self.times) < 2:
            return 0.0
        if t >= self.times[-1]:
            return float(len(self.times) - 1)
        k = int(np.searchsorted(self.times, t, side="right") - 1)
        k = min(max(k, 0), len(self.ds) - 1)
        if self.ds[k] <= 0.0:
            return float(k + 1)
        return k + self._segment_distance(k, t - self.times[k]) / self.ds[k]

    def q_at(self, t: float) -> np.ndarray:
        """Joint angles (rad) at time ``t``; the first row before 0, the last row after the end."""
        return self.q_at_row(self.row_at(t))

    def q_at_row(self, row: float) -> np.ndarray:
        n = len(self.joint_path)
        k = min(int(math.floor(row)), n - 1)
        frac = row - k
        if k >= n - 1 or frac <= 0.0:
            return self.joint_path[k].copy()
        return self.joint_path[k] + frac * (self.joint_path[k + 1] - self.joint_path[k])

    def velocity_at(self, t: float) -> np.ndarray:
        """Joint velocities (rad/s) at time ``t`` (0 outside the motion)."""
        t = float(t)
        if len(self.times) < 2 or t <= 0.0 or t >= self.times[-1]:
            return np.zeros(self.joint_path.shape[1])
        k = int(np.searchsorted(self.times, t, side="right") - 1)
        k = min(max(k, 0), len(self.ds) - 1)
        if self.ds[k] <= 0.0:
            return np.zeros(self.joint_path.shape[1])
        sdot = self._segment_speed(k, t - self.times[k])
        return (self.joint_path[k + 1] - self.joint_path[k]) / self.ds[k] * sdot

    # -- one segment's trapezoid: accelerate from speed[k], cruise, brake to speed[k+1] -----------------
    def _phases(self, k: int) -> tuple[float, float, float, float]:
        """(peak speed, accelerating time, cruising time, braking time) of segment ``k``."""
        u0, u1, a, d = self.speed[k], self.speed[k + 1], self.accel[k], self.ds[k]
        if not math.isfinite(a):
            return 1.0, 0.0, d, 0.0
        peak = min(1.0, math.sqrt(max(0.5 * (u0 * u0 + u1 * u1) + a * d, 0.0)))
        d_up = max(peak * peak - u0 * u0, 0.0) / (2 * a)
        d_down = max(peak * peak - u1 * u1, 0.0) / (2 * a)
        cruise = max(d - d_up - d_down, 0.0)
        return peak, (peak - u0) / a, (cruise / peak if peak > 0 else 0.0), (peak - u1) / a

    def _segment_distance(self, k: int, tau: float) -> float:
        peak, t_up, t_cruise, t_down = self._phases(k)
        u0, a = self.speed[k], self.accel[k]
        if not math.isfinite(a):
            return min(tau, self.ds[k])
        if tau <= t_up:
            return u0 * tau + 0.5 * a * tau * tau
        s = u0 * t_up + 0.5 * a * t_up * t_up
        tau -= t_up
        if tau <= t_cruise:
            return s + peak * tau
        s += peak * t_cruise
        tau = min(tau - t_cruise, t_down)
        return min(s + peak * tau - 0.5 * a * tau * tau, self.ds[k])

    def _segment_speed(self, k: int, tau: float) -> float:
        peak, t_up, t_cruise, t_down = self._phases(k)
        a = self.accel[k]
        if not math.isfinite(a):
            return 1.0
        if tau <= t_up:
            return self.speed[k] + a * tau
        if tau <= t_up + t_cruise:
            return peak
        return max(peak - a * (tau - t_up - t_cruise), 0.0)


def path_timing(joint_path, v_max, a_max=None, speed_scale: float = 0.3, *, stop_rows=(), robot=None,
                tool_speed: float = 0.25, tool_turn_rate: float = 1.0) -> TimedPath:
    """The time law of ``joint_path`` (N, 7) rad as a ``TimedPath`` (see the module's docstring).

    ``v_max`` (7,) rad/s are the hardware joint speed limits, scaled by ``speed_scale`` in (0, 1];
    ``a_max`` (7,) rad/s^2 are used as given (scale them yourself). ``stop_rows`` are rows where the arm
    must be at rest (only meaningful with ``a_max``; the ends always are). ``robot`` (a ``Panda``) enables
    the tool's speed caps ``tool_speed`` (m/s) and ``tool_turn_rate`` (rad/s).
    """
    path = np.asarray(joint_path, dtype=float)
    if path.ndim != 2 or len(path) < 1:
        raise ValueError(f"joint_path must be (N, joints) with N >= 1, got shape {path.shape}")
    if not 0.0 < speed_scale <= 1.0:
        raise ValueError(f"speed_scale must be in (0, 1], got {speed_scale}")
    v_lim = speed_scale * np.broadcast_to(np.asarray(v_max, dtype=float), path.shape[1:])
    if np.any(v_lim <= 0):
        raise ValueError("joint speed limits must be positive")
    n = len(path)
    dq = np.abs(np.diff(path, axis=0))  # (N-1, 7)
    ds = (dq / v_lim).max(axis=1) if n > 1 else np.zeros(0)
    if robot is not None and n > 1:
        if tool_speed <= 0 or tool_turn_rate <= 0:
            raise ValueError("tool_speed and tool_turn_rate must be positive")
        poses = [robot.fk(q) for q in path]
        for k in range(n - 1):
            R = poses[k][:3, :3].T @ poses[k + 1][:3, :3]
            angle = math.acos(min(1.0, max(-1.0, 0.5 * (np.trace(R) - 1.0))))
            dist = float(np.linalg.norm(poses[k + 1][:3, 3] - poses[k][:3, 3]))
            ds[k] = max(ds[k], dist / tool_speed, angle / tool_turn_rate)

    speed = np.ones(n)
    speed[0] = speed[-1] = 0.0
    if a_max is None:
        accel = np.full(n - 1, np.inf)
        # Without an acceleration limit the arm is at full speed along every segment.
        speed[:] = 1.0
        times = np.concatenate([[0.0], np.cumsum(ds)])
        return TimedPath(path, times, ds, speed, accel)

    a_lim = np.broadcast_to(np.asarray(a_max, dtype=float), path.shape[1:])
    if np.any(a_lim <= 0):
        raise ValueError("joint acceleration limits must be positive")
    for r in stop_rows:
        if not 0 <= int(r) < n:
            raise ValueError(f"stop row {r} is outside the path's {n} rows")
        speed[int(r)] = 0.0
    # Path acceleration bound per segment: joint j accelerates at dq_j / ds * sddot.
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(dq > 0, a_lim * ds[:, None] / dq, np.inf)
    accel = ratio.min(axis=1) if n > 1 else np.zeros(0)
    accel = np.where(np.isfinite(accel), accel, 1e12)  # a zero-length segment: nothing limits it
    # Forward and backward passes bound the row speeds by what the neighbours can reach.
    for k in range(n - 1):
        speed[k + 1] = min(speed[k + 1], math.sqrt(speed[k] ** 2 + 2 * accel[k] * ds[k]))
    for k in range(n - 2, -1, -1):
        speed[k] = min(speed[k], math.sqrt(speed[k + 1] ** 2 + 2 * accel[k] * ds[k]))
    timed = TimedPath(path, np.zeros(n), ds, speed, accel)
    durations = np.zeros(n - 1)
    for k in range(n - 1):
        if ds[k] > 0:
            _, t_up, t_cruise, t_down = timed._phases(k)
            durations[k] = t_up + t_cruise + t_down
    timed.times = np.concatenate([[0.0], np.cumsum(durations)])
    return timed


def time_parametrise(joint_path, v_max, a_max=None, speed_scale: float = 0.3, **options) -> np.ndarray:
    """Times (N,) in seconds from the start at which each row of ``joint_path`` is reached.

    Same arguments as ``path_timing``; this returns only its ``times``.
    """
    return path_timing(joint_path, v_max, a_max, speed_scale, **options).times
