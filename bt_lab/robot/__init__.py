"""The arm: the Panda model (pinocchio), forward kinematics and Jacobians, and the ScLERP + RMRC planner."""

from .panda import READY_Q, Panda, panda_urdf_path
from .planner import FAILURES, Plan, plan_screw_motion, plan_through

__all__ = ["FAILURES", "Panda", "Plan", "READY_Q", "panda_urdf_path", "plan_screw_motion", "plan_through"]
