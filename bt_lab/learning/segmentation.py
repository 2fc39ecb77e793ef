"""Filtering and constant-screw segmentation of a demonstration (docs/geometry.md).

A segment ``[s, e]`` of poses ``g_s .. g_e`` is a constant screw when every intermediate pose ``g_k``
(``s < k < e``) lies near the ScLERP curve ``c(t) = exp(t log(g_e g_s^-1)) g_s``: with ``t_k`` the curve
parameter nearest ``p_k`` in position, ``|p(c(t_k)) - p_k| <= eps_p`` (m) and
``chord(c(t_k), g_k) <= eps_phi`` (quaternion chord). That is the *defining property*.

``segment`` grows each segment greedily from its start and ends it at a pose ``e`` for which the property
holds while it fails for ``e + 1`` (galloping then bisection, so a long segment costs O(log n) checks).
The one exception to "nearest in position": a candidate whose tool point travels less than
``STATIONARY_TOOL_M`` (2 mm, twice a hand's tremor) is a turn in place, and its ``t_k`` is the parameter
nearest in orientation. Nothing in it depends on the sampling rate: a pause or a dense recording adds
intermediate poses that sit on the curve, so it adds no segments. Only motion that runs forward and then
back along the screw by more than ``eps_p`` (or ``eps_phi``) breaks a segment besides the distances, measured
as distance travelled backwards along the curve, never by comparing consecutive ``t_k``.

Everything is computed from relative quantities, so left-multiplying every pose by one rigid transform
(a change of world frame) gives the same indices.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from bt_lab.geometry import quaternion_from_matrix

__all__ = ["filter_poses", "segment", "segment_property", "nearest_on_screw"]

_GRID = np.linspace(0.0, 1.0, 17)
#: Newton steps after the grid: the grid cell is 1/16 of the curve and the distance is quadratic in the
#: error of t near the minimum, so one step leaves an error far below eps_p.
NEWTON_STEPS = 1
#: Below this rotation (rad) a candidate screw is treated as a pure translation.
_TRANSLATION = 1e-9
#: A candidate whose tool point travels less than this (m) is a turn in place: ``t_k`` is then the
#: parameter nearest in orientation, because a human hand's ~1 mm tremor would decide the position-nearest.
STATIONARY_TOOL_M = 2e-3


def filter_poses(poses, delta_p: float = 0.005, delta_phi: float = 0.01) -> np.ndarray:
    """Indices of the poses kept: the first, then each pose that moved at least ``delta_p`` (m) or turned
    at least ``delta_phi`` (quaternion chord) from the last pose kept, and always the last pose."""
    poses = np.asarray(poses, dtype=float)
    n = len(poses)
    if n == 0:
        return np.zeros(0, dtype=int)
    # The test is sequential (distance from the last pose kept), so loop, in plain floats: per-pose numpy
    # calls would cost more than the arithmetic. For unit quaternions the chord^2 is 2 - 2 |q1 . q2|.
    P = poses[:, :3, 3].tolist()
    Q = quaternion_from_matrix(poses[:, :3, :3]).tolist()
    dp2_min = delta_p * delta_p
    dot_max = 1.0 - 0.5 * delta_phi * delta_phi
    kept = [0]
    (x0, y0, z0), (w0, a0, b0, c0) = P[0], Q[0]
    for k in range(1, n):
        x, y, z = P[k]
        w, a, b, c = Q[k]
        dx, dy, dz = x - x0, y - y0, z - z0
        if dx * dx + dy * dy + dz * dz >= dp2_min or abs(w * w0 + a * a0 + b * b0 + c * c0) <= dot_max:
            kept.append(k)
            (x0, y0, z0), (w0, a0, b0, c0) = (x, y, z), (w, a, b, c)
    if kept[-1] != n - 1:
        kept.append(n - 1)
    return np.asarray(kept, dtype=int)


def _cross3(a, b) -> list[float]:
    """Cross product of two 3-vectors given as sequences of floats (np.cross costs ~40 us a call here)."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return [a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array(_cross3(a.tolist(), b.tolist()))


class _Screw:
    """The ScLERP curve from pose ``G_s`` to ``G_e``, evaluated in closed form for positions and quaternions."""

    __slots__ = ("q", "lin", "theta", "omega", "a1", "a2b1", "b2", "basis", "speed", "qs")

    def __init__(self, G_s: pin.SE3, G_e: pin.SE3, q_s: np.ndarray):
        xi = pin.log6(G_e * G_s.inverse()).vector  # spatial (lin, w) * theta, as in sclerp()
        self.q = G_s.translation
        self.lin = xi[:3]
        w = xi[3:]
        self.theta = math.sqrt(w.dot(w))
        self.qs = q_s
        if self.theta < _TRANSLATION:
            self.omega = None
            self.speed = math.sqrt(self.lin.dot(self.lin))
            return
        om = w / self.theta
        self.omega = om
        # p(t) = q + t lin + sin(phi) W q + (1 - cos phi)(W^2 q + W lin / theta) + (phi - sin phi) W^2 lin / theta
        # (built in plain floats: for a handful of 3-vectors numpy's per-call cost outweighs the arithmetic)
        o, q, lin, th = om.tolist(), self.q.tolist(), self.lin.tolist(), self.theta
        Wq = _cross3(o, q)
        W2q = _cross3(o, Wq)
        Wl = [x / th for x in _cross3(o, lin)]
        W2l = _cross3(o, Wl)
        a2b1 = [a + b for a, b in zip(W2q, Wl)]
        self.basis = np.array([lin, Wq, a2b1, W2l])  # rows multiply (t, sin, 1 - cos, phi - sin)
        self.a1, self.a2b1, self.b2 = self.basis[1], self.basis[2], self.basis[3]
        # the tool point moves at constant speed |lin + w x q| along a screw
        v = [a + th * b for a, b in zip(lin, Wq)]
        self.speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])

    def positions(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        if self.omega is None:
            return self.q + t[..., None] * self.lin
        phi = t * self.theta
        s = np.sin(phi)
        B = np.empty(t.shape + (4,))
        B[..., 0] = t
        B[..., 1] = s
        B[..., 2] = 1.0 - np.cos(phi)
        B[..., 3] = phi - s
        return self.q + B @ self.basis

    def with_derivatives(self, t: np.ndarray):
        """Positions and their first and second derivatives in ``t``, sharing one sin/cos."""
        if self.omega is None:
            p = self.q + t[..., None] * self.lin
            return p, np.broadcast_to(self.lin, p.shape), np.zeros(p.shape)
        th = self.theta
        phi = t * th
        s, c = np.sin(phi), np.cos(phi)
        B = np.empty((3,) + t.shape + (4,))
        B[0, ..., 0] = t
        B[0, ..., 1] = s
        B[0, ..., 2] = 1.0 - c
        B[0, ..., 3] = phi - s
        B[1, ..., 0] = 1.0
        B[1, ..., 1] = th * c
        B[1, ..., 2] = th * s
        B[1, ..., 3] = th - th * c
        th2 = th * th
        B[2, ..., 0] = 0.0
        B[2, ..., 1] = -th2 * s
        B[2, ..., 2] = th2 * c
        B[2, ..., 3] = th2 * s
        out = B @ self.basis
        return out[0] + self.q, out[1], out[2]

    def quaternions(self, t: np.ndarray) -> np.ndarray:
        """Quaternions (w, x, y, z) of the curve's orientation at ``t``: ``q_rel(t) * q_s``."""
        if self.omega is None:
            return np.broadcast_to(self.qs, t.shape + (4,))
        half = 0.5 * self.theta * t
        w1 = np.cos(half)[..., None]
        v1 = np.sin(half)[..., None] * self.omega
        w2, v2 = self.qs[0], self.qs[1:]
        w = w1[..., 0] * w2 - v1 @ v2
        v = w1 * v2 + w2 * v1 + np.sin(half)[..., None] * _cross(self.omega, v2)
        return np.concatenate([w[..., None], v], axis=-1)


def nearest_on_screw(screw: _Screw, P: np.ndarray) -> np.ndarray:
    """For positions ``P`` (K, 3), the curve parameters ``t`` in [0, 1] of the nearest curve points.

    A 17-point grid picks the basin, then three Newton steps on ``|p(t) - p_k|^2`` refine it (clipped to
    the grid cell), all vectorised over the K positions."""
    if screw.omega is None:
        L2 = float(screw.lin @ screw.lin)
        if L2 == 0.0:
            return np.zeros(len(P))
        return np.clip((P - screw.q) @ screw.lin / L2, 0.0, 1.0)
    grid_p = screw.positions(_GRID)  # (G, 3)
    d2 = (grid_p * grid_p).sum(axis=1)[None, :] - 2.0 * (P @ grid_p.T)  # |p_k - g|^2 - |p_k|^2
    t = _GRID[np.argmin(d2, axis=1)]
    lo = np.maximum(t - _GRID[1], 0.0)
    hi = np.minimum(t + _GRID[1], 1.0)
    for _ in range(NEWTON_STEPS):
        p, d1, dd = screw.with_derivatives(t)
        r = p - P
        g = np.einsum("ij,ij->i", r, d1)
        h = np.einsum("ij,ij->i", d1, d1) + np.einsum("ij,ij->i", r, dd)
        step = np.divide(g, h, out=np.zeros_like(g), where=h > 1e-12)
        t = np.clip(t - step, lo, hi)
    return t


def segment_property(poses, quats, s: int, e: int, eps_p: float, eps_phi: float, se3=None) -> bool:
    """Whether ``[s, e]`` is a constant-screw segment (the defining property plus the backward-travel guard).

    ``quats`` are the poses' quaternions; ``se3`` optionally the poses as ``pin.SE3`` (a cache)."""
    if e - s < 2:
        return True
    Gs = se3[s] if se3 is not None else pin.SE3(poses[s])
    Ge = se3[e] if se3 is not None else pin.SE3(poses[e])
    screw = _Screw(Gs, Ge, quats[s])
    P = poses[s + 1:e, :3, 3]
    Qk = quats[s + 1:e]
    if screw.speed < STATIONARY_TOOL_M and screw.omega is not None:
        # A turn in place (a knob): the tool point travels less than the hand's tremor, so position cannot
        # place t_k (the tremor would); the orientation does.
        t = _nearest_in_rotation(screw, Qk)
    else:
        t = nearest_on_screw(screw, P)
    r = screw.positions(t) - P
    if np.einsum("ij,ij->i", r, r).max() > eps_p * eps_p:
        return False
    # For unit quaternions min(|a - b|, |a + b|)^2 = 2 - 2 |a . b|: chord > eps_phi <=> |a . b| < 1 - eps_phi^2 / 2
    dots = np.abs(np.einsum("ij,ij->i", screw.quaternions(t), Qk))
    if dots.min() < 1.0 - 0.5 * eps_phi * eps_phi:
        return False
    # Backward travel along the curve: from the furthest parameter reached so far back to t_k.
    back = np.maximum.accumulate(t) - t
    if screw.speed * back.max() > eps_p:
        return False
    if screw.omega is not None and 2 * np.sin(0.25 * screw.theta * back.max()) > eps_phi:
        return False
    return True


def _nearest_in_rotation(screw: _Screw, Qk: np.ndarray) -> np.ndarray:
    grid_q = screw.quaternions(_GRID)  # (G, 4)
    dots = np.abs(Qk @ grid_q.T)
    i = np.argmax(dots, axis=1)
    fine = np.linspace(-1.0 / 16, 1.0 / 16, 33)
    t = np.clip(_GRID[i][:, None] + fine[None, :], 0.0, 1.0)  # (K, 33)
    qf = screw.quaternions(t)  # (K, 33, 4)
    j = np.argmax(np.abs((qf * Qk[:, None, :]).sum(axis=2)), axis=1)
    return t[np.arange(len(t)), j]


def segment(poses, eps_p: float = 0.01, eps_phi: float = 0.15) -> list[int]:
    """End index of each constant-screw segment of ``poses`` (n, 4, 4); the last is always ``n - 1``.

    Each segment starts where the last one ended. Deterministic, invariant to a change of world frame."""
    poses = np.asarray(poses, dtype=float)
    n = len(poses)
    if n == 0:
        return []
    if n == 1:
        return [0]
    quats = quaternion_from_matrix(poses[:, :3, :3])
    se3 = [pin.SE3(G) for G in poses]
    ends: list[int] = []
    s = 0
    while s < n - 1:
        # Galloping: double the step while the property holds, then bisect the last gap.
        good, step = s + 1, 1  # two consecutive poses always make a segment
        bad = None
        while True:
            cand = min(s + step * 2, n - 1)
            if cand == good:
                break
            if segment_property(poses, quats, s, cand, eps_p, eps_phi, se3):
                good, step = cand, step * 2
                if good == n - 1:
                    break
            else:
                bad = cand
                break
        if bad is not None:
            while bad - good > 1:
                mid = (good + bad) // 2
                if segment_property(poses, quats, s, mid, eps_p, eps_phi, se3):
                    good = mid
                else:
                    bad = mid
        ends.append(good)
        s = good
    return ends
