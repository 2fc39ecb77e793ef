"""ScLERP with resolved motion rate control: joint paths whose tool pose stays on a constant-screw curve.

For a start configuration ``q_0`` with tool pose ``G_0 = FK(q_0)`` and a goal ``G_f``, the ideal curve is
``c(t) = exp(t xi) G_0`` with the spatial twist ``xi = log(G_f G_0^-1)``, ``t`` in ``[0, 1]``.

Unlike the reference implementation, which re-interpolates from wherever the tool happens to be (so the
motion stays only *near* a screw), this planner follows the original curve:

1. Advance the curve parameter by ``dt`` and take the target ``c(t + dt)``.
2. One damped-least-squares RMRC step towards it from the current configuration, with the body twist
   ``log(FK(q)^-1 c(t + dt))`` as the error (the full step, beta = 1: the tracking error is fed back).
3. Accept the new configuration only if its tool pose lies within ``path_tol_m`` and ``path_tol_chord`` of
   ``c(t + dt)``; otherwise reject it, halve ``dt`` and try again. Accepted steps grow ``dt`` again.
4. At ``t = 1`` keep stepping until the goal is within ``goal_tol_m`` and ``goal_tol_chord``.

Every configuration in the returned path was accepted, so the whole path is within the path tolerance of the
curve. Joint limits are enforced by clamping: a joint that would leave its range is stopped at the limit and
the remaining joints take up the task (the Panda is redundant); a null-space term pushes joints away from
their limits. Damping grows as the manipulability falls below ``singular_manipulability``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import eigenpy
import numpy as np
import pinocchio as pin

from .panda import Panda

__all__ = ["Plan", "plan_screw_motion", "plan_through", "FAILURES"]

FAILURES = ("joint_limit", "singularity", "unreachable", "not_converged")


@dataclass
class Plan:
    """A joint path and how it was found.

    ``joint_path`` is ``(N, 7)`` rad, the first row the start. ``iterations`` counts RMRC steps (each one
    forward-kinematics + Jacobian evaluation). ``failure`` is None or one of ``FAILURES``; ``failure_joint``
    names the joint for a joint-limit failure. ``max_deviation_m`` / ``max_deviation_chord`` are the largest
    distance (m) and quaternion chord between the planned tool pose and the ideal screw curve over the
    path; ``final_error_m`` / ``final_error_chord`` the remaining error at the goal. ``segment_ends`` holds,
    for a plan through several poses, the row of ``joint_path`` where each screw motion ends; ``events``
    (row, action) are things to do on reaching a row, e.g. a skill's gripper ``"close"`` / ``"open"``.
    """

    success: bool
    joint_path: np.ndarray
    iterations: int = 0
    failure: str | None = None
    failure_joint: str | None = None
    message: str = ""
    max_deviation_m: float = 0.0
    max_deviation_chord: float = 0.0
    final_error_m: float = float("nan")
    final_error_chord: float = float("nan")
    min_manipulability: float = float("inf")
    segment_ends: list[int] = field(default_factory=list)
    failed_segment: int | None = None
    events: list[tuple[int, str]] = field(default_factory=list)

    @property
    def q_end(self) -> np.ndarray:
        return self.joint_path[-1]

    def __bool__(self) -> bool:  # a plan is truthy when it succeeded
        return self.success


def _chord(angle: float) -> float:
    """Quaternion chord of a rotation angle: ``2 sin(angle / 4)``."""
    return 2.0 * np.sin(0.25 * angle)


def plan_screw_motion(
    robot: Panda,
    q_start,
    G_goal,
    *,
    step_m: float = 0.03,
    step_rad: float = 0.15,
    path_tol_m: float = 5e-4,
    path_tol_chord: float = 2.5e-3,
    goal_tol_m: float = 1e-5,
    goal_tol_chord: float = 1e-5,
    min_dt: float = 1e-4,
    max_iterations: int = 2000,
    damping: float = 0.05,
    singular_manipulability: float = 5e-3,
    limit_margin: float = 1e-6,
    max_joint_step: float = 0.15,
) -> Plan:
    """Plan a joint path from ``q_start`` whose tool pose follows the constant-screw curve to ``G_goal``.

    ``step_m`` / ``step_rad`` bound how far the tool moves along the curve per step (translation of the tool
    point, rotation angle); ``path_tol_*`` bound the deviation of every path point from the curve;
    ``goal_tol_*`` bound the final error; ``max_joint_step`` (rad) bounds how far any joint moves between
    two rows. ``damping`` is the largest damping factor lambda of damped least
    squares, reached as the manipulability ``sqrt(det(J J^T))`` falls to 0 from ``singular_manipulability``.
    The returned path never leaves ``[q_min, q_max]``.
    """
    q = np.array(q_start, dtype=float)
    if q.shape != (robot.n_joints,):
        raise ValueError(f"q_start must have {robot.n_joints} joint values, got shape {q.shape}")
    q_min = robot.q_min + limit_margin
    q_max = robot.q_max - limit_margin
    if not robot.within_limits(q):
        j = int(np.argmax(np.maximum(robot.q_min - q, q - robot.q_max)))
        return Plan(False, q[None, :].copy(), 0, "joint_limit", robot.joint_names[j],
                    f"the start configuration breaks {robot.joint_names[j]}'s limit")
    M_goal = pin.SE3(np.asarray(G_goal, dtype=float))
    far = float(np.linalg.norm(M_goal.translation - robot.shoulder))
    if far > robot.reach:
        return Plan(False, q[None, :].copy(), 0, "unreachable", None,
                    f"the goal is {far:.3f} m from the shoulder; the arm reaches at most {robot.reach:.3f} m")

    M, J = robot.fk_and_body_jacobian(q)
    M0 = M.copy()
    iterations = 1
    # Body form of the same curve: c(t) = G_0 exp(t log(G_0^-1 G_f)). Its linear part is the tool point's
    # (constant) velocity along the curve in the tool frame, so its norm is the path length.
    xi = pin.log6(M0.actInv(M_goal)).vector
    length = math.sqrt(xi[:3].dot(xi[:3]))
    angle = math.sqrt(xi[3:].dot(xi[3:]))
    dt_max = 1.0 / max(length / step_m, angle / step_rad, 1.0)
    dt = dt_max
    lam2_max = damping * damping
    w_sing2 = singular_manipulability**2
    eye6 = np.eye(6)
    mid = 0.5 * (q_min + q_max)
    half = 0.5 * (q_max - q_min)
    inv_half = 1.0 / half
    u = (q - mid) * inv_half  # each joint's place in its range, -1 and 1 at the limits
    u_max = float(abs(u).max())

    path = [q]
    t = 0.0
    max_dev_m = max_dev_c = 0.0
    min_manip2 = float("inf")
    saturated: int | None = None

    while iterations < max_iterations:
        at_end = t >= 1.0
        t_next = 1.0 if at_end else min(1.0, t + dt)
        target = M_goal if t_next >= 1.0 else M0 * pin.exp6(xi * t_next)
        e = pin.log6(M.actInv(target)).vector

        JJt = J @ J.T
        ldlt = eigenpy.LDLT(JJt)
        manip2 = math.prod(ldlt.vectorD().tolist())  # det(J J^T)
        min_manip2 = min(min_manip2, manip2)
        if manip2 < w_sing2:
            lam2 = lam2_max * (1.0 - math.sqrt(max(manip2, 0.0) / w_sing2)) ** 2
            ldlt = eigenpy.LDLT(JJt + lam2 * eye6)
        else:
            lam2 = 0.0
        if u_max > 0.9:
            # Null-space push out of the outer 10% of a joint's range: J^+ (e - J z) + z keeps the task.
            z = np.where(np.abs(u) > 0.9, -0.2 * (u - np.sign(u) * 0.9) * half, 0.0)
            dq = J.T @ ldlt.solve(e - J @ z) + z
        else:
            dq = J.T @ ldlt.solve(e)
        q_new = q + dq
        saturated = None
        u_new = (q_new - mid) * inv_half
        u_new_max = float(abs(u_new).max())
        if u_new_max > 1.0:
            q_new, saturated = _clamped_step(J, e, q, q_new, q_min, q_max, lam2)
            u_new = (q_new - mid) * inv_half
            u_new_max = float(abs(u_new).max())

        if not at_end and float(abs(q_new - q).max()) > max_joint_step:
            # A row must not jump far in joint space (the arm interpolates between rows, and a backend
            # refuses big jumps): a shorter step along the curve, without spending a kinematics call.
            iterations += 1
            dt *= 0.5
            if dt < min_dt:
                break
            continue
        M_new, J_new = robot.fk_and_body_jacobian(q_new)
        iterations += 1
        err = M_new.actInv(target)
        dp = err.translation
        dev_m = math.sqrt(dp.dot(dp))
        dw = pin.log3(err.rotation)
        dev_c = 2.0 * math.sin(0.25 * math.sqrt(dw.dot(dw)))
        if dev_m <= path_tol_m and dev_c <= path_tol_chord:
            q, M, J, u, u_max = q_new, M_new, J_new, u_new, u_new_max
            path.append(q)
            max_dev_m = max(max_dev_m, dev_m)
            max_dev_c = max(max_dev_c, dev_c)
            t = t_next
            if t >= 1.0 and dev_m <= goal_tol_m and dev_c <= goal_tol_chord:
                return Plan(True, np.array(path), iterations, None, None, "reached the goal",
                            max_dev_m, max_dev_c, dev_m, dev_c, math.sqrt(max(min_manip2, 0.0)))
            if not at_end and dev_m < 0.5 * path_tol_m and dev_c < 0.5 * path_tol_chord:
                dt = min(dt * 1.5, dt_max)
            continue
        # Rejected: the step left the curve. Try a shorter one, down to min_dt. At the goal itself there is
        # nothing shorter to try: the same Newton step would be rejected again.
        dt *= 0.5
        if at_end or dt < min_dt:
            break

    min_manip = math.sqrt(max(min_manip2, 0.0))
    failure, joint, message = _classify_failure(robot, xi, M0, t, q, saturated, singular_manipulability,
                                                iterations, max_iterations)
    final = robot.fk_se3(q)
    return Plan(False, np.array(path), iterations, failure, joint, message, max_dev_m, max_dev_c,
                float(np.linalg.norm(final.translation - M_goal.translation)),
                _chord(float(np.linalg.norm(pin.log3(final.rotation.T @ M_goal.rotation)))), min_manip)


def _clamped_step(J, e, q, q_new, q_min, q_max, lam2):
    """Re-solve a step with the joints that would leave their range held at the range's edge.

    Returns the clamped configuration and the index of the first joint that had to be held."""
    free = np.ones(len(q), dtype=bool)
    dq = q_new - q
    first = None
    for _ in range(len(q)):
        out = (q + dq < q_min) | (q + dq > q_max)
        out &= free
        if not out.any():
            break
        if first is None:
            first = int(np.argmax(out))
        free &= ~out
        held = np.clip(q + dq, q_min, q_max) - q
        dq = np.where(free, 0.0, held)
        if not free.any():
            break
        Jf = J[:, free]
        r = e - J[:, ~free] @ dq[~free]
        y = np.linalg.solve(Jf @ Jf.T + max(lam2, 1e-8) * np.eye(6), r)
        dq[free] = Jf.T @ y
    return np.clip(q + dq, q_min, q_max), first


def _classify_failure(robot, xi, M0, t, q, saturated, w_sing, iterations, max_iterations):
    """Say why the curve (body twist ``xi`` from ``M0``) could not be followed past parameter ``t``."""
    target = M0 * pin.exp6(xi * min(1.0, t))
    far = float(np.linalg.norm(target.translation - robot.shoulder))
    q_min, q_max = robot.q_min, robot.q_max
    if far > robot.reach:
        return "unreachable", None, (
            f"the screw curve leaves the workspace at t={t:.3f}: {far:.3f} m from the shoulder, "
            f"reach {robot.reach:.3f} m")
    margin = np.minimum(q - q_min, q_max - q)
    at_limit = int(np.argmin(margin))
    if saturated is not None or margin[at_limit] < 1e-3:
        j = saturated if saturated is not None else at_limit
        return "joint_limit", robot.joint_names[j], (
            f"{robot.joint_names[j]} reached its limit at t={t:.3f} "
            f"(q={q[j]:.4f}, range [{q_min[j]:.4f}, {q_max[j]:.4f}])")
    manip = robot.manipulability(q)
    if manip < w_sing:
        return "singularity", None, (
            f"singular configuration at t={t:.3f}: manipulability {manip:.2e} (< {w_sing:.1e})")
    if iterations >= max_iterations:
        return "not_converged", None, f"no convergence after {iterations} RMRC steps (t={t:.3f})"
    return "not_converged", None, f"could not follow the screw curve past t={t:.3f}"


def plan_through(robot: Panda, q_start, poses, **options) -> Plan:
    """Constant-screw motions through ``poses`` one after another, each from where the last one ended.

    Returns one ``Plan`` whose ``joint_path`` concatenates the motions (junction rows are not repeated),
    whose ``segment_ends`` holds the row where each motion ends, and whose deviations and iteration count
    cover all of them. On a failure, ``failed_segment`` is the index of the pose that could not be reached
    and ``joint_path`` holds the motions up to that point.
    """
    q = np.array(q_start, dtype=float)
    rows = [q[None, :]]
    ends: list[int] = []
    total = Plan(True, q[None, :].copy(), 0, min_manipulability=float("inf"))
    count = 1
    for k, G in enumerate(poses):
        plan = plan_screw_motion(robot, q, G, **options)
        total.iterations += plan.iterations
        total.max_deviation_m = max(total.max_deviation_m, plan.max_deviation_m)
        total.max_deviation_chord = max(total.max_deviation_chord, plan.max_deviation_chord)
        total.min_manipulability = min(total.min_manipulability, plan.min_manipulability)
        rows.append(plan.joint_path[1:])
        count += len(plan.joint_path) - 1
        total.final_error_m, total.final_error_chord = plan.final_error_m, plan.final_error_chord
        if not plan.success:
            total.success = False
            total.failure, total.failure_joint = plan.failure, plan.failure_joint
            total.failed_segment = k
            total.message = f"motion {k + 1} of {len(poses)}: {plan.message}"
            break
        ends.append(count - 1)
        q = plan.q_end
    else:
        total.message = f"reached all {len(poses)} poses"
    total.joint_path = np.concatenate(rows, axis=0)
    total.segment_ends = ends
    return total
