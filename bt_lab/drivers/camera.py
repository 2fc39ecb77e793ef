"""Cameras: one interface (``Camera.capture() -> BGR uint8 image``) and two real drivers.

- ``OpenCVCamera``: anything ``cv2.VideoCapture`` opens: a device index (``0``), a device path
  (``/dev/video2``), a video file or an image sequence (``frames/img_%03d.png``).
- ``RealSenseCamera``: the colour stream of an Intel RealSense (the paper's wrist D415),
  through ``pyrealsense2`` (``pip install 'bt-lab[realsense]'``), imported only when opened.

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

import importlib
from abc import ABC, abstractmethod
from typing import Optional, Union

import cv2
import numpy as np


class CameraError(RuntimeError):
    """A camera could not be opened or gave no frame."""


#: a control's setting in the lab file: a number (the device's units), "lock" or "auto"
ControlSetting = Union[float, str]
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


def _check_control(value, what: str) -> ControlSetting:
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

    width: Optional[int] = None
    height: Optional[int] = None
    brightness_drift: float = DEFAULT_BRIGHTNESS_DRIFT
    _reference_brightness: Optional[float] = None

    @property
    def settings(self) -> dict:
        """What this camera was opened with: ``driver`` and, for real cameras, ``device``,
        ``warmup_frames``, and per control (``exposure``, ``white_balance``) the mode
        ("lab file", "locked at warm-up", "auto" or "not adjustable") and the value read back."""
        return {"driver": type(self).__name__, "brightness_drift": self.brightness_drift}

    def check_brightness(self, frame: np.ndarray) -> tuple[float, Optional[str]]:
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

    def close(self) -> None:
        """Release the camera. Safe to call twice."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _check_frame(frame, where: str, width: Optional[int], height: Optional[int]) -> np.ndarray:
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

    def __init__(
        self,
        device: Union[int, str] = 0,
        width: Optional[int] = 640,
        height: Optional[int] = 480,
        warmup_frames: int = 0,
        exposure: ControlSetting = "lock",
        white_balance: ControlSetting = "lock",
        brightness_drift: float = DEFAULT_BRIGHTNESS_DRIFT,
    ):
        self.device = device
        self.width = width
        self.height = height
        self.warmup_frames = max(0, int(warmup_frames))
        self.exposure = _check_control(exposure, "exposure")
        self.white_balance = _check_control(white_balance, "white_balance")
        self.brightness_drift = float(brightness_drift)
        self._where = f"camera {device!r}"
        self._controls: dict = {}
        self._capture = cv2.VideoCapture(device)
        if not self._capture.isOpened():
            self._capture.release()
            raise CameraError(f"{self._where}: cannot be opened (is it connected, or the path right?)")
        if width is not None:
            self._capture.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height is not None:
            self._capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self._first: Optional[np.ndarray] = None
        try:
            for _ in range(self.warmup_frames):
                self._capture.read()
            self._lock_controls()
            # The first frame checks the size now rather than in the middle of a protocol.
            self._first = self._read()
        except CameraError:
            self.close()
            raise

    # V4L2's CAP_PROP_AUTO_EXPOSURE: 1 = manual, 3 = aperture priority (auto)
    _CONTROLS = {
        "exposure": (cv2.CAP_PROP_AUTO_EXPOSURE, 1.0, 3.0, cv2.CAP_PROP_EXPOSURE),
        "white_balance": (cv2.CAP_PROP_AUTO_WB, 0.0, 1.0, cv2.CAP_PROP_WB_TEMPERATURE),
    }

    def _lock_controls(self) -> None:
        for control, setting in (("exposure", self.exposure), ("white_balance", self.white_balance)):
            auto_prop, manual, automatic, value_prop = self._CONTROLS[control]
            if setting == "auto":
                self._capture.set(auto_prop, automatic)
                self._controls[control] = {"mode": "auto", "value": None}
                continue
            reached = float(self._capture.get(value_prop))
            target = reached if setting == "lock" else float(setting)
            ok = bool(self._capture.set(auto_prop, manual)) & bool(self._capture.set(value_prop, target))
            if not ok:
                if setting != "lock":
                    raise CameraError(f"{self._where}: cannot set {control} to {setting:g} (the device or "
                                      "backend refuses it); use 'lock' or 'auto' in the lab file")
                self._controls[control] = {"mode": "not adjustable", "value": None}
                continue
            self._controls[control] = {"mode": "lab file" if setting != "lock" else "locked at warm-up",
                                       "value": float(self._capture.get(value_prop))}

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
        return _check_frame(frame, self._where, self.width, self.height)

    def capture(self) -> np.ndarray:
        if self._first is not None:
            frame, self._first = self._first, None
            return frame
        return self._read()

    def close(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None


def _import_realsense():
    try:
        return importlib.import_module("pyrealsense2")
    except ImportError as exc:
        raise CameraError(
            "the RealSense camera needs the 'pyrealsense2' package, which is not installed: "
            "pip install 'bt-lab[realsense]' (or use camera driver: opencv or sim)"
        ) from exc


class RealSenseCamera(Camera):
    """The colour stream of an Intel RealSense camera (D415 in the paper), BGR8.

    ``serial`` picks one camera when several are plugged in (the lab file's ``serial``).
    ``timeout_s`` bounds the wait for a frame. ``warmup_frames`` are dropped after the stream
    starts; then ``exposure`` (the SDK's ``rs.option.exposure`` units) and ``white_balance``
    (kelvin) are locked, each to a number, or (``"lock"``) to the value the automatic control
    reached during the warm-up; locking the exposure also holds the gain where it is.
    ``"auto"`` leaves a control automatic. ``settings`` records the values read back.
    """

    SETTLE_FRAMES = 3  # frames dropped after a manual setting, until it shows in the image

    def __init__(
        self,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        serial: Optional[str] = None,
        timeout_s: float = 2.0,
        warmup_frames: int = 30,
        exposure: ControlSetting = "lock",
        white_balance: ControlSetting = "lock",
        brightness_drift: float = DEFAULT_BRIGHTNESS_DRIFT,
    ):
        rs = _import_realsense()
        self._rs = rs
        self.width, self.height, self.fps = width, height, fps
        self.serial = str(serial) if serial not in (None, "") else None
        self.timeout_s = timeout_s
        self.warmup_frames = max(0, int(warmup_frames))
        self.exposure = _check_control(exposure, "exposure")
        self.white_balance = _check_control(white_balance, "white_balance")
        self.brightness_drift = float(brightness_drift)
        self._controls: dict = {}
        self._where = f"RealSense {self.serial}" if self.serial else "RealSense camera"
        self._pipeline = rs.pipeline()
        config = rs.config()
        if self.serial:
            config.enable_device(self.serial)
        config.enable_stream(rs.stream.color, width, height, rs.format.bgr8, fps)
        try:
            profile = self._pipeline.start(config)
        except RuntimeError as exc:
            self._pipeline = None
            raise CameraError(f"{self._where}: cannot start the colour stream {width}x{height}@{fps}: {exc}") from exc
        try:
            for _ in range(self.warmup_frames):
                self._wait()
            self._lock_controls(profile)
        except Exception as exc:
            self.close()
            if isinstance(exc, CameraError):
                raise
            raise CameraError(f"{self._where}: cannot set up the colour sensor: {exc}") from exc

    def _lock_controls(self, profile) -> None:
        rs = self._rs
        try:
            device = profile.get_device()
            sensor = device.first_color_sensor()
        except RuntimeError as exc:
            raise CameraError(f"{self._where}: no colour sensor: {exc}") from exc
        try:
            actual = device.get_info(rs.camera_info.serial_number)
        except (RuntimeError, AttributeError):
            actual = None
        if actual:
            self.serial = str(actual)
        manual = False
        for control, setting, auto_option, value_option in (
            ("exposure", self.exposure, rs.option.enable_auto_exposure, rs.option.exposure),
            ("white_balance", self.white_balance, rs.option.enable_auto_white_balance, rs.option.white_balance),
        ):
            has_auto = sensor.supports(auto_option)
            if setting == "auto":
                if has_auto:
                    sensor.set_option(auto_option, 1)
                self._controls[control] = {"mode": "auto" if has_auto else "not adjustable", "value": None}
                continue
            if not sensor.supports(value_option):
                if setting != "lock":
                    raise CameraError(f"{self._where}: the colour sensor has no {control} control")
                self._controls[control] = {"mode": "not adjustable", "value": None}
                continue
            reached = float(sensor.get_option(value_option))
            gain = float(sensor.get_option(rs.option.gain)) if control == "exposure" and \
                sensor.supports(rs.option.gain) else None
            if has_auto:
                sensor.set_option(auto_option, 0)  # auto off first: a manual value is kept only then
            try:
                sensor.set_option(value_option, reached if setting == "lock" else float(setting))
            except RuntimeError as exc:
                raise CameraError(f"{self._where}: cannot set {control} to {setting}: {exc}") from exc
            if gain is not None:
                sensor.set_option(rs.option.gain, gain)
            manual = True
            entry = {"mode": "lab file" if setting != "lock" else "locked at warm-up",
                     "value": float(sensor.get_option(value_option))}
            if gain is not None:
                entry["gain"] = float(sensor.get_option(rs.option.gain))
            self._controls[control] = entry
        if manual:
            for _ in range(self.SETTLE_FRAMES):
                self._wait()

    @property
    def settings(self) -> dict:
        return {"driver": "realsense", "serial": self.serial, "width": self.width, "height": self.height,
                "fps": self.fps, "warmup_frames": self.warmup_frames, "brightness_drift": self.brightness_drift,
                **{k: dict(v) for k, v in self._controls.items()}}

    def _wait(self):
        try:
            return self._pipeline.wait_for_frames(int(self.timeout_s * 1000))
        except RuntimeError as exc:
            raise CameraError(f"{self._where}: no frame within {self.timeout_s:g} s: {exc}") from exc

    def capture(self) -> np.ndarray:
        if self._pipeline is None:
            raise CameraError(f"{self._where}: closed")
        frames = self._wait()
        colour = frames.get_color_frame()
        if not colour:
            raise CameraError(f"{self._where}: the frame set holds no colour frame")
        frame = np.asanyarray(colour.get_data()).copy()
        return _check_frame(frame, self._where, self.width, self.height)

    def close(self) -> None:
        if self._pipeline is not None:
            try:
                self._pipeline.stop()
            finally:
                self._pipeline = None
