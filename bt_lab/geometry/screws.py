"""Screw displacements, the SE(3) exponential and logarithm, ScLERP, and distances between poses.

Conventions
-----------
- A pose is a 4x4 homogeneous matrix ``G = (R, p)`` in metres; the world frame is the robot base.
- A twist is written linear part first, ``xi = (v, omega)`` (pinocchio's Motion order). ``se3_exp(xi)`` is the
  matrix exponential of ``xi^``; ``se3_log(T)`` is its inverse with the rotation angle in ``[0, pi]``.
- Screw parameters of a displacement ``T = exp(xi^ theta)`` follow the paper (Chasles-Mozzi):
  ``omega`` a unit axis direction, ``m = r x omega`` the moment of the axis for a point ``r`` on it, pitch
  ``h = omega . v`` and magnitude ``theta``; the unit twist is ``xi = (m + h omega, omega)``. A pure
  translation has ``h = inf``, ``m = 0``, ``theta = |p|``, ``omega = p / |p|`` and unit twist ``(omega, 0)``.
- ScLERP is the paper's spatial form ``G(tau) = exp(tau log(G_f G_i^-1)) G_i``, ``tau`` in ``[0, 1]``.
  The logarithm takes the rotation of angle ``<= pi``, i.e. the shorter way round (the dual quaternion with
  ``w >= 0``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .rotations import quaternion_from_matrix, skew, transform_inverse

__all__ = [
    "ScrewParameters",
    "screw_parameters",
    "transform_from_screw",
    "unit_twist",
    "se3_exp",
    "se3_log",
    "sclerp",
    "sclerp_twist",
    "position_distance",
    "rotation_distance",
]

#: Below this rotation angle (rad) a displacement is treated as a pure translation. It is the resolution of a
#: rotation matrix in double precision; above it, the paper's finite-pitch formulas hold and stay accurate.
PURE_TRANSLATION_ANGLE = 1e-12
#: Within this distance of pi (rad) the axis sign is ambiguous; it is then chosen so that the component of
#: ``omega`` with the largest magnitude is positive.
HALF_TURN_TOLERANCE = 1e-9
#: Below this angle (rad) the exponential uses its Taylor series (to t^6, exact to double precision there);
#: above it the closed forms lose no more than a few ulps.
SERIES_ANGLE = 1e-2


@dataclass(frozen=True)
class ScrewParameters:
    """The screw of a displacement: unit axis ``omega``, moment ``m`` (m), pitch ``h`` (m/rad, ``inf`` for a
    pure translation) and magnitude ``theta`` (rad, or metres for a pure translation)."""

    omega: np.ndarray
    m: np.ndarray
    h: float
    theta: float

    @property
    def is_translation(self) -> bool:
        return bool(np.isinf(self.h))

    @property
    def point(self) -> np.ndarray:
        """The point of the screw axis nearest the origin, ``omega x m`` (zero for a pure translation)."""
        return np.cross(self.omega, self.m)


def se3_log(T: np.ndarray) -> np.ndarray:
    """Twist coordinates ``(v, omega) * theta`` of the displacement ``T`` (pinocchio ``log6``), angle in [0, pi]."""
    return np.asarray(pin.log6(np.asarray(T, dtype=float)).vector)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """The SE(3) exponential of twists ``xi = (v, w)`` of shape ``(..., 6)``; returns ``(..., 4, 4)``.

    ``R = I + a W + b W^2`` and ``p = (I + b W + c W^2) v`` with ``a = sin t / t``, ``b = (1 - cos t) / t^2``,
    ``c = (t - sin t) / t^3`` and ``t = |w|``; below ``SERIES_ANGLE`` the coefficients are their Taylor series,
    so the result is accurate for any angle, zero included. Agrees with pinocchio's ``exp6`` to ~1e-15.
    """
    xi = np.asarray(xi, dtype=float)
    v = xi[..., :3]
    w = xi[..., 3:]
    t2 = np.einsum("...i,...i->...", w, w)
    t = np.sqrt(t2)
    small = t < SERIES_ANGLE
    ts = np.where(small, 1.0, t)
    t4 = t2 * t2
    t6 = t4 * t2
    a = np.where(small, 1.0 - t2 / 6.0 + t4 / 120.0 - t6 / 5040.0, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t2 / 24.0 + t4 / 720.0 - t6 / 40320.0, (1.0 - np.cos(ts)) / ts**2)
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t4 / 5040.0 - t6 / 362880.0, (ts - np.sin(ts)) / ts**3)
    W = skew(w)
    W2 = W @ W
    eye = np.eye(3)
    R = eye + a[..., None, None] * W + b[..., None, None] * W2
    V = eye + b[..., None, None] * W + c[..., None, None] * W2
    out = np.zeros(xi.shape[:-1] + (4, 4))
    out[..., :3, :3] = R
    out[..., :3, 3] = np.einsum("...ij,...j->...i", V, v)
    out[..., 3, 3] = 1.0
    return out


def _canonical_half_turn(omega: np.ndarray) -> np.ndarray:
    k = int(np.argmax(np.abs(omega)))
    return -omega if omega[k] < 0 else omega


def screw_parameters(T: np.ndarray) -> ScrewParameters:
    """Screw parameters ``(omega, m, h, theta)`` of the displacement ``T`` from the identity, as in the paper.

    The angle and axis come from pinocchio's quaternion-based ``log6`` (atan2 form, series near 0 and pi),
    never from the acos of the trace. At ``theta = pi`` (within ``HALF_TURN_TOLERANCE``) the axis sign is
    chosen so that its largest-magnitude component is positive, and ``v`` is recomputed for that sign from the
    paper's formula ``v = [(I - R) omega^ + theta omega omega^T]^-1 p``.
    """
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"screw_parameters expects one 4x4 pose, got shape {T.shape}")
    p = T[:3, 3]
    xi = se3_log(T)
    w = xi[3:]
    theta = float(np.linalg.norm(w))
    if theta < PURE_TRANSLATION_ANGLE:
        d = float(np.linalg.norm(p))
        omega = p / d if d > 0.0 else np.array([0.0, 0.0, 1.0])
        return ScrewParameters(omega=omega, m=np.zeros(3), h=float("inf"), theta=d)
    omega = w / theta
    v = xi[:3] / theta
    if np.pi - theta < HALF_TURN_TOLERANCE:
        flipped = _canonical_half_turn(omega)
        if flipped is not omega:
            omega = flipped
            R = T[:3, :3]
            A = (np.eye(3) - R) @ skew(omega) + theta * np.outer(omega, omega)
            v = np.linalg.solve(A, p)
    h = float(omega @ v)
    m = v - h * omega
    m -= (m @ omega) * omega  # once more: for tiny theta, v is huge and one projection leaves rounding along omega
    return ScrewParameters(omega=omega, m=m, h=h, theta=theta)


def unit_twist(s: ScrewParameters) -> np.ndarray:
    """The unit twist ``xi = (m + h omega, omega)``, or ``(omega, 0)`` for a pure translation."""
    if s.is_translation:
        return np.concatenate([s.omega, np.zeros(3)])
    return np.concatenate([s.m + s.h * s.omega, s.omega])


def transform_from_screw(s: ScrewParameters, theta: float | None = None) -> np.ndarray:
    """``exp(xi^ theta)`` for the screw ``s``; ``theta`` defaults to the screw's own magnitude."""
    return se3_exp(unit_twist(s) * (s.theta if theta is None else theta))


def sclerp_twist(G_i: np.ndarray, G_f: np.ndarray) -> np.ndarray:
    """The spatial twist ``log(G_f G_i^-1)`` (``(v, w) * theta``) that ScLERP scales by ``tau``.

    At a half turn it takes the same axis sign as ``screw_parameters``, so that ScLERP and the screw of
    the displacement always describe the same motion."""
    T = np.asarray(G_f, dtype=float) @ transform_inverse(G_i)
    xi = se3_log(T)
    if np.pi - np.linalg.norm(xi[3:]) < HALF_TURN_TOLERANCE:
        s = screw_parameters(T)
        xi = unit_twist(s) * s.theta
    return xi


def sclerp(G_i: np.ndarray, G_f: np.ndarray, tau):
    """Screw linear interpolation ``exp(tau log(G_f G_i^-1)) G_i`` between two poses.

    A float ``tau`` gives one 4x4 pose; an array of ``N`` values gives ``(N, 4, 4)``. ``tau = 0`` gives ``G_i``
    and ``tau = 1`` gives ``G_f``; in between, the motion is the constant screw from ``G_i`` to ``G_f``.
    """
    G_i = np.asarray(G_i, dtype=float)
    xi = sclerp_twist(G_i, G_f)
    tau_arr = np.asarray(tau, dtype=float)
    return se3_exp(tau_arr[..., None] * xi) @ G_i


def position_distance(G1: np.ndarray, G2: np.ndarray) -> np.ndarray | float:
    """Euclidean distance (m) between the positions of poses; broadcasts over ``(..., 4, 4)``."""
    d = np.linalg.norm(np.asarray(G1)[..., :3, 3] - np.asarray(G2)[..., :3, 3], axis=-1)
    return float(d) if np.ndim(d) == 0 else d


def rotation_distance(G1: np.ndarray, G2: np.ndarray) -> np.ndarray | float:
    """Quaternion chord ``min(|q1 - q2|, |q1 + q2|) = 2 sin(dtheta / 4)`` between the orientations of poses.

    ``dtheta`` is the angle of ``R1^T R2``. It has no unit and lies in ``[0, sqrt(2)]``; the paper's
    ``eps_phi = 0.15`` is this chord (about 0.300 rad). Accepts 4x4 poses or 3x3 rotations; broadcasts.
    """
    G1 = np.asarray(G1, dtype=float)
    G2 = np.asarray(G2, dtype=float)
    R1 = G1[..., :3, :3]
    R2 = G2[..., :3, :3]
    q1 = quaternion_from_matrix(R1)
    q2 = quaternion_from_matrix(R2)
    q1, q2 = np.broadcast_arrays(q1, q2)
    d = np.minimum(np.linalg.norm(q1 - q2, axis=-1), np.linalg.norm(q1 + q2, axis=-1))
    return float(d) if np.ndim(d) == 0 else d
