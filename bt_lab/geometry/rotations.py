"""Rotations and rigid transforms as plain numpy arrays.

Conventions
-----------
- A pose is a 4x4 homogeneous matrix ``G = [[R, p], [0, 1]]`` in metres; arrays of poses are ``(..., 4, 4)``.
- A quaternion is ``(w, x, y, z)`` with unit norm. ``quaternion_from_matrix`` returns the representative
  with ``w >= 0``.
- Every function broadcasts over leading dimensions.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "skew",
    "transform",
    "transform_inverse",
    "quaternion_from_matrix",
    "matrix_from_quaternion",
    "rotation_about",
]


def skew(v: np.ndarray) -> np.ndarray:
    """The 3x3 matrix ``v^`` such that ``v^ @ u == cross(v, u)``; broadcasts over ``(..., 3)``."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def transform(R: np.ndarray | None = None, p: np.ndarray | None = None) -> np.ndarray:
    """Build a 4x4 pose from a rotation matrix ``R`` (default I) and a position ``p`` (default 0)."""
    G = np.eye(4)
    if R is not None:
        G[:3, :3] = R
    if p is not None:
        G[:3, 3] = p
    return G


def transform_inverse(G: np.ndarray) -> np.ndarray:
    """Exact inverse of rigid transforms ``(..., 4, 4)``: ``[[R^T, -R^T p], [0, 1]]``."""
    G = np.asarray(G, dtype=float)
    R = G[..., :3, :3]
    p = G[..., :3, 3]
    out = np.zeros_like(G)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, p)
    out[..., 3, 3] = 1.0
    return out


def quaternion_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` as ``(w, x, y, z)`` with ``w >= 0`` from rotation matrices ``(..., 3, 3)``.

    Shepperd's method: of the four candidate formulas it uses the one whose pivot (``4 w^2``, ``4 x^2``, ...)
    is largest, so no square root of a small number is taken and the result is accurate at every angle,
    0 and pi included. No acos of the trace is involved.
    """
    R = np.asarray(R, dtype=float)
    shape = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    m00, m11, m22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    pivots = np.stack([m00 + m11 + m22, m00 - m11 - m22, -m00 + m11 - m22, -m00 - m11 + m22], axis=1)
    k = np.argmax(pivots, axis=1)
    s = np.sqrt(np.maximum(1.0 + pivots[np.arange(len(k)), k], 0.0)) * 2.0  # s = 4 * |q_k|
    q = np.empty((len(k), 4))
    d21 = R[:, 2, 1] - R[:, 1, 2]
    d02 = R[:, 0, 2] - R[:, 2, 0]
    d10 = R[:, 1, 0] - R[:, 0, 1]
    s01 = R[:, 0, 1] + R[:, 1, 0]
    s02 = R[:, 0, 2] + R[:, 2, 0]
    s12 = R[:, 1, 2] + R[:, 2, 1]
    i = k == 0
    q[i] = np.stack([0.25 * s[i], d21[i] / s[i], d02[i] / s[i], d10[i] / s[i]], axis=1)
    i = k == 1
    q[i] = np.stack([d21[i] / s[i], 0.25 * s[i], s01[i] / s[i], s02[i] / s[i]], axis=1)
    i = k == 2
    q[i] = np.stack([d02[i] / s[i], s01[i] / s[i], 0.25 * s[i], s12[i] / s[i]], axis=1)
    i = k == 3
    q[i] = np.stack([d10[i] / s[i], s02[i] / s[i], s12[i] / s[i], 0.25 * s[i]], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    return q.reshape(shape + (4,))


def matrix_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` from quaternions ``(..., 4)`` as ``(w, x, y, z)`` (normalised first)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def rotation_about(axis: ArrayLike, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` radians about the unit ``axis`` (right-hand rule), by Rodrigues' formula."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    K = skew(axis)
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)
