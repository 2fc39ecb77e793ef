"""Cameras: OpenCV's VideoCapture on real files, RealSense against a stand-in module, and the
simulated camera's rendering."""

import sys
import types

import cv2
import numpy as np
import pytest

from bt_lab.drivers.camera import Camera, CameraError, OpenCVCamera, RealSenseCamera
from bt_lab.drivers.colour import delta_e, vial_colour
from bt_lab.sim.camera import SimulatedCamera, VialView, render_vial_scene
from bt_lab.sim.chemistry import GoldReduction


class FakeClock:
    def __init__(self, t=0.0):
        self.t = float(t)

    def now(self):
        return self.t


def write_frames(tmp_path, n, size=(64, 48)):
    pattern = str(tmp_path / "frame_%03d.png")
    for i in range(n):
        frame = np.zeros((size[1], size[0], 3), np.uint8)
        frame[..., 2] = 40 * i  # red channel (BGR) tells the frames apart
        cv2.imwrite(pattern % i, frame)
    return pattern


def test_opencv_camera_reads_an_image_sequence_in_order(tmp_path):
    pattern = write_frames(tmp_path, 3)
    with OpenCVCamera(pattern, width=64, height=48) as camera:
        assert isinstance(camera, Camera)
        frames = [camera.capture() for _ in range(3)]
        assert [f.shape for f in frames] == [(48, 64, 3)] * 3
        assert [int(f[0, 0, 2]) for f in frames] == [0, 40, 80]
        assert frames[0].dtype == np.uint8
        with pytest.raises(CameraError, match="no frame"):
            camera.capture()  # the end of the sequence is a lost camera


def test_opencv_camera_reads_a_video_file(tmp_path):
    path = str(tmp_path / "clip.avi")
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    assert writer.isOpened()
    for i in range(4):
        writer.write(np.full((48, 64, 3), 60 * i, np.uint8))
    writer.release()
    camera = OpenCVCamera(path, width=64, height=48, warmup_frames=1)
    frame = camera.capture()
    assert abs(float(frame.mean()) - 60.0) < 6.0  # frame 1, after one warm-up frame (MJPG is lossy)
    camera.close()
    with pytest.raises(CameraError, match="closed"):
        camera.capture()


def test_opencv_camera_errors_name_the_camera(tmp_path):
    with pytest.raises(CameraError, match="cannot be opened"):
        OpenCVCamera(str(tmp_path / "missing_%03d.png"))
    pattern = write_frames(tmp_path, 1)
    with pytest.raises(CameraError, match="delivers 64x48 frames, the lab file asks for 640x480"):
        OpenCVCamera(pattern, width=640, height=480)
    assert OpenCVCamera(pattern, width=None, height=None).capture().shape == (48, 64, 3)


def fake_pyrealsense2(frame=None, fail_start=False):
    rs = types.ModuleType("pyrealsense2")
    rs.stream = types.SimpleNamespace(color="color")
    rs.format = types.SimpleNamespace(bgr8="bgr8")
    calls = {}

    class Config:
        def enable_device(self, serial):
            calls["serial"] = serial

        def enable_stream(self, *args):
            calls["stream"] = args

    class ColourFrame:
        def __bool__(self):
            return frame is not None

        def get_data(self):
            return frame

    class Frames:
        def get_color_frame(self):
            return ColourFrame()

    class Pipeline:
        def start(self, config):
            if fail_start:
                raise RuntimeError("No device connected")
            calls["started"] = True

        def wait_for_frames(self, timeout_ms):
            calls["timeout_ms"] = timeout_ms
            return Frames()

        def stop(self):
            calls["stopped"] = True

    rs.pipeline, rs.config, rs.calls = Pipeline, Config, calls
    return rs


def test_realsense_missing_package_gives_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(CameraError, match=r"pip install 'bt-lab\[realsense\]'"):
        RealSenseCamera()


def test_realsense_colour_stream(monkeypatch):
    frame = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    rs = fake_pyrealsense2(frame)
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    camera = RealSenseCamera(serial="123", timeout_s=1.5)
    image = camera.capture()
    np.testing.assert_array_equal(image, frame)
    assert image is not frame  # a copy: the SDK reuses its buffers
    assert rs.calls["stream"] == ("color", 640, 480, "bgr8", 30) and rs.calls["serial"] == "123"
    assert rs.calls["timeout_ms"] == 1500
    camera.close()
    assert rs.calls["stopped"]
    with pytest.raises(CameraError):
        camera.capture()


def test_realsense_errors(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake_pyrealsense2(fail_start=True))
    with pytest.raises(CameraError, match="No device connected"):
        RealSenseCamera()
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake_pyrealsense2(frame=None))
    with pytest.raises(CameraError, match="no colour frame"):
        RealSenseCamera().capture()


def test_simulated_camera_shows_the_gold_reduction_at_clock_time():
    clock = FakeClock()
    vial = GoldReduction(clock, stirred=True)
    camera = SimulatedCamera(vial, clock, seed=0)
    view = camera.view
    before = camera.capture()
    assert before.shape == (480, 640, 3) and before.dtype == np.uint8
    clock.t = 3 * 3600.0
    after = camera.capture()
    lab_before, lab_after = vial_colour(before, view.click_point), vial_colour(after, view.click_point)
    assert lab_after[1] - lab_before[1] > 40  # a* rose: ruby red
    assert delta_e(lab_after, vial.colour_lab()) < 3.0


def test_simulated_camera_is_seedable_and_noisy():
    a = SimulatedCamera((60.0, 20.0, 10.0), FakeClock(), seed=4).capture()
    b = SimulatedCamera((60.0, 20.0, 10.0), FakeClock(), seed=4).capture()
    c = SimulatedCamera((60.0, 20.0, 10.0), FakeClock(), seed=5).capture()
    np.testing.assert_array_equal(a, b)
    assert np.abs(a.astype(int) - c.astype(int)).mean() > 1.0


def test_simulated_camera_show_moves_and_recolours_the_vial():
    clock = FakeClock()
    camera = SimulatedCamera((90.0, -5.0, 30.0), clock, seed=0)
    moved = VialView(centre_x=150, bottom_y=400, width=80, height=220)
    camera.show(lambda t: (40.0, 55.0, 28.0), view=moved)
    image = camera.capture()
    assert camera.last_liquid_mask[:, :100].sum() == 0 and camera.last_liquid_mask[:, 100:200].sum() > 0
    assert delta_e(vial_colour(image, moved.click_point), (40.0, 55.0, 28.0)) < 3.0


def test_render_rejects_a_background_of_the_wrong_size():
    with pytest.raises(ValueError, match="background"):
        render_vial_scene((50.0, 0.0, 0.0), background=np.zeros((10, 10, 3)))
