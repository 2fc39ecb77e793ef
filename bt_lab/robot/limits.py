"""Franka's published joint limits per robot model, and a checker of sampled joint trajectories.

Two models: ``panda`` (Franka Emika Panda / FER, libfranka 0.9-era) and ``fr3`` (Franka Research 3). Each
``RobotModel`` carries the position (rad), velocity (rad/s), acceleration (rad/s^2) and jerk (rad/s^3)
limits of joints 1..7 and the Cartesian translation / rotation velocity limits, from Franka's robot and
interface specifications (``/docs`` of libfranka; the same tables as ``docs/robots.md``).

``check(t, q, model)`` measures a trajectory sampled at a constant rate the way libfranka sees it: the
joint velocity, acceleration and jerk from finite differences of the samples, each as a fraction of the
model's limit (1.0 = at the limit). It reports per joint and overall, with the sample time of the worst.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

import numpy as np

__all__ = ["MODELS", "LimitReport", "RobotModel", "check", "robot_model"]


@dataclass(frozen=True)
class RobotModel:
    """One Franka arm's limits, joints 1..7 (arrays of shape (7,)) and Cartesian maxima."""

    name: str
    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray
    j_max: np.ndarray
    tool_speed_max_m_s: float
    tool_turn_rate_max_rad_s: float

    def scaled(self, factor: float) -> RobotModel:
        """The same model with its velocity, acceleration and jerk limits times ``factor`` in (0, 1]
        (franky's ``relative_dynamics_factor``; positions are not scaled)."""
        if not 0.0 < factor <= 1.0:
            raise ValueError(f"a limit scale must be in (0, 1], got {factor}")
        return RobotModel(self.name, self.q_min, self.q_max, self.v_max * factor, self.a_max * factor,
                          self.j_max * factor, self.tool_speed_max_m_s * factor,
                          self.tool_turn_rate_max_rad_s * factor)

    def within(self, other: RobotModel) -> RobotModel:
        """The element-wise tighter of this model and ``other`` (a controller that applies its own table)."""
        return RobotModel(f"{self.name}&{other.name}", np.maximum(self.q_min, other.q_min),
                          np.minimum(self.q_max, other.q_max), np.minimum(self.v_max, other.v_max),
                          np.minimum(self.a_max, other.a_max), np.minimum(self.j_max, other.j_max),
                          min(self.tool_speed_max_m_s, other.tool_speed_max_m_s),
                          min(self.tool_turn_rate_max_rad_s, other.tool_turn_rate_max_rad_s))


def _a(*values) -> np.ndarray:
    array = np.array(values, dtype=float)
    array.setflags(write=False)
    return array


MODELS: dict[str, RobotModel] = {
    "panda": RobotModel(
        "panda",
        q_min=_a(-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973),
        q_max=_a(2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973),
        v_max=_a(2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100),
        a_max=_a(15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0),
        j_max=_a(7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0),
        tool_speed_max_m_s=1.7, tool_turn_rate_max_rad_s=2.5),
    "fr3": RobotModel(
        "fr3",
        q_min=_a(-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159),
        q_max=_a(2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159),
        v_max=_a(2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26),
        a_max=_a(10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0),
        j_max=_a(5000.0, 5000.0, 5000.0, 5000.0, 5000.0, 5000.0, 5000.0),
        tool_speed_max_m_s=3.0, tool_turn_rate_max_rad_s=2.5),
}


def robot_model(model: str | RobotModel) -> RobotModel:
    """The ``RobotModel`` named ``model`` ("panda" | "fr3"), or ``model`` itself; a ``ValueError`` with a
    suggestion for an unknown name."""
    if isinstance(model, RobotModel):
        return model
    try:
        return MODELS[str(model)]
    except KeyError:
        close = difflib.get_close_matches(str(model), MODELS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"unknown robot model {model!r}{hint}; expected one of {', '.join(MODELS)}") from None


@dataclass(frozen=True)
class LimitReport:
    """Worst fractions of the limits, per joint ((7,) arrays) and overall, from ``check``.

    ``velocity`` / ``acceleration`` / ``jerk`` are ``max |d^k q / dt^k| / limit`` per joint; ``position``
    is 1.0 where a sample leaves ``[q_min, q_max]`` (0 otherwise, per joint); ``worst`` is the largest of
    the three dynamic fractions, ``worst_kind`` which one, ``worst_joint`` (0-based) and ``worst_time_s``
    where it happened.
    """

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    position: np.ndarray
    worst: float
    worst_kind: str
    worst_joint: int
    worst_time_s: float

    @property
    def ok(self) -> bool:
        return self.worst <= 1.0 and not bool(np.any(self.position > 0))

    def line(self) -> str:
        return (f"worst {self.worst:.2f} of the {self.worst_kind} limit (joint {self.worst_joint + 1} at "
                f"{self.worst_time_s:.3f} s); v {self.velocity.max():.2f}, a {self.acceleration.max():.2f}, "
                f"j {self.jerk.max():.2f}")


def check(t, q, model="panda", speed_scale: float = 1.0) -> LimitReport:
    """Worst velocity, acceleration and jerk of the samples ``q`` (N, 7) rad at times ``t`` (N,) s as a
    fraction of ``model``'s limits times ``speed_scale``.

    The samples must be at a constant rate (as a 1 kHz command stream is). Derivatives are backward
    finite differences: ``(q[k] - q[k-1]) / dt``, then the same on the velocities and accelerations, as
    libfranka's discontinuity checks compute them. Before the first and after the last sample the arm is
    taken at rest (the samples are repeated), so a trajectory that starts or ends moving is caught.
    """
    limits = robot_model(model)
    t = np.asarray(t, dtype=float).ravel()
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != 7 or len(q) != len(t):
        raise ValueError(f"check needs t (N,) and q (N, 7), got {t.shape} and {q.shape}")
    if len(t) < 2:
        zero = np.zeros(7)
        return LimitReport(zero, zero, zero, zero, 0.0, "velocity", 0, float(t[0]) if len(t) else 0.0)
    steps = np.diff(t)
    dt = float(np.median(steps))
    if dt <= 0 or np.max(np.abs(steps - dt)) > 1e-6 * max(dt, 1e-9) + 1e-9:
        raise ValueError("check needs samples at a constant rate")
    padded = np.concatenate([np.repeat(q[:1], 3, axis=0), q, np.repeat(q[-1:], 3, axis=0)])
    v = np.diff(padded, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    j = np.diff(a, axis=0) / dt
    scale = float(speed_scale)
    fractions = {
        "velocity": np.abs(v) / (limits.v_max * scale),
        "acceleration": np.abs(a) / (limits.a_max * scale),
        "jerk": np.abs(j) / (limits.j_max * scale),
    }
    per_joint = {kind: f.max(axis=0) for kind, f in fractions.items()}
    kind = max(per_joint, key=lambda k: per_joint[k].max())
    row, joint = np.unravel_index(int(np.argmax(fractions[kind])), fractions[kind].shape)
    # Row r of the k-th difference of the padded samples ends at padded sample r + k, i.e. q[r + k - 3].
    order = {"velocity": 1, "acceleration": 2, "jerk": 3}[kind]
    sample = int(min(max(row + order - 3, 0), len(t) - 1))
    position = ((q < limits.q_min - 1e-9) | (q > limits.q_max + 1e-9)).any(axis=0).astype(float)
    return LimitReport(per_joint["velocity"], per_joint["acceleration"], per_joint["jerk"], position,
                       float(fractions[kind][row, joint]), kind, int(joint), float(t[sample]))
