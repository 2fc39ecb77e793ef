"""Cameras: OpenCV's VideoCapture on real files, RealSense against a stand-in module, and the
simulated camera's rendering."""

import re
import sys
import types

import cv2
import numpy as np
import pytest

from bt_lab.clock import SimulatedClock
from bt_lab.drivers.cameras.base import Camera, CameraError
from bt_lab.drivers.cameras.opencv import OpenCVCamera
from bt_lab.drivers.cameras.realsense import RealSenseCamera
from bt_lab.drivers.colour import delta_e, vial_colour
from bt_lab.sim.camera import SimulatedCamera, VialView, render_vial_scene
from bt_lab.sim.chemistry import GoldReduction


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


def fake_pyrealsense2(frame=None, fail_start=False, options=("exposure", "white_balance", "gain"),
                      refuse_set=False, serial="819112070701", connected=None):
    """A stand-in of pyrealsense2: pipeline -> pipeline_profile -> device -> first_color_sensor, whose
    automatic exposure and white balance move on with every frame while they are enabled.
    ``connected``: the (name, serial) of each camera plugged in, for ``context().query_devices()``;
    a pipeline asked for another serial fails to start, as the SDK's does. None: any serial opens."""
    rs = types.ModuleType("pyrealsense2")
    rs.stream = types.SimpleNamespace(color="color")
    rs.format = types.SimpleNamespace(bgr8="bgr8")
    rs.option = types.SimpleNamespace(enable_auto_exposure="enable_auto_exposure", exposure="exposure",
                                      enable_auto_white_balance="enable_auto_white_balance",
                                      white_balance="white_balance", gain="gain")
    rs.camera_info = types.SimpleNamespace(serial_number="serial_number", name="name")
    calls = {"frames": 0, "set": []}

    class Sensor:
        def __init__(self):
            self.values = {"enable_auto_exposure": 1.0, "exposure": 100.0, "enable_auto_white_balance": 1.0,
                           "white_balance": 3000.0, "gain": 64.0}

        def supports(self, option):
            return option in options or option.startswith("enable_")

        def get_option(self, option):
            if not self.supports(option):
                raise RuntimeError(f"option {option} not supported")
            return self.values[option]

        def set_option(self, option, value):
            if refuse_set and not option.startswith("enable_"):
                raise RuntimeError("set_xu(id=...) failed! Last Error: Input/output error")
            if not self.supports(option):
                raise RuntimeError(f"option {option} not supported")
            calls["set"].append((option, value))
            self.values[option] = float(value)

        def next_frame(self):  # the automatic controls converge on 166 and 4600 K
            if self.values["enable_auto_exposure"]:
                self.values["exposure"] += 0.3 * (166.0 - self.values["exposure"])
                self.values["gain"] += 0.3 * (16.0 - self.values["gain"])
            if self.values["enable_auto_white_balance"]:
                self.values["white_balance"] += 0.3 * (4600.0 - self.values["white_balance"])

    sensor = Sensor()
    rs.sensor = sensor

    class Device:
        def first_color_sensor(self):
            return sensor

        def get_info(self, info):
            return serial if calls.get("serial") in (None, serial) else calls["serial"]

    class Profile:
        def get_device(self):
            return Device()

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
            if fail_start or (connected is not None and calls.get("serial") not in
                              [number for _, number in connected]):
                raise RuntimeError("No device connected")
            calls["started"] = True
            return Profile()

        def wait_for_frames(self, timeout_ms):
            calls["timeout_ms"] = timeout_ms
            calls["frames"] += 1
            sensor.next_frame()
            return Frames()

        def stop(self):
            calls["stopped"] = True

    class Plugged:
        def __init__(self, name, number):
            self.info = {"name": name, "serial_number": number}

        def get_info(self, info):
            return self.info[info]

    class Context:
        def query_devices(self):
            return [Plugged(*c) for c in (connected if connected is not None else [("Intel RealSense D415", serial)])]

    rs.pipeline, rs.config, rs.context, rs.calls = Pipeline, Config, Context, calls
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
    clock = SimulatedClock()
    vial = GoldReduction(clock, stirred=True)
    camera = SimulatedCamera(vial, clock, seed=0)
    view = camera.view
    before = camera.capture()
    assert before.shape == (480, 640, 3) and before.dtype == np.uint8
    clock.advance_to(3 * 3600.0)
    after = camera.capture()
    lab_before, lab_after = vial_colour(before, view.click_point), vial_colour(after, view.click_point)
    assert lab_after[1] - lab_before[1] > 40  # a* rose: ruby red
    assert delta_e(lab_after, vial.colour_lab()) < 3.0


def test_simulated_camera_is_seedable_and_noisy():
    a = SimulatedCamera((60.0, 20.0, 10.0), SimulatedClock(), seed=4).capture()
    b = SimulatedCamera((60.0, 20.0, 10.0), SimulatedClock(), seed=4).capture()
    c = SimulatedCamera((60.0, 20.0, 10.0), SimulatedClock(), seed=5).capture()
    np.testing.assert_array_equal(a, b)
    assert np.abs(a.astype(int) - c.astype(int)).mean() > 1.0


def test_simulated_camera_show_moves_and_recolours_the_vial():
    clock = SimulatedClock()
    camera = SimulatedCamera((90.0, -5.0, 30.0), clock, seed=0)
    moved = VialView(centre_x=150, bottom_y=400, width=80, height=220)
    camera.show(lambda t: (40.0, 55.0, 28.0), view=moved)
    image = camera.capture()
    assert camera.last_liquid_mask[:, :100].sum() == 0 and camera.last_liquid_mask[:, 100:200].sum() > 0
    assert delta_e(vial_colour(image, moved.click_point), (40.0, 55.0, 28.0)) < 3.0


def test_render_rejects_a_background_of_the_wrong_size():
    with pytest.raises(ValueError, match="background"):
        render_vial_scene((50.0, 0.0, 0.0), background=np.zeros((10, 10, 3)))


# --------------------------------------------------------------------------- held still for colour


def test_realsense_warms_up_then_locks_exposure_and_white_balance_where_auto_reached(monkeypatch):
    frame = np.full((480, 640, 3), 120, np.uint8)
    rs = fake_pyrealsense2(frame)
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    camera = RealSenseCamera(serial="819112070701", warmup_frames=12)
    values = rs.sensor.values
    assert values["enable_auto_exposure"] == 0 and values["enable_auto_white_balance"] == 0
    # the automatic controls ran for the 12 warm-up frames (100 -> ~166, 3000 K -> ~4600 K), then stopped
    expected_exposure = 166.0 - 66.0 * 0.7 ** 12
    assert values["exposure"] == pytest.approx(expected_exposure)
    assert values["white_balance"] == pytest.approx(4600.0 - 1600.0 * 0.7 ** 12)
    frames_before = rs.calls["frames"]
    assert frames_before == 12 + RealSenseCamera.SETTLE_FRAMES
    for _ in range(20):
        camera.capture()
    assert values["exposure"] == pytest.approx(expected_exposure)  # locked: no more drift
    settings = camera.settings
    assert settings["serial"] == "819112070701" and settings["warmup_frames"] == 12
    assert settings["exposure"]["mode"] == "locked at warm-up"
    assert settings["exposure"]["value"] == pytest.approx(expected_exposure)
    assert settings["exposure"]["gain"] == pytest.approx(16.0 + 48.0 * 0.7 ** 12)
    assert settings["white_balance"] == {"mode": "locked at warm-up", "value": pytest.approx(values["white_balance"])}
    # auto exposure is switched off before the value is written (the SDK drops a value set while auto runs)
    names = [option for option, _ in rs.calls["set"]]
    assert names.index("enable_auto_exposure") < names.index("exposure")
    camera.close()


def test_realsense_takes_the_lab_files_values_or_stays_auto(monkeypatch):
    rs = fake_pyrealsense2(np.zeros((480, 640, 3), np.uint8))
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    camera = RealSenseCamera(warmup_frames=0, exposure=200, white_balance="auto")
    assert rs.sensor.values["exposure"] == 200.0 and rs.sensor.values["enable_auto_exposure"] == 0
    assert rs.sensor.values["enable_auto_white_balance"] == 1
    assert camera.settings["exposure"]["mode"] == "lab file" and camera.settings["white_balance"]["mode"] == "auto"
    assert camera.settings["serial"] == "819112070701"  # read back from the device when none was asked
    with pytest.raises(ValueError, match="exposure must be"):
        RealSenseCamera(exposure="fixed")


def test_realsense_control_errors_name_the_camera_and_stop_the_stream(monkeypatch):
    rs = fake_pyrealsense2(np.zeros((480, 640, 3), np.uint8), refuse_set=True)
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    with pytest.raises(CameraError, match="RealSense 819112070701: cannot set exposure to 150.*Input/output"):
        RealSenseCamera(serial="819112070701", warmup_frames=2, exposure=150)
    assert rs.calls["stopped"]
    rs = fake_pyrealsense2(np.zeros((480, 640, 3), np.uint8), options=("exposure", "gain"))
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    with pytest.raises(CameraError, match="no white_balance control"):
        RealSenseCamera(warmup_frames=0, white_balance=4500)
    assert RealSenseCamera(warmup_frames=0).settings["white_balance"]["mode"] == "not adjustable"


def test_the_real_bench_passes_the_lab_files_serial_and_settings(monkeypatch, tmp_path):
    from bt_lab.config.lab import load_lab
    from bt_lab.run.bench import _camera

    rs = fake_pyrealsense2(np.zeros((480, 640, 3), np.uint8))
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    lab = load_lab("devices/real_lab.example.yaml")
    camera = _camera(lab.camera)
    assert rs.calls["serial"] == "819112070701"
    assert rs.calls["frames"] == 30 + RealSenseCamera.SETTLE_FRAMES  # the default warm-up
    text = open("devices/real_lab.example.yaml").read()
    for key, value in (("device", '"819112070702"'), ("warmup_frames", "5"), ("exposure", "180"),
                       ("white_balance", "4500")):
        text = re.sub(rf"(\n  {key}: )\S+", rf"\g<1>{value}", text, count=1)
    assert "warmup_frames: 5" in text and 'device: "819112070702"' in text
    path = tmp_path / "lab.yaml"
    path.write_text(text)
    rs = fake_pyrealsense2(np.zeros((480, 640, 3), np.uint8))
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    camera = _camera(load_lab(str(path)).camera)
    assert rs.calls["serial"] == "819112070702" and rs.calls["frames"] == 5 + RealSenseCamera.SETTLE_FRAMES
    assert camera.settings["exposure"] == {"mode": "lab file", "value": 180.0, "gain": pytest.approx(16 + 48 * 0.7 ** 5)}
    assert camera.settings["white_balance"] == {"mode": "lab file", "value": 4500.0}


def test_opencv_camera_drops_warmup_frames_and_records_what_it_could_not_lock(tmp_path):
    pattern = write_frames(tmp_path, 5)
    camera = OpenCVCamera(pattern, width=64, height=48, warmup_frames=3)
    assert int(camera.capture()[0, 0, 2]) == 120  # frame 3: frames 0-2 were the warm-up
    settings = camera.settings
    assert settings["warmup_frames"] == 3 and settings["driver"] == "opencv"
    assert settings["exposure"]["mode"] == "not adjustable"  # an image sequence has no exposure
    assert settings["white_balance"]["mode"] == "not adjustable"
    camera.close()
    with pytest.raises(CameraError, match="cannot set exposure to 50"):
        OpenCVCamera(pattern, width=64, height=48, exposure=50)


def test_brightness_drift_warns_but_a_vial_changing_colour_does_not(tmp_path):
    pattern = str(tmp_path / "f_%03d.png")
    for i, level in enumerate([120, 123, 140]):  # a lamp switched on before the third frame
        cv2.imwrite(pattern % i, np.full((48, 64, 3), level, np.uint8))
    camera = OpenCVCamera(pattern, width=64, height=48, brightness_drift=8)
    assert camera.check_brightness(camera.capture()) == (pytest.approx(120.0), None)
    assert camera.check_brightness(camera.capture()) == (pytest.approx(123.0), None)
    brightness, warning = camera.check_brightness(camera.capture())
    assert brightness == pytest.approx(140.0)
    assert "drifted by +20.0 grey levels" in warning and "limit 8" in warning
    clock = SimulatedClock()
    vial = GoldReduction(clock, stirred=True)
    sim = SimulatedCamera(vial, clock, seed=0)
    assert sim.check_brightness(sim.capture())[1] is None
    clock.advance_to(5 * 3600.0)  # pale yellow to ruby red
    assert sim.check_brightness(sim.capture())[1] is None


def test_a_realsense_serial_that_is_not_plugged_in_lists_the_cameras_that_are(monkeypatch):
    plugged = [("Intel RealSense D415", "819112070701"), ("Intel RealSense D435", "923322071234")]
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake_pyrealsense2(connected=plugged))
    with pytest.raises(CameraError) as info:
        RealSenseCamera(serial="819112070710")  # two digits swapped in the lab file
    message = str(info.value)
    assert message.startswith("RealSense 819112070710: not connected")
    assert "connected: Intel RealSense D415 819112070701, Intel RealSense D435 923322071234" in message
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake_pyrealsense2(connected=[]))
    with pytest.raises(CameraError, match=r"RealSense 819112070701: not connected \(no RealSense camera is"):
        RealSenseCamera(serial="819112070701")
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake_pyrealsense2(connected=plugged[:1]))
    with RealSenseCamera(serial="819112070701", warmup_frames=0) as camera:  # the right one opens
        assert camera.settings["serial"] == "819112070701"


def test_ctrl_c_during_the_warm_up_stops_the_stream_and_releases_the_camera(monkeypatch, tmp_path):
    # In a notebook, an interrupted open must not leave the RealSense streaming (and busy).
    rs = fake_pyrealsense2(np.zeros((480, 640, 3), np.uint8))
    waited = rs.pipeline.wait_for_frames

    def interrupted(self, timeout_ms):
        if rs.calls["frames"] == 3:
            raise KeyboardInterrupt
        return waited(self, timeout_ms)

    monkeypatch.setattr(rs.pipeline, "wait_for_frames", interrupted)
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    with pytest.raises(KeyboardInterrupt):
        RealSenseCamera(warmup_frames=30)
    assert rs.calls["started"] and rs.calls.get("stopped")

    released = []
    real_capture = cv2.VideoCapture

    class Capture:
        def __init__(self, device):
            self._capture = real_capture(device)
            self.reads = 0

        def read(self):
            self.reads += 1
            if self.reads == 2:
                raise KeyboardInterrupt
            return self._capture.read()

        def release(self):
            released.append(True)
            self._capture.release()

        def __getattr__(self, name):
            return getattr(self._capture, name)

    monkeypatch.setattr(cv2, "VideoCapture", Capture)
    with pytest.raises(KeyboardInterrupt):
        OpenCVCamera(write_frames(tmp_path, 5), width=64, height=48, warmup_frames=3)
    assert released == [True]


def test_the_camera_table_holds_every_real_driver_a_lab_file_may_name(tmp_path):
    """The factory's table is the lab file's vocabulary less "sim"; each row opens from the lab file's
    section (an OpenCV camera here, on an image sequence); a driver not in it is refused, named."""
    import dataclasses

    from bt_lab.config.lab import CAMERA_DRIVERS as LAB_CAMERA_DRIVERS
    from bt_lab.config.lab import load_lab
    from bt_lab.drivers.cameras import CAMERA_DRIVERS, make_camera

    assert set(CAMERA_DRIVERS) == set(LAB_CAMERA_DRIVERS) - {"sim"}
    assert all(issubclass(cls, Camera) and cls.from_lab is not Camera.from_lab for cls in CAMERA_DRIVERS.values())
    section = load_lab("devices/real_lab.example.yaml").camera
    pattern = write_frames(tmp_path, 5)
    opencv = dataclasses.replace(section, driver="opencv", device=pattern, width=64, height=48,
                                 warmup_frames=2, exposure="auto", white_balance="auto")
    camera = make_camera(opencv)
    try:
        assert isinstance(camera, OpenCVCamera) and camera.settings["warmup_frames"] == 2
        assert camera.capture().shape[2] == 3
    finally:
        camera.close()
    with pytest.raises(ValueError, match=r"camera .*: driver 'sim' is not a real driver"):
        make_camera(dataclasses.replace(section, driver="sim"))
