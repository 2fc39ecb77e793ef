"""Pre-flight: every skill leaf plans its motion for the lab's object poses before anything moves.

The skill leaves are taken in the order a successful run meets them (depth first; a loop's body once; a
selector's first child), each planned from where the previous one ended, starting at the arm's joints
now. The plans are kept by leaf path; at run time a leaf uses its plan when the arm stands where the plan
starts (otherwise it plans again from where the arm is). A run refuses to start when any motion cannot be
planned, naming the leaf and where it is written, or when a motion collides (``bt_lab.run.geometry``:
the leaf, the two bodies, the time in the motion and the depth).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from bt_lab.tree.leaves import plan_skill, skill_of
from bt_lab.tree.registry import children_on_success_path

if TYPE_CHECKING:
    from bt_lab.robot.planner import Plan
    from bt_lab.run.geometry import GeometryResult

__all__ = ["MotionCheck", "preflight", "skill_leaves_in_order"]


@dataclass
class MotionCheck:
    path: str
    name: str
    skill: str
    object: str
    where: str  # path:line:col of the leaf in the protocol
    plan: Plan
    model: str = "panda"  # the robot model whose limits the motion's trajectory keeps (lab robot.model)
    geometry: GeometryResult | None = None  # once the geometry pre-flight ran

    @property
    def planned(self) -> bool:
        return bool(self.plan is not None and self.plan.success)

    @property
    def ok(self) -> bool:
        return self.planned and (self.geometry is None or self.geometry.ok)

    @property
    def problem(self) -> str:
        """Why the motion is refused ("" when it is not)."""
        if not self.planned:
            p = self.plan
            return f"cannot plan {self.skill} at {self.object}: " + (f"{p.failure}: {p.message}" if p is not None
                                                                      else "no plan")
        if not self.ok:
            assert self.geometry is not None, "planned and not ok: the geometry refused it"
            return f"{self.skill} at {self.object} {self.geometry.refusal()}"
        return ""

    @property
    def failure(self) -> str | None:
        """The planner's failure, else the geometry's (``collision``, ``grasp``), else None."""
        if not self.planned:
            return self.plan.failure if self.plan is not None else "no plan"
        return self.geometry.failure if self.geometry is not None else None

    def line(self) -> str:
        p = self.plan
        clearance = f", {self.geometry.clearance_text()}" if self.geometry is not None else ""
        if self.ok:
            return (f"ok    {self.path:<28} {self.name:<36} {p.iterations:4d} RMRC steps, "
                    f"deviation {p.max_deviation_m * 1e3:.2f} mm / chord {p.max_deviation_chord:.1e}"
                    + self.timing_text(self.model) + clearance)
        if self.planned:
            assert self.geometry is not None, "planned and not ok: the geometry refused it"
            return f"FAIL  {self.path:<28} {self.name:<36} {self.geometry.clearance_text()}"
        reason = f"{p.failure}: {p.message}" if p is not None else "no plan"
        return f"FAIL  {self.path:<28} {self.name:<36} {reason}"

    def timing_text(self, model: str = "panda", speed_scale: float = 0.3) -> str:
        """", 4.21 s, worst 0.95 of the limits": the motion's trajectory duration and the worst velocity /
        acceleration / jerk fraction of its 1 kHz samples (``bt_lab.robot.limits.check``)."""
        from bt_lab.robot.limits import check
        from bt_lab.robot.timelaw import trajectory

        try:
            traj = trajectory(self.plan, model=model, speed_scale=speed_scale)
            report = check(*traj.sample(1000.0), model, speed_scale)
        except Exception as exc:  # noqa: BLE001 - the plan line still prints
            return f", no trajectory: {exc}"
        return f", {traj.duration:.2f} s, worst {report.worst:.2f} of the limits"


def skill_leaves_in_order(spec):
    """The skill NodeSpecs in the order a successful run reaches them."""
    if spec.kind == "skill":
        yield spec
        return
    for child in children_on_success_path(spec):
        yield from skill_leaves_in_order(child)


def preflight(protocol, lab, skills, panda, q_start, geometry: bool = True) -> list[MotionCheck]:
    """Plan every skill leaf in order from ``q_start``; a failed motion is reported and the next one is
    planned from where the failed one started. With ``geometry``, the motions are then run forward through
    the lab's labware and checked for collisions (``bt_lab.run.geometry``)."""
    checks = []
    q = np.asarray(q_start, dtype=float)
    for spec in skill_leaves_in_order(protocol.root):
        skill_name = skill_of(spec)
        obj = spec.params.get("object")
        where = f"{spec.source.path}:{spec.source.line}:{spec.source.col}"
        try:
            plan = plan_skill(skills, panda, lab, spec, q)
        except Exception as exc:  # a skill that cannot be read or applied is a failed motion, reported
            from bt_lab.robot import Plan

            plan = Plan(False, q[None, :].copy(), failure="not_converged", message=f"{type(exc).__name__}: {exc}")
        checks.append(MotionCheck(spec.path, spec.name, skill_name, obj, where, plan,
                                  getattr(lab.robot, "model", "panda")))
        if plan.success:
            q = plan.q_end
    if geometry:
        from .geometry import check_geometry

        check_geometry(checks, lab, panda)
    return checks
