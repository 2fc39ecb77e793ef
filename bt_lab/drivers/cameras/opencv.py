"""``OpenCVCamera``: anything ``cv2.VideoCapture`` opens: a device index (``0``), a device path
(``/dev/video2``), a video file or an image sequence (``frames/img_%03d.png``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

from .base import DEFAULT_BRIGHTNESS_DRIFT, Camera, CameraError, ControlSetting, check_control, check_frame

if TYPE_CHECKING:
    from bt_lab.config.lab import Camera as LabCamera

__all__ = ["OpenCVCamera"]


class OpenCVCamera(Camera):
    """A camera (or video file, or image sequence) read with ``cv2.VideoCapture``.

    ``device`` is an index or a path. ``width``/``height`` are asked of the device and then
    checked on the first frame, since the lab file's intrinsics hold only for that size; pass
    ``None`` to accept any size. ``warmup_frames`` are read and dropped on opening (auto
    exposure settles over the first frames of a webcam). ``exposure`` (``CAP_PROP_EXPOSURE``,
    the backend's units) and ``white_balance`` (kelvin, ``CAP_PROP_WB_TEMPERATURE``) are a
    number, ``"lock"`` or ``"auto"`` (see the module docstring). A number the device refuses is
    a ``CameraError``; ``"lock"`` on a source without the control (a file) is recorded as
    "not adjustable".
    """

    @classmethod
    def from_lab(cls, c: LabCamera) -> OpenCVCamera:
        return cls(device=c.device, width=c.width, height=c.height, **cls.held_settings(c))

    def __init__(
        self,
        device: int | str = 0,
        width: int | None = 640,
        height: int | None = 480,
        warmup_frames: int = 0,
        exposure: ControlSetting = "lock",
        white_balance: ControlSetting = "lock",
        brightness_drift: float = DEFAULT_BRIGHTNESS_DRIFT,
    ):
        self.device = device
        self.width = width
        self.height = height
        self.warmup_frames = max(0, int(warmup_frames))
        self.exposure = check_control(exposure, "exposure")
        self.white_balance = check_control(white_balance, "white_balance")
        self.brightness_drift = float(brightness_drift)
        self._where = f"camera {device!r}"
        self._controls: dict = {}
        self._capture: cv2.VideoCapture | None = cv2.VideoCapture(device)
        if not self._capture.isOpened():
            self._capture.release()
            raise CameraError(f"{self._where}: cannot be opened (is it connected, or the path right?)")
        if width is not None:
            self._capture.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height is not None:
            self._capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self._first: np.ndarray | None = None
        try:
            for _ in range(self.warmup_frames):
                self._capture.read()
            self._lock_controls()
            # The first frame checks the size now rather than in the middle of a protocol.
            self._first = self._read()
        except BaseException:  # Ctrl-C included: an interrupted open leaves the device free
            self.close()
            raise

    # V4L2's CAP_PROP_AUTO_EXPOSURE: 1 = manual, 3 = aperture priority (auto)
    _CONTROLS = {
        "exposure": (cv2.CAP_PROP_AUTO_EXPOSURE, 1.0, 3.0, cv2.CAP_PROP_EXPOSURE),
        "white_balance": (cv2.CAP_PROP_AUTO_WB, 0.0, 1.0, cv2.CAP_PROP_WB_TEMPERATURE),
    }

    def _lock_controls(self) -> None:
        capture = self._capture
        assert capture is not None, "called while the camera is open"
        for control, setting in (("exposure", self.exposure), ("white_balance", self.white_balance)):
            auto_prop, manual, automatic, value_prop = self._CONTROLS[control]
            if setting == "auto":
                capture.set(auto_prop, automatic)
                self._controls[control] = {"mode": "auto", "value": None}
                continue
            reached = float(capture.get(value_prop))
            target = reached if setting == "lock" else float(setting)
            ok = bool(capture.set(auto_prop, manual)) & bool(capture.set(value_prop, target))
            if not ok:
                if setting != "lock":
                    raise CameraError(f"{self._where}: cannot set {control} to {setting:g} (the device or "
                                      "backend refuses it); use 'lock' or 'auto' in the lab file")
                self._controls[control] = {"mode": "not adjustable", "value": None}
                continue
            self._controls[control] = {"mode": "lab file" if setting != "lock" else "locked at warm-up",
                                       "value": float(capture.get(value_prop))}

    @property
    def settings(self) -> dict:
        return {"driver": "opencv", "device": self.device, "width": self.width, "height": self.height,
                "warmup_frames": self.warmup_frames, "brightness_drift": self.brightness_drift,
                **{k: dict(v) for k, v in self._controls.items()}}

    def _read(self) -> np.ndarray:
        if self._capture is None:
            raise CameraError(f"{self._where}: closed")
        ok, frame = self._capture.read()
        if not ok:
            raise CameraError(f"{self._where}: no frame (disconnected, or the end of the file)")
        return check_frame(frame, self._where, self.width, self.height)

    def capture(self) -> np.ndarray:
        if self._first is not None:
            frame, self._first = self._first, None
            return frame
        return self._read()

    def close(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None
