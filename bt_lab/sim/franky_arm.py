"""The simulated bench with a real-protocol arm: franky talking to a Franka (or franky-sim), followed by the
simulated world.

``FrankyWorldArm`` is a ``FrankyRobot`` whose every ``poll()`` tells the world (``SimWorld``) where the tool
is, from the joints franky reports, and whose gripper actions tell it what the hand did: so a beaker held
by a franky-sim FR3 is carried and poured by the simulated chemistry just as with the simulated arm.
"""

from __future__ import annotations

import numpy as np

from bt_lab.robot.backends.franky import FrankyRobot
from bt_lab.robot.panda import Panda

__all__ = ["FrankyWorldArm"]


class FrankyWorldArm(FrankyRobot):
    """A ``FrankyRobot`` the world follows (see the module docstring)."""

    def __init__(self, host: str, robot: Panda, clock, world, **options):
        super().__init__(host, robot, clock, **options)
        self.world = world
        self._was_running = False
        self.on_gripper(self._gripper_done)
        world.tool_pose_now = self.tool_pose
        world.arm_state(self.q(), self.gripper_width(), force=True)

    def tool_pose(self) -> np.ndarray:
        return self.robot.fk(self.q())

    def poll(self):
        status = super().poll()
        running = status.running
        if running or self._was_running:
            q = self.q()
            if self.world.follows_every_row:
                self.world.arm_moved(self.robot.fk(q))
            self.world.arm_state(q, self.gripper_width(), force=not running)
        self._was_running = running
        return status

    def stop(self) -> None:
        super().stop()
        self.poll()

    def _measured_grasp_width(self) -> float:
        """franky-sim's hand closes on air (its scene has no labware): the simulated world says what the
        fingers hold, and so how wide they stopped."""
        from bt_lab.sim.lab import grasp_width_held

        return grasp_width_held(self.world, 0.0)

    def _gripper_done(self, action: str, q: np.ndarray, time_s: float) -> None:
        q_now = self.q()
        self.world.arm_state(q_now, self.gripper_width())
        self.world.gripper(action, self.robot.fk(q_now), time_s)
