"""The Franka Emika Panda as a pinocchio model, loaded offline from the ``example-robot-data`` wheel.

Conventions: joint vectors are the 7 arm joints ``panda_joint1..7`` in radians (the two finger joints are
locked); poses are 4x4 matrices in the base frame ``panda_link0``, metres.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin

__all__ = ["Panda", "panda_urdf_path", "READY_Q"]

_URDF_IN_SHARE = Path("example-robot-data/robots/panda_description/urdf/panda.urdf")
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
#: A common ready configuration (docs/robots.md: the start joints); q = 0 breaks joint 4's limit.
READY_Q = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])


def panda_urdf_path() -> Path:
    """Locate ``panda.urdf`` of the installed ``example-robot-data`` wheel (no network, no Python module).

    ``BT_LAB_PANDA_URDF`` overrides the search. The wheel installs under ``<site-packages>/cmeel.prefix/share``.
    """
    override = os.environ.get("BT_LAB_PANDA_URDF")
    if override:
        return Path(override)
    roots = [Path(p) for p in sys.path if p] + [Path(sys.prefix) / "lib"]
    for root in roots:
        for share in (root / "cmeel.prefix" / "share", root / "share"):
            candidate = share / _URDF_IN_SHARE
            if candidate.is_file():
                return candidate
    raise FileNotFoundError(
        "panda.urdf not found: install the 'example-robot-data' wheel (pip install example-robot-data) "
        "or set BT_LAB_PANDA_URDF to the URDF's path"
    )


class Panda:
    """The 7-joint Panda arm with its fingers locked, and a tool frame ``tcp`` of the URDF.

    Attributes: ``model``/``data`` (pinocchio), ``tcp`` and ``tcp_id``, ``joint_names``, ``q_min``, ``q_max``
    (rad), ``v_max`` (rad/s), ``q_ready``, and the reach sphere ``shoulder`` (m) / ``reach`` (m): no tool pose
    farther than ``reach`` from ``shoulder`` can be reached.
    """

    n_joints = 7

    def __init__(self, tcp: str = "panda_hand_tcp", urdf: str | os.PathLike | None = None):
        urdf_path = Path(urdf) if urdf is not None else panda_urdf_path()
        full = pin.buildModelFromUrdf(str(urdf_path))
        locked = [full.getJointId(name) for name in FINGER_JOINTS if full.existJointName(name)]
        self.urdf_path = urdf_path
        self.model = pin.buildReducedModel(full, locked, pin.neutral(full)) if locked else full
        self.data = self.model.createData()
        if self.model.nq != self.n_joints:
            raise ValueError(f"{urdf_path}: expected 7 arm joints after locking the fingers, got {self.model.nq}")
        if not self.model.existFrame(tcp):
            frames = ", ".join(f.name for f in self.model.frames if f.name != "universe")
            raise ValueError(f"unknown tool frame {tcp!r}; the Panda URDF has: {frames}")
        self.tcp = tcp
        self.tcp_id = self.model.getFrameId(tcp)
        self.joint_names = [self.model.names[i] for i in range(1, self.model.njoints)]
        self.q_min = np.array(self.model.lowerPositionLimit, dtype=float)
        self.q_max = np.array(self.model.upperPositionLimit, dtype=float)
        self.v_max = np.array(self.model.velocityLimit, dtype=float)
        self.q_ready = READY_Q.copy()
        self.shoulder, self.reach = self._reach_sphere()

    # -- kinematics ---------------------------------------------------------------------------------------
    def fk(self, q: np.ndarray) -> np.ndarray:
        """Pose of the tool frame in the base frame, a 4x4 matrix."""
        return self.fk_se3(q).homogeneous

    def fk_se3(self, q: np.ndarray) -> pin.SE3:
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return pin.updateFramePlacement(self.model, self.data, self.tcp_id).copy()

    def frame_pose(self, q: np.ndarray, frame: str) -> np.ndarray:
        """Pose of any URDF frame (e.g. ``panda_link8``) in the base frame."""
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return pin.updateFramePlacement(self.model, self.data, self.model.getFrameId(frame)).homogeneous

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """6x7 Jacobian of the tool frame, rows ``(v, omega)``: the linear velocity of the TCP point and the
        angular velocity, both expressed in the base frame's axes (pinocchio ``LOCAL_WORLD_ALIGNED``)."""
        return pin.computeFrameJacobian(
            self.model, self.data, np.asarray(q, dtype=float), self.tcp_id, pin.LOCAL_WORLD_ALIGNED
        ).copy()

    def body_jacobian(self, q: np.ndarray) -> np.ndarray:
        """6x7 body Jacobian: the tool's twist in the tool frame (pinocchio ``LOCAL``)."""
        return pin.computeFrameJacobian(
            self.model, self.data, np.asarray(q, dtype=float), self.tcp_id, pin.LOCAL
        ).copy()

    def spatial_jacobian(self, q: np.ndarray) -> np.ndarray:
        """6x7 spatial Jacobian (pinocchio ``WORLD``): the twist of the body seen at the base origin."""
        return pin.computeFrameJacobian(
            self.model, self.data, np.asarray(q, dtype=float), self.tcp_id, pin.WORLD
        ).copy()

    def fk_and_body_jacobian(self, q: np.ndarray) -> tuple[pin.SE3, np.ndarray]:
        """One pinocchio pass for both the tool pose (as ``pin.SE3``) and the body Jacobian. The planner's hot loop."""
        # computeFrameJacobian(q) leaves data.oMi and data.oMf as they were, so run the kinematics first.
        pin.forwardKinematics(self.model, self.data, q)
        J = pin.computeFrameJacobian(self.model, self.data, q, self.tcp_id, pin.LOCAL)
        return pin.updateFramePlacement(self.model, self.data, self.tcp_id).copy(), J.copy()

    def manipulability(self, q: np.ndarray) -> float:
        """Yoshikawa's measure ``sqrt(det(J J^T))`` of the body Jacobian (0 at a singularity)."""
        J = self.body_jacobian(q)
        return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))

    # -- limits -------------------------------------------------------------------------------------------
    def within_limits(self, q: np.ndarray, tol: float = 0.0) -> bool:
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.q_min - tol) and np.all(q <= self.q_max + tol))

    def _reach_sphere(self) -> tuple[np.ndarray, float]:
        """An upper bound of the tool's distance from the shoulder (joint 2's origin) over all configurations:
        the sum of the fixed distances shoulder-elbow, elbow-wrist and wrist-tool along the chain."""
        model, data = self.model, self.data
        origin = lambda name: data.oMi[model.getJointId(name)].translation.copy()  # noqa: E731
        best_tool = 0.0
        for q7 in np.linspace(-np.pi, np.pi, 13):
            q = self.q_ready.copy()
            q[6] = q7
            pin.forwardKinematics(model, data, q)
            tool = pin.updateFramePlacement(model, data, self.tcp_id).translation
            best_tool = max(best_tool, float(np.linalg.norm(tool - origin("panda_joint6"))))
        shoulder = origin("panda_joint2")
        elbow = origin("panda_joint4")
        wrist = origin("panda_joint6")
        pin.forwardKinematics(model, data, self.q_ready)
        # Distances between joint origins are fixed whatever q is, up to the joint-axis offsets which the
        # segment lengths below already include.
        reach = float(np.linalg.norm(elbow - shoulder) + np.linalg.norm(wrist - elbow)) + best_tool
        return shoulder, reach
