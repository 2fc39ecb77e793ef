"""A trajectory a Franka accepts: a planned joint path with its gripper stops, timed jerk-limited.

``trajectory(plan_or_joint_path, model="panda", speed_scale=0.3, events=()) -> Trajectory``

1. **Pieces.** The path is cut at its gripper events (the arm stands still while the gripper acts) and at
   its ends; nowhere else, so the arm flows through the planner's rows and through the joints between
   screw motions.
2. **Path.** Per piece, rows closer than ``row_tol_rad`` to the chord of their neighbours are dropped
   (Ramer-Douglas-Peucker in joint space): this removes the planner's tiny RMRC correction rows, whose
   direction changes made the old time law jerk. A natural cubic spline through the kept rows, over
   their joint-space chord length ``s`` (rad), is the geometric path ``p(s)``: twice continuously
   differentiable, with a piecewise-constant third derivative.
3. **Time law.** ``s(t)`` is jerk-limited: the piece is split into sub-segments; on each, constant
   bounds ``V, A, J`` on ``ds/dt, d2s/dt2, d3s/dt3`` are derived from the largest ``|p'|, |p''|, |p'''|``
   of each joint there, so that ``q' = p' s'``, ``q'' = p'' s'^2 + p' s''`` and
   ``q''' = p''' s'^3 + 3 p'' s' s'' + p' s'''`` stay within the model's limits times ``speed_scale``
   (and the tool point's speed within ``tool_speed``). Forward and backward passes pick the speeds at
   the sub-segment boundaries that an S-curve can reach; ruckig (the jerk-limited online trajectory
   generator franky uses) times each sub-segment from boundary speed to boundary speed, at zero
   acceleration at both ends. So velocity and acceleration are continuous and the jerk bounded.
4. **Check.** The result is sampled at 1 kHz and measured with ``bt_lab.robot.limits.check`` and
   against the planned tool polyline; if anything is over (it should not be: the bounds carry margins),
   the limits are lowered and the time law recomputed, and a tool deviation over ``tool_tol_m`` keeps
   more rows.

A ``Trajectory`` knows its ``duration`` (s, the arm's motion only: the gripper actions at ``stops`` take
what time the gripper takes), ``sample(rate_hz)``, ``q_at(t)`` / ``velocity_at(t)``, ``row_at(t)`` (the
fractional row of the planned path, for progress and for the simulated world) and ``pieces`` (start and
end times of the motions between stops).
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from ruckig import InputParameter, Result, Ruckig
from ruckig import Trajectory as _RuckigTrajectory

from .limits import RobotModel, check, robot_model

__all__ = ["GRIPPER_ACTIONS", "MotionPlan", "Trajectory", "TrajectoryError", "motion_parts", "trajectory",
           "tool_deviation"]

#: What a gripper event may ask for.
GRIPPER_ACTIONS = ("close", "open")

#: Design margins: the time law aims at this share of each limit, the checker then holds it to 1.0.
MARGIN = 0.95
#: The smallest speed scale: 1 % of the limits already makes a 1 s motion last about 30 s; far below it a
#: motion would last for days, and its 1 kHz check alone would exhaust the memory.
MIN_SPEED_SCALE = 0.01


class TrajectoryError(ValueError):
    """A joint path that cannot be timed (bad shape, non-finite rows, bad events)."""


# ---------------------------------------------------------------------------------------------------------
# the path: rows -> kept rows -> natural cubic spline over chord length
# ---------------------------------------------------------------------------------------------------------

def _rdp_keep(points: np.ndarray, tol: float) -> np.ndarray:
    """Indices of the rows Ramer-Douglas-Peucker keeps: every dropped row is within ``tol`` (Euclidean,
    rad) of the chord between the kept rows around it. First and last are always kept."""
    n = len(points)
    if n <= 2:
        return np.arange(n)
    keep = np.zeros(n, dtype=bool)
    keep[0] = keep[-1] = True
    stack = [(0, n - 1)]
    while stack:
        i, k = stack.pop()
        if k - i < 2:
            continue
        a, b = points[i], points[k]
        mid = points[i + 1:k]
        d = b - a
        dd = float(d @ d)
        if dd <= 1e-24:
            dist = np.linalg.norm(mid - a, axis=1)
        else:
            u = np.clip((mid - a) @ d / dd, 0.0, 1.0)
            dist = np.linalg.norm(mid - (a + u[:, None] * d), axis=1)
        far = int(np.argmax(dist))
        if dist[far] > tol:
            m = i + 1 + far
            keep[m] = True
            stack.append((i, m))
            stack.append((m, k))
    return np.flatnonzero(keep)


class _Spline:
    """A natural cubic spline ``p(s)`` through ``points`` (K, 7) at knots ``s`` (K,), with derivatives."""

    def __init__(self, s: np.ndarray, points: np.ndarray):
        self.s = s
        self.y = points
        k = len(s)
        self.m = np.zeros_like(points)  # second derivatives at the knots
        if k >= 3:
            h = np.diff(s)
            # Tridiagonal system for the interior second derivatives (natural ends: m = 0).
            diag = 2.0 * (h[:-1] + h[1:])
            rhs = 6.0 * ((points[2:] - points[1:-1]) / h[1:, None] - (points[1:-1] - points[:-2]) / h[:-1, None])
            sub = h[1:-1].copy()
            # Thomas algorithm.
            n = len(diag)
            c = np.zeros(n)
            d = np.zeros_like(rhs)
            c[0] = sub[0] / diag[0] if n > 1 else 0.0
            d[0] = rhs[0] / diag[0]
            for i in range(1, n):
                denom = diag[i] - sub[i - 1] * c[i - 1]
                c[i] = sub[i] / denom if i < n - 1 else 0.0
                d[i] = (rhs[i] - sub[i - 1] * d[i - 1]) / denom
            x = np.zeros_like(rhs)
            x[-1] = d[-1]
            for i in range(n - 2, -1, -1):
                x[i] = d[i] - c[i] * x[i + 1]
            self.m[1:-1] = x

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def _locate(self, s):
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.s[-1])
        i = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.s) - 2)
        return s, i

    def eval(self, s, order: int = 0) -> np.ndarray:
        """``p`` (order 0) or its ``order``-th derivative at ``s`` (scalar or (M,)), shape (..., 7)."""
        if len(self.s) == 1:
            base = self.y[0] if order == 0 else np.zeros(self.y.shape[1])
            return np.broadcast_to(base, np.shape(s) + (self.y.shape[1],)).copy()
        s, i = self._locate(s)
        s0, s1 = self.s[i], self.s[i + 1]
        h = (s1 - s0)[..., None]
        a = (s1 - s)[..., None]
        b = (s - s0)[..., None]
        y0, y1, m0, m1 = self.y[i], self.y[i + 1], self.m[i], self.m[i + 1]
        if order == 0:
            return (m0 * a**3 + m1 * b**3) / (6 * h) + (y0 / h - m0 * h / 6) * a + (y1 / h - m1 * h / 6) * b
        if order == 1:
            return (-m0 * a**2 + m1 * b**2) / (2 * h) + (y1 - y0) / h - (m1 - m0) * h / 6
        if order == 2:
            return (m0 * a + m1 * b) / h
        return np.broadcast_to((m1 - m0) / h, np.shape(b[..., 0]) + (self.y.shape[1],)).copy()

    def interval_bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per knot interval (K-1, 7): the exact maxima of ``|p'|``, ``|p''|``, ``|p'''|`` over it."""
        h = np.diff(self.s)[:, None]
        y0, y1, m0, m1 = self.y[:-1], self.y[1:], self.m[:-1], self.m[1:]
        d1_0 = (y1 - y0) / h - (2 * m0 + m1) * h / 6
        d1_1 = (y1 - y0) / h + (m0 + 2 * m1) * h / 6
        d1 = np.maximum(np.abs(d1_0), np.abs(d1_1))
        # p' is quadratic on the interval; its extremum is where p'' = 0, if inside.
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.where(m0 != m1, m0 / (m0 - m1), -1.0)  # fraction of the interval where p'' = 0
        inside = (x > 0) & (x < 1)
        d1_vertex = d1_0 + m0 * h * x - 0.5 * (m1 - m0) * h * x * x
        d1 = np.where(inside, np.maximum(d1, np.abs(d1_vertex)), d1)
        d2 = np.maximum(np.abs(m0), np.abs(m1))
        d3 = np.abs(m1 - m0) / h
        return d1, d2, d3


# ---------------------------------------------------------------------------------------------------------
# the time law along s: sub-segments with constant bounds, S-curve boundary speeds, ruckig per sub-segment
# ---------------------------------------------------------------------------------------------------------

def _scurve_distance(w0: float, w1: float, a: float, j: float) -> float:
    """Distance an S-curve covers changing speed from ``w0`` to ``w1`` at zero acceleration at both ends."""
    dv = abs(w1 - w0)
    if dv <= 0.0:
        return 0.0
    duration = dv / a + a / j if dv >= a * a / j else 2.0 * math.sqrt(dv / j)
    return 0.5 * (w0 + w1) * duration


def _reach(w0: float, d: float, v: float, a: float, j: float) -> float:
    """The largest speed in ``[w0, v]`` reachable from ``w0`` within distance ``d``."""
    if _scurve_distance(w0, v, a, j) <= d:
        return v
    lo, hi = w0, v
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if _scurve_distance(w0, mid, a, j) <= d:
            lo = mid
        else:
            hi = mid
    return lo


@dataclass
class _Segment:
    """One sub-segment's time law: ruckig's 7 phases from s0, starting at (piece) time t0."""

    t0: float
    s0: float
    duration: float
    phase_t: np.ndarray  # (8,) cumulative phase start times
    j: np.ndarray  # (7,)
    a: np.ndarray  # (8,)
    v: np.ndarray  # (8,)
    p: np.ndarray  # (8,)


@dataclass
class _Piece:
    """A motion between two stops: its spline, its time law, the planned rows it covers."""

    row0: int
    row1: int
    t0: float
    duration: float
    spline: _Spline
    segments: list[_Segment]
    knot_rows: np.ndarray  # the planned row index of each spline knot

    def s_state(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, ds/dt, d2s/dt2) at piece times ``tau`` (M,)."""
        tau = np.asarray(tau, dtype=float)
        if not self.segments:
            z = np.zeros_like(tau)
            return z, z, z
        starts = np.array([seg.t0 for seg in self.segments])
        k = np.clip(np.searchsorted(starts, tau, side="right") - 1, 0, len(self.segments) - 1)
        s = np.empty_like(tau)
        v = np.empty_like(tau)
        a = np.empty_like(tau)
        for idx in np.unique(k):
            seg = self.segments[idx]
            sel = k == idx
            local = np.clip(tau[sel] - seg.t0, 0.0, seg.duration)
            ph = np.clip(np.searchsorted(seg.phase_t, local, side="right") - 1, 0, 6)
            x = local - seg.phase_t[ph]
            jj, a0, v0, p0 = seg.j[ph], seg.a[ph], seg.v[ph], seg.p[ph]
            s[sel] = seg.s0 + p0 + v0 * x + 0.5 * a0 * x * x + jj * x**3 / 6.0
            v[sel] = v0 + a0 * x + 0.5 * jj * x * x
            a[sel] = a0 + jj * x
        return s, v, a


def _sub_segments(spline: _Spline, target_len: float) -> list[tuple[int, int]]:
    """Knot-interval ranges [i0, i1) grouped so that each spans at least ``target_len`` of s."""
    s = spline.s
    groups, start = [], 0
    for i in range(1, len(s)):
        if s[i] - s[start] >= target_len:
            groups.append((start, i))
            start = i
    if start < len(s) - 1:
        if groups and s[-1] - s[start] < 0.5 * target_len:
            groups[-1] = (groups[-1][0], len(s) - 1)
        else:
            groups.append((start, len(s) - 1))
    return groups


def _time_piece(spline: _Spline, limits: RobotModel, tool_rate: np.ndarray, tool_speed: float,
                target_len: float) -> tuple[list[_Segment], float]:
    """The jerk-limited time law of one piece (at rest at both ends): its segments and duration."""
    if spline.length <= 0.0:
        return [], 0.0
    d1, d2, d3 = spline.interval_bounds()
    groups = _sub_segments(spline, target_len)
    v_lim, a_lim, j_lim = limits.v_max, limits.a_max, limits.j_max
    V, A, J, D = [], [], [], []
    for i0, i1 in groups:
        D1, D2, D3 = d1[i0:i1].max(axis=0), d2[i0:i1].max(axis=0), d3[i0:i1].max(axis=0)
        tool = float(tool_rate[i0:i1].max())
        with np.errstate(divide="ignore"):
            cap = min(
                float(np.min(np.where(D1 > 0, v_lim / D1, np.inf))),
                tool_speed / tool if tool > 0 else np.inf,
                float(np.min(np.where(D2 > 0, np.sqrt(0.5 * a_lim / D2), np.inf))),
                float(np.min(np.where(D3 > 0, np.cbrt(0.25 * j_lim / D3), np.inf))),
            )
        vv = cap if math.isfinite(cap) else 1.0
        with np.errstate(divide="ignore"):
            aa = float(np.min(np.where(D1 > 0, (a_lim - D2 * vv * vv) / D1, np.inf)))
            aa = aa if math.isfinite(aa) else 1.0
            for _ in range(30):
                jj = float(np.min(np.where(D1 > 0, (j_lim - D3 * vv**3 - 3.0 * D2 * vv * aa) / D1, np.inf)))
                jj = jj if math.isfinite(jj) else 1.0
                if jj >= 0.25 * float(np.min(np.where(D1 > 0, j_lim / np.maximum(D1, 1e-12), np.inf))):
                    break
                aa *= 0.7
        V.append(vv)
        A.append(max(aa, 1e-9))
        J.append(max(jj, 1e-9))
        D.append(float(spline.s[i1] - spline.s[i0]))
    n = len(groups)
    w = np.zeros(n + 1)
    for b in range(1, n):
        w[b] = 0.98 * min(V[b - 1], V[b])
    for b in range(n):  # forward: what can be reached accelerating from the left
        w[b + 1] = min(w[b + 1], _reach(w[b], D[b], V[b], A[b], J[b]))
    for b in range(n - 1, -1, -1):  # backward: what can still brake to the right
        w[b] = min(w[b], _reach(w[b + 1], D[b], V[b], A[b], J[b]))
    w *= 0.999
    w[0] = w[-1] = 0.0
    otg = Ruckig(1)
    inp = InputParameter(1)
    segments, t, s0 = [], 0.0, 0.0
    for b in range(n):
        out = _RuckigTrajectory(1)
        inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [float(w[b])], [0.0]
        inp.target_position, inp.target_velocity, inp.target_acceleration = [D[b]], [float(w[b + 1])], [0.0]
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [V[b]], [A[b]], [J[b]]
        result = otg.calculate(inp, out)
        if result not in (Result.Working, Result.Finished):
            raise TrajectoryError(f"ruckig could not time sub-segment {b} ({result})")
        prof = out.profiles[0][0]
        if prof.brake.duration > 0:
            raise TrajectoryError(f"ruckig needed a brake phase in sub-segment {b}")
        phase_t = np.concatenate([[0.0], np.cumsum(prof.t)])
        seg = _Segment(t, s0, float(out.duration), phase_t, np.array(prof.j), np.array(prof.a),
                       np.array(prof.v), np.array(prof.p))
        segments.append(seg)
        t += float(out.duration)
        s0 += D[b]
    return segments, t


# ---------------------------------------------------------------------------------------------------------
# the public object
# ---------------------------------------------------------------------------------------------------------

@dataclass
class Trajectory:
    """A timed joint trajectory (see the module docstring). Times are seconds from its start.

    ``joint_path`` (N, 7) the planned rows; ``events`` ((row, action), ...) the gripper events;
    ``stops`` the times (s) at which the arm stands at each event's row (one per event, in order);
    ``pieces`` the (start, end) times of each motion between stops; ``model`` the ``RobotModel`` whose
    limits times ``speed_scale`` it keeps; ``compute_s`` how long it took to compute.
    """

    joint_path: np.ndarray
    events: tuple
    model: RobotModel
    speed_scale: float
    _pieces: list[_Piece] = field(repr=False)
    compute_s: float = 0.0

    @property
    def duration(self) -> float:
        if not self._pieces:
            return 0.0
        last = self._pieces[-1]
        return float(last.t0 + last.duration)

    @property
    def stops(self) -> tuple[float, ...]:
        times = []
        for row, _ in self.events:
            times.append(self.time_at_row(row))
        return tuple(times)

    @property
    def pieces(self) -> tuple[tuple[float, float], ...]:
        return tuple((p.t0, p.t0 + p.duration) for p in self._pieces)

    @property
    def piece_rows(self) -> tuple[tuple[int, int], ...]:
        return tuple((p.row0, p.row1) for p in self._pieces)

    def time_at_row(self, row: int) -> float:
        """When the arm reaches a piece's end row ``row`` (an event row or the last row)."""
        for p in self._pieces:
            if p.row1 == row or (p.row0 == row and p.row1 == row):
                return float(p.t0 + p.duration)
            if p.row0 == row:
                return float(p.t0)
        return 0.0 if row == 0 else self.duration

    def _piece_index(self, t: np.ndarray) -> np.ndarray:
        starts = np.array([p.t0 for p in self._pieces])
        return np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self._pieces) - 1)

    def _state(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, dq, piece-local s) at times ``t`` (M,)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        q = np.empty((len(t), 7))
        dq = np.zeros((len(t), 7))
        srow = np.zeros(len(t))
        if not self._pieces:
            q[:] = self.joint_path[0]
            return q, dq, srow
        k = self._piece_index(t)
        for idx in np.unique(k):
            piece = self._pieces[idx]
            sel = k == idx
            tau = np.clip(t[sel] - piece.t0, 0.0, piece.duration)
            s, sd, _ = piece.s_state(tau)
            q[sel] = piece.spline.eval(s)
            dq[sel] = piece.spline.eval(s, 1) * sd[:, None]
            srow[sel] = np.interp(s, piece.spline.s, piece.knot_rows)
        return q, dq, srow

    def sample(self, rate_hz: float = 1000.0) -> tuple[np.ndarray, np.ndarray]:
        """``(t, q)``: times (N,) s at ``rate_hz`` from 0 through the end (the last sample at the end,
        rounded up to a whole period), and joint angles (N, 7) rad."""
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        dt = 1.0 / float(rate_hz)
        n = int(math.ceil(self.duration / dt - 1e-9)) + 1
        t = np.arange(n) * dt
        return t, self._state(t)[0]

    def q_at(self, t: float) -> np.ndarray:
        return self._state([t])[0][0]

    def velocity_at(self, t: float) -> np.ndarray:
        return self._state([t])[1][0]

    def row_at(self, t: float) -> float:
        """The fractional planned row at time ``t`` (progress; which rows the arm has passed)."""
        if not self._pieces:
            return 0.0
        if t >= self.duration:
            return float(len(self.joint_path) - 1)
        return float(self._state([max(t, 0.0)])[2][0])

    def tool_deviation_m(self, robot, rate_hz: float = 1000.0) -> float:
        """Largest distance (m) of the tool point, sampled at ``rate_hz``, from the polyline of the
        planned rows' tool points (``robot`` a ``Panda`` for the kinematics)."""
        return tool_deviation(self.sample(rate_hz)[1], self.joint_path, robot)


def _tool_points(robot, qs: np.ndarray) -> np.ndarray:
    return np.array([robot.fk_se3(q).translation for q in qs])


def _polyline_distance(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance (M,) of each point (M, 3) from the polyline ``poly`` (K, 3)."""
    if len(poly) == 1:
        return np.linalg.norm(points - poly[0], axis=1)
    a, b = poly[:-1], poly[1:]
    d = b - a
    dd = np.maximum((d * d).sum(axis=1), 1e-30)
    best = np.full(len(points), np.inf)
    for start in range(0, len(points), 2048):
        chunk = points[start:start + 2048]
        u = np.clip(((chunk[:, None, :] - a[None]) * d[None]).sum(axis=2) / dd[None], 0.0, 1.0)
        closest = a[None] + u[..., None] * d[None]
        best[start:start + 2048] = np.linalg.norm(chunk[:, None, :] - closest, axis=2).min(axis=1)
    return best


def _banded_deviation(traj: Trajectory, t: np.ndarray, q: np.ndarray, path: np.ndarray, robot,
                      band: int = 3) -> float:
    """``tool_deviation`` for the trajectory's own samples: each sample is compared only with the polyline
    segments within ``band`` rows of the row it is at (``row_at``), not with all of them."""
    poly = _tool_points(robot, path)
    pts = _tool_points(robot, q)
    rows = traj._state(t)[2]
    n = len(poly) - 1
    base = np.clip(np.floor(rows).astype(int), 0, n - 1)
    idx = np.clip(base[:, None] + np.arange(-band, band + 1)[None, :], 0, n - 1)  # (M, 2 band + 1)
    a, b = poly[idx], poly[idx + 1]
    d = b - a
    dd = np.maximum((d * d).sum(axis=2), 1e-30)
    u = np.clip(((pts[:, None, :] - a) * d).sum(axis=2) / dd, 0.0, 1.0)
    dist = np.linalg.norm(pts[:, None, :] - (a + u[..., None] * d), axis=2).min(axis=1)
    return float(dist.max()) if len(dist) else 0.0


def tool_deviation(q_samples: np.ndarray, joint_path: np.ndarray, robot) -> float:
    """Largest distance (m) of the tool points of ``q_samples`` from the polyline of ``joint_path``'s."""
    poly = _tool_points(robot, np.asarray(joint_path, dtype=float))
    pts = _tool_points(robot, np.asarray(q_samples, dtype=float))
    return float(_polyline_distance(pts, poly).max()) if len(pts) else 0.0


@runtime_checkable
class MotionPlan(Protocol):
    """What a backend and ``trajectory`` take besides a bare joint path: a ``bt_lab.robot.planner.Plan``
    (its ``joint_path``, ``events``, ``success`` and ``message``/``failure`` when it failed)."""

    success: bool
    joint_path: np.ndarray
    events: list[tuple[int, str]]
    message: str
    failure: str | None


def motion_parts(plan_or_joint_path, events=()) -> tuple[np.ndarray, tuple[tuple[int, str], ...]]:
    """(joint path, gripper events sorted by row) of a motion: a ``MotionPlan`` brings its own events
    (``events`` given override them), a bare joint path takes ``events``. The one place a motion is taken
    apart: ``trajectory`` and every robot backend (``bt_lab.robot.backends``) call it.

    ``TrajectoryError`` for a failed plan, an event that is not ``(row, "close" | "open")`` or a row outside
    the path. The path is returned as given (the callers check its shape and values their own way)."""
    if isinstance(plan_or_joint_path, MotionPlan):
        plan = plan_or_joint_path
        if not plan.success:
            raise TrajectoryError(f"refusing a failed plan: {plan.message or plan.failure}")
        path = plan.joint_path
        events = list(events) or list(plan.events)
    else:
        path = plan_or_joint_path
    n = len(np.atleast_2d(np.asarray(path)))
    checked = []
    for event in events:
        try:
            row, action = event
            row = int(row)
        except (TypeError, ValueError):
            raise TrajectoryError(f"a gripper event is (row, 'close' | 'open'), got {event!r}") from None
        if action not in GRIPPER_ACTIONS:
            raise TrajectoryError(f"unknown gripper action {action!r} at row {row}; expected 'close' or 'open'")
        if not 0 <= row < n:
            raise TrajectoryError(f"gripper event {action!r} at row {row} is outside the path's {n} rows")
        checked.append((row, str(action)))
    checked.sort(key=lambda e: e[0])  # stable: two events at one row keep their order
    return path, tuple(checked)


def _checked_path(path) -> np.ndarray:
    path = np.asarray(path, dtype=float)
    if path.ndim == 1:
        path = path[None, :]
    if path.ndim != 2 or path.shape[1] != 7 or len(path) == 0:
        raise TrajectoryError(f"a joint path must be (N, 7) with N >= 1, got shape {path.shape}")
    if not np.all(np.isfinite(path)):
        raise TrajectoryError("the joint path has non-finite values")
    return path


def trajectory(plan_or_joint_path, model="panda", speed_scale: float = 0.3, events=(), *, robot=None,
               tool_speed: float = 0.25, tool_tol_m: float = 1e-3, row_tol_rad: float = 2e-3,
               sub_segment_rad: float = 0.01, corner_rad: float = 1e-2, verify: bool = True) -> Trajectory:
    """Time a planned joint path (a ``Plan`` brings its own events) into a ``Trajectory`` (module docs).

    ``model`` "panda" | "fr3" | a ``RobotModel``; ``speed_scale`` in [0.01, 1] scales its velocity,
    acceleration and jerk limits; ``events`` (row, "close" | "open") are where the arm stops for the
    gripper. ``robot`` (a ``Panda``, made when None) gives the kinematics for the tool speed cap
    ``tool_speed`` (m/s) and the tool deviation bound ``tool_tol_m`` (m); ``row_tol_rad`` is the
    row-dropping tolerance. With ``verify`` the 1 kHz samples are checked and the law tightened until
    every fraction is at most 1.0 and the tool stays within ``tool_tol_m`` (a ``TrajectoryError`` when six
    attempts cannot bring the fractions to 1.0; the deviation is then as near as they got), and for bad
    input (shape, non-finite rows, events, speed scale).
    """
    started = _time.perf_counter()
    if not MIN_SPEED_SCALE <= speed_scale <= 1.0:
        raise TrajectoryError(f"speed_scale must be in [{MIN_SPEED_SCALE:g}, 1], got {speed_scale:g}")
    base = robot_model(model)
    path, events = motion_parts(plan_or_joint_path, events)
    path = _checked_path(path)
    if robot is None:
        robot = _default_robot()
    cut = sorted({0, len(path) - 1} | {r for r, _ in events})
    tol, factor, corner = row_tol_rad, MARGIN, corner_rad
    over, deviation = 0.0, 0.0
    for _attempt in range(6):
        limits = base.scaled(speed_scale * factor)
        pieces, t = [], 0.0
        for row0, row1 in zip(cut[:-1], cut[1:]):
            piece = _build_piece(path, row0, row1, limits, robot, tool_speed * factor, tol, sub_segment_rad, t,
                                 corner)
            pieces.append(piece)
            t += piece.duration
        if not pieces:  # a one-row path: a zero-length piece holds the arm there
            pieces.append(_build_piece(path, 0, 0, limits, robot, tool_speed, tol, sub_segment_rad, 0.0))
        traj = Trajectory(path, events, base, float(speed_scale), pieces)
        if not verify or traj.duration <= 0.0:
            break
        ts, qs = traj.sample(1000.0)
        report = check(ts, qs, base, speed_scale)
        deviation = _banded_deviation(traj, ts[::5], qs[::5], path, robot) if len(path) > 1 else 0.0
        speed = _tool_speed_max(qs, robot, 1000.0)
        over = max(report.worst, speed / tool_speed)
        if over <= 1.0 and deviation <= tool_tol_m:
            break
        if over > 1.0:
            factor *= 0.9 / over
        if deviation > tool_tol_m:
            tol *= 0.5
            corner *= 0.5
    else:
        # Never hand over a trajectory outside the limits: a Franka's reflexes would stop it. The tool
        # deviation is kept as close to ``tool_tol_m`` as six attempts get it (a folded path may end a little
        # over): what the arm really sweeps is what the geometry pre-flight checks for collisions.
        if over > 1.0:
            raise TrajectoryError(f"the trajectory reaches {over:.3f} of the limits however it is timed")
    traj.compute_s = _time.perf_counter() - started
    return traj


_ROBOT = None


def _default_robot():
    global _ROBOT
    if _ROBOT is None:
        from .panda import Panda
        _ROBOT = Panda()
    return _ROBOT


def _tool_speed_max(qs: np.ndarray, robot, rate_hz: float, stride: int = 5) -> float:
    if len(qs) < 2:
        return 0.0
    pts = _tool_points(robot, qs[::stride])
    if len(pts) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).max() * rate_hz / stride)


def _anchor_corners(pts: np.ndarray, rows: np.ndarray, corner_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """The kept rows with anchor points added on both sides of each bend, on the straight joint-space
    segments, at ``h`` and ``2 h`` from the bend where ``h = corner_rad / angle``: the spline then turns
    within a neighbourhood that shrinks with the bend's angle, so it cannot swing wide of the rows."""
    if len(pts) < 3:
        return pts, rows
    seg = np.diff(pts, axis=0)
    length = np.linalg.norm(seg, axis=1)
    unit = seg / np.maximum(length, 1e-15)[:, None]
    cos = np.clip((unit[:-1] * unit[1:]).sum(axis=1), -1.0, 1.0)
    angle = np.arccos(cos)  # bend at interior point k + 1
    h = np.where(angle > 1e-9, corner_rad / np.maximum(angle, 1e-9), np.inf)
    out_p, out_r = [pts[0]], [rows[0]]
    for k in range(len(seg)):
        # anchors of the bend at point k (start of this segment) and at point k + 1 (its end)
        marks = []
        h0 = h[k - 1] if k >= 1 else np.inf
        h1 = h[k] if k < len(h) else np.inf
        for d in (h0, 2 * h0):
            if d < 0.4 * length[k]:
                marks.append(d / length[k])
        for d in (2 * h1, h1):
            if d < 0.4 * length[k]:
                marks.append(1.0 - d / length[k])
        for f in sorted(marks):
            out_p.append(pts[k] + f * seg[k])
            out_r.append(rows[k] + f * (rows[k + 1] - rows[k]))
        out_p.append(pts[k + 1])
        out_r.append(rows[k + 1])
    return np.array(out_p), np.array(out_r)


def _build_piece(path, row0, row1, limits, robot, tool_speed, tol, sub_segment_rad, t0,
                 corner_rad: float = 2e-4) -> _Piece:
    rows = path[row0:row1 + 1]
    # Drop repeated rows, then the rows RDP finds redundant.
    step = np.linalg.norm(np.diff(rows, axis=0), axis=1) if len(rows) > 1 else np.zeros(0)
    distinct = np.concatenate([[0], np.flatnonzero(step > 1e-10) + 1]) if len(rows) > 1 else np.array([0])
    if len(rows) > 1 and distinct[-1] != len(rows) - 1:
        distinct[-1] = len(rows) - 1
    keep = distinct[_rdp_keep(rows[distinct], tol)]
    pts, knot_rows = _anchor_corners(rows[keep], keep.astype(float), corner_rad)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]) if len(pts) > 1 \
        else np.zeros(1)
    spline = _Spline(s, pts)
    if len(pts) < 2 or spline.length <= 1e-12:
        return _Piece(row0, row1, t0, 0.0, _Spline(np.zeros(1), rows[-1:]), [], np.array([float(row1)]))
    # Tool speed per unit s, per knot interval: finite differences of FK on 4 points per interval.
    sub = np.linspace(0.0, 1.0, 5)
    grid = (spline.s[:-1, None] + np.diff(spline.s)[:, None] * sub[None]).ravel()
    tool = _tool_points(robot, spline.eval(grid)).reshape(len(spline.s) - 1, 5, 3)
    ds = (np.diff(spline.s)[:, None] * np.diff(sub)[None])
    rate = (np.linalg.norm(np.diff(tool, axis=1), axis=2) / np.maximum(ds, 1e-15)).max(axis=1) * 1.1
    segments, duration = _time_piece(spline, limits, rate, tool_speed, sub_segment_rad)
    return _Piece(row0, row1, t0, duration, spline, segments, row0 + knot_rows)
