"""Cameras: the interface (``base``), one module per vendor (``opencv``, ``realsense``), and the factory
``make_camera`` over the table ``CAMERA_DRIVERS``.

Adding a vendor is one module with a ``Camera`` subclass and one row here (the driver name also goes into
``bt_lab.config.lab.CAMERA_DRIVERS``, the lab file's vocabulary; a test keeps them in step). The
simulated camera (driver ``sim``) is ``bt_lab.sim.camera``, built by ``bt_lab.sim.lab``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .base import Camera
from .opencv import OpenCVCamera
from .realsense import RealSenseCamera

if TYPE_CHECKING:
    from bt_lab.config.lab import Camera as LabCamera

__all__ = ["CAMERA_DRIVERS", "make_camera"]

#: A real camera's ``driver`` -> its class (opened from the lab file's section by its ``from_lab``).
CAMERA_DRIVERS: dict[str, type[Camera]] = {
    "opencv": OpenCVCamera,
    "realsense": RealSenseCamera,
}


def make_camera(c: LabCamera) -> Camera:
    """The real camera a lab file's ``camera`` section names, opened. ``ValueError`` for a driver not in the
    table."""
    cls = CAMERA_DRIVERS.get(c.driver)
    if cls is None:
        raise ValueError(f"camera {c.name}: driver {c.driver!r} is not a real driver (opencv or realsense)")
    return cls.from_lab(c)
