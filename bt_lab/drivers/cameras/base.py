"""Cameras: the one interface (``Camera.capture() -> BGR uint8 image``), its errors and the brightness check.

The real drivers are one module each beside this one (``opencv``, ``realsense``);
``bt_lab.drivers.cameras.make_camera`` picks one from its table. The simulated camera is
``bt_lab.sim.camera``.

Images are ``H x W x 3`` ``uint8`` arrays in OpenCV's BGR order, sRGB-encoded. One capture
takes a frame period (about 33 ms at 30 fps): short enough for a leaf's ``update()``. Every
failure is a ``CameraError`` that names the camera.

Colour is the experiment's result, so a real camera is held still on opening:

- ``warmup_frames`` frames are read and dropped (auto exposure and white balance settle);
- exposure and white balance are then locked: to the lab file's number, or (``"lock"``) to the
  value the camera's automatic control reached during the warm-up; ``"auto"`` leaves them free;
- ``settings`` records what was done (driver, device, warm-up, each control's mode and the value
  read back), and the run writes it to its journal;
- ``check_brightness(frame)`` compares a frame's brightness with the first frame's and returns a
  warning when it moved by more than ``brightness_drift`` grey levels (of 255).
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

if TYPE_CHECKING:
    from bt_lab.config.lab import Camera as LabCamera

__all__ = ["CONTROL_WORDS", "DEFAULT_BRIGHTNESS_DRIFT", "Camera", "CameraError", "ControlSetting", "check_control",
           "check_frame", "frame_brightness"]


class CameraError(RuntimeError):
    """A camera could not be opened or gave no frame."""


#: a control's setting in the lab file: a number (the device's units), "lock" or "auto"
ControlSetting = float | str
CONTROL_WORDS = ("lock", "auto")
DEFAULT_BRIGHTNESS_DRIFT = 8.0


def frame_brightness(frame: np.ndarray) -> float:
    """A frame's brightness: the interquartile mean of its grey levels (0-255), on every 4th pixel.

    The middle half of the grey levels is the bench and the background; a vial turning ruby red
    moves a few percent of the pixels and leaves this figure alone, while an exposure or lighting
    change moves it all."""
    grey = frame[::4, ::4]
    if grey.ndim == 3:
        grey = cv2.cvtColor(np.ascontiguousarray(grey), cv2.COLOR_BGR2GRAY)
    values = np.sort(grey, axis=None)
    n = values.size
    middle = values[n // 4: max(n - n // 4, n // 4 + 1)]
    return float(middle.mean())


def check_control(value, what: str) -> ControlSetting:
    if isinstance(value, str):
        if value not in CONTROL_WORDS:
            raise ValueError(f"{what} must be a number, 'lock' or 'auto', got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
        raise ValueError(f"{what} must be a number >= 0, 'lock' or 'auto', got {value!r}")
    return float(value)


class Camera(ABC):
    """A colour camera. ``capture()`` returns the newest frame as ``H x W x 3`` BGR ``uint8``.

    ``settings`` is what the camera was opened with (recorded in the run's journal);
    ``check_brightness`` warns of a brightness drift from the first frame it saw."""

    width: int | None = None
    height: int | None = None
    brightness_drift: float = DEFAULT_BRIGHTNESS_DRIFT
    _reference_brightness: float | None = None

    @classmethod
    def from_lab(cls, c: LabCamera) -> Camera:
        """This driver, opened as a lab file's ``camera`` section says (``bt_lab.drivers.cameras.make_camera``).
        A real driver overrides it; the others cannot be opened from a lab file."""
        raise CameraError(f"camera {c.name}: driver {c.driver!r} is not opened from a lab file here")

    @staticmethod
    def held_settings(c: LabCamera) -> dict[str, Any]:
        """What every real driver takes from the lab file to hold the colour still (module docs)."""
        return dict(warmup_frames=c.warmup_frames, exposure=c.exposure, white_balance=c.white_balance,
                    brightness_drift=c.brightness_drift)

    @property
    def settings(self) -> dict:
        """What this camera was opened with: ``driver`` and, for real cameras, ``device``,
        ``warmup_frames``, and per control (``exposure``, ``white_balance``) the mode
        ("lab file", "locked at warm-up", "auto" or "not adjustable") and the value read back."""
        return {"driver": type(self).__name__, "brightness_drift": self.brightness_drift}

    @property
    def reference_brightness(self) -> float | None:
        """The brightness drifts are measured from: the first checked frame's, or one set here (a
        resumed run sets its first image's, from the journal). None until then."""
        return self._reference_brightness

    @reference_brightness.setter
    def reference_brightness(self, value: float | None) -> None:
        self._reference_brightness = None if value is None else float(value)

    def check_brightness(self, frame: np.ndarray) -> tuple[float, str | None]:
        """``(brightness, warning)``: the frame's brightness (``frame_brightness``) and, when it
        differs from the first checked frame's by more than ``brightness_drift``, a warning."""
        value = frame_brightness(frame)
        if self._reference_brightness is None:
            self._reference_brightness = value
            return value, None
        drift = value - self._reference_brightness
        if abs(drift) > self.brightness_drift:
            return value, (f"camera brightness drifted by {drift:+.1f} grey levels from the first frame "
                           f"({self._reference_brightness:.1f} -> {value:.1f}; limit {self.brightness_drift:g}): "
                           "the lighting or the exposure changed, so colours are not comparable")
        return value, None

    @abstractmethod
    def capture(self) -> np.ndarray:
        """One frame, BGR ``uint8``. Raises ``CameraError``."""

    def close(self) -> None:  # noqa: B027 - a default: a camera with nothing to release keeps it
        """Release the camera. Safe to call twice."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def check_frame(frame, where: str, width: int | None, height: int | None) -> np.ndarray:
    if frame is None or not isinstance(frame, np.ndarray) or frame.size == 0:
        raise CameraError(f"{where}: no frame")
    if frame.ndim == 2:
        frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise CameraError(f"{where}: expected a BGR uint8 frame, got {frame.dtype} {frame.shape}")
    h, w = frame.shape[:2]
    if (width is not None and w != width) or (height is not None and h != height):
        raise CameraError(f"{where}: delivers {w}x{h} frames, the lab file asks for {width}x{height}")
    return frame
