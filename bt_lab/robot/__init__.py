"""The arm: the Panda model (pinocchio), FK and Jacobians, the ScLERP + RMRC planner, and the robot backends
(simulated, panda-python, franky) behind one non-blocking interface."""

from . import limits
from .backends import make_robot
from .backends.base import MotionState, MotionStatus, RobotBackend, RobotError, check_joint_path
from .backends.franky import FrankyRobot
from .backends.panda_python import PandaPythonRobot
from .backends.sim import SimulatedRobot
from .limits import MODELS, LimitReport, RobotModel, robot_model
from .panda import READY_Q, Panda, panda_urdf_path
from .planner import FAILURES, Plan, plan_screw_motion, plan_through
from .timelaw import Trajectory, TrajectoryError, trajectory
from .timing import PANDA_A_MAX, TimedPath, path_timing, time_parametrise

__all__ = ["FAILURES", "FrankyRobot", "MotionState", "MotionStatus", "PANDA_A_MAX", "Panda", "PandaPythonRobot",
           "Plan", "READY_Q", "RobotBackend", "RobotError", "SimulatedRobot", "TimedPath", "check_joint_path",
           "make_robot", "panda_urdf_path", "path_timing", "plan_screw_motion", "plan_through", "time_parametrise",
           "MODELS", "LimitReport", "RobotModel", "Trajectory", "TrajectoryError", "limits", "robot_model",
           "trajectory"]
