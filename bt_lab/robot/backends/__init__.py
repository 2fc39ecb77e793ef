"""Robot backends: one non-blocking start/poll/stop interface (``base.RobotBackend``), one module per
vendor (``sim``, ``franky``, ``panda_python``), and the factory ``make_robot`` over the table ``BACKENDS``.

Adding a backend is one module with a ``RobotBackend`` subclass and one row in ``BACKENDS`` (and the name
in ``bt_lab.config.lab.ROBOT_BACKENDS``, the lab file's vocabulary; a test keeps the two equal). Vendor
libraries are imported only when a backend is constructed.
"""

from __future__ import annotations

from ...clock import Clock
from ..panda import Panda
from .base import RobotBackend, RobotError
from .franky import FrankyRobot
from .panda_python import PandaPythonRobot
from .sim import SimulatedRobot

__all__ = ["BACKENDS", "make_robot"]

#: A lab file's ``robot.backend`` -> its class (built through ``RobotBackend.make``).
BACKENDS: dict[str, type[RobotBackend]] = {
    "sim": SimulatedRobot,
    "panda-python": PandaPythonRobot,
    "franky": FrankyRobot,
}


def make_robot(lab_robot_backend: str, robot: Panda, clock: Clock | None = None, host: str | None = None,
               **options) -> RobotBackend:
    """The backend a lab file names (a key of ``BACKENDS``). ``options`` go to its constructor."""
    cls = BACKENDS.get(lab_robot_backend)
    if cls is None:
        raise RobotError(f"unknown robot backend {lab_robot_backend!r}; expected one of {', '.join(BACKENDS)}")
    return cls.make(robot, clock, host, **options)
