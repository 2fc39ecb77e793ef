"""``RealSenseCamera``: the colour stream of an Intel RealSense (the paper's wrist D415), through
``pyrealsense2`` (``pip install 'bt-lab[realsense]'``), imported only when opened."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

import numpy as np

from .base import DEFAULT_BRIGHTNESS_DRIFT, Camera, CameraError, ControlSetting, check_control, check_frame

if TYPE_CHECKING:
    from bt_lab.config.lab import Camera as LabCamera

__all__ = ["RealSenseCamera"]


def _import_realsense():
    try:
        return importlib.import_module("pyrealsense2")
    except ImportError as exc:
        raise CameraError(
            "the RealSense camera needs the 'pyrealsense2' package, which is not installed: "
            "pip install 'bt-lab[realsense]' (or camera driver: opencv; backend: sim simulates every device)"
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

    @classmethod
    def from_lab(cls, c: LabCamera) -> RealSenseCamera:
        return cls(width=c.width, height=c.height, serial=c.serial, **cls.held_settings(c))

    def __init__(
        self,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        serial: str | None = None,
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
        self.exposure = check_control(exposure, "exposure")
        self.white_balance = check_control(white_balance, "white_balance")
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
            plugged = self._connected()
            if self.serial and plugged is not None and self.serial not in [number for _, number in plugged]:
                found = ", ".join(f"{name} {number}" for name, number in plugged) or None
                raise CameraError(f"{self._where}: not connected ("
                                  + (f"connected: {found}" if found else "no RealSense camera is connected")
                                  + "); check the serial in the lab file and the USB cable") from exc
            raise CameraError(f"{self._where}: cannot start the colour stream {width}x{height}@{fps}: {exc}") from exc
        try:
            for _ in range(self.warmup_frames):
                self._wait()
            self._lock_controls(profile)
        except BaseException as exc:  # Ctrl-C included: an interrupted open leaves no stream running
            self.close()
            if isinstance(exc, CameraError) or not isinstance(exc, Exception):
                raise
            raise CameraError(f"{self._where}: cannot set up the colour sensor: {exc}") from exc

    def _connected(self) -> list[tuple[str, str]] | None:
        """``(name, serial)`` of every RealSense plugged in, or None when the SDK cannot tell."""
        rs = self._rs
        try:
            return [(str(d.get_info(rs.camera_info.name)), str(d.get_info(rs.camera_info.serial_number)))
                    for d in rs.context().query_devices()]
        except Exception:  # noqa: BLE001 - only for a better message
            return None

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
        return check_frame(frame, self._where, self.width, self.height)

    def close(self) -> None:
        if self._pipeline is not None:
            try:
                self._pipeline.stop()
            finally:
                self._pipeline = None
