"""Cameras: one interface (``Camera.capture() -> BGR uint8 image``) and two real drivers.

- ``OpenCVCamera``: anything ``cv2.VideoCapture`` opens: a device index (``0``), a device path
  (``/dev/video2``), a video file or an image sequence (``frames/img_%03d.png``).
- ``RealSenseCamera``: the colour stream of an Intel RealSense (the paper's wrist D415),
  through ``pyrealsense2`` (``pip install 'bt-lab[realsense]'``), imported only when opened.

Images are ``H x W x 3`` ``uint8`` arrays in OpenCV's BGR order, sRGB-encoded. One capture
takes a frame period (about 33 ms at 30 fps): short enough for a leaf's ``update()``. Every
failure is a ``CameraError`` that names the camera.
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from typing import Optional, Union

import cv2
import numpy as np


class CameraError(RuntimeError):
    """A camera could not be opened or gave no frame."""


class Camera(ABC):
    """A colour camera. ``capture()`` returns the newest frame as ``H x W x 3`` BGR ``uint8``."""

    width: Optional[int] = None
    height: Optional[int] = None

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
    exposure settles over the first frames of a webcam).
    """

    def __init__(
        self,
        device: Union[int, str] = 0,
        width: Optional[int] = 640,
        height: Optional[int] = 480,
        warmup_frames: int = 0,
    ):
        self.device = device
        self.width = width
        self.height = height
        self._where = f"camera {device!r}"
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
            for _ in range(max(0, warmup_frames)):
                self._capture.read()
            # The first frame checks the size now rather than in the middle of a protocol.
            self._first = self._read()
        except CameraError:
            self.close()
            raise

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

    ``serial`` picks one camera when several are plugged in. ``timeout_s`` bounds the wait for
    a frame.
    """

    def __init__(
        self,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        serial: Optional[str] = None,
        timeout_s: float = 2.0,
    ):
        rs = _import_realsense()
        self.width, self.height, self.fps = width, height, fps
        self.timeout_s = timeout_s
        self._where = f"RealSense {serial}" if serial else "RealSense camera"
        self._pipeline = rs.pipeline()
        config = rs.config()
        if serial:
            config.enable_device(str(serial))
        config.enable_stream(rs.stream.color, width, height, rs.format.bgr8, fps)
        try:
            self._pipeline.start(config)
        except RuntimeError as exc:
            self._pipeline = None
            raise CameraError(f"{self._where}: cannot start the colour stream {width}x{height}@{fps}: {exc}") from exc

    def capture(self) -> np.ndarray:
        if self._pipeline is None:
            raise CameraError(f"{self._where}: closed")
        try:
            frames = self._pipeline.wait_for_frames(int(self.timeout_s * 1000))
        except RuntimeError as exc:
            raise CameraError(f"{self._where}: no frame within {self.timeout_s:g} s: {exc}") from exc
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
