"""The lab file: typed records, poses, defaults, cross-references, located problems."""

import math
import os
from pathlib import Path

import numpy as np
import pytest

from bt_lab.config.lab import default_lab_path, load_lab, loads_lab, rotation_from_rpy, rpy_from_rotation
from bt_lab.config.located import ConfigError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SIM_LAB = os.path.join(ROOT, "devices", "sim_lab.yaml")
REAL_LAB = os.path.join(ROOT, "devices", "real_lab.example.yaml")

MINIMAL = """\
lab: tiny
objects:
  spout: {position: [0.5, 0.1, 0.2], yaw: 90 deg}
  flask: {position: [0.4, 0.0, 0.1]}
dispensers:
  NaOH:
    valve: 2
    at: spout
    concentration: 0.45 M
    reservoir: {capacity: 250 mL, volume: 200 mL}
    calibration: {flow: 0.5 mL/s, at_volume: 200 mL}
relays:
  heater: {channel: 0}
probes:
  ph: {kind: pH, vessel: flask}
"""


def problems_of(text):
    with pytest.raises(ConfigError) as e:
        loads_lab(text, "lab.yaml")
    return [(p.line, p.col, p.message) for p in e.value.problems]


def test_the_sim_lab_holds_what_the_paper_protocols_use():
    lab = load_lab(SIM_LAB)
    assert lab.backend == "sim" and lab.arduino.port == "sim"
    for name in ("vial_a_pick", "vial_b_pick", "vial_a_stand", "vial_b_stand", "lid_a_pick",
                 "lid_b_pick", "lid_a_regrasp", "lid_b_regrasp", "lid_a_on_vial",
                 "lid_b_on_vial", "stir_plate", "beaker_pick", "flask", "camera_view"):
        assert name in lab.objects
    assert set(lab.dispensers) == {"KAuCl4", "T-80", "FeSO4", "NaOH"}
    assert set(lab.relays) == {"heater", "stir_plate"}
    for d in lab.dispensers.values():
        assert d.at in lab.objects
    assert lab.vials["vial_b"].stir_bar and not lab.vials["vial_a"].stir_bar
    assert lab.camera.name == "wrist" and lab.camera.intrinsics.matrix[0, 0] == 615.0


def test_sim_lab_objects_are_where_a_panda_reaches():
    lab = load_lab(SIM_LAB)
    for obj in lab.objects.values():
        x, y, z = obj.position
        # z may lie a little below the bench: a lid's pose is the vial-taught pick skill's frame
        assert 0.3 <= x <= 0.65 and abs(y) < 0.45 and -0.05 <= z <= 0.35, obj.name  # gold dispensers at 0.33


def test_real_lab_example_uses_real_drivers():
    lab = load_lab(REAL_LAB)
    assert lab.backend == "real" and lab.arduino.port == "/dev/ttyACM0"
    assert {p.driver for p in lab.probes.values()} == {"godirect"}
    assert lab.probes["ph"].device == "GDX-PH 0F1001A2"
    assert lab.camera.driver == "realsense" and lab.camera.device == "819112070701"
    assert lab.robot.backend == "panda-python"
    assert set(lab.objects) == set(load_lab(SIM_LAB).objects)


def test_default_lab_path_is_the_sim_lab():
    assert os.path.samefile(default_lab_path(), SIM_LAB)


def test_minimal_lab_units_defaults_and_poses():
    lab = loads_lab(MINIMAL)
    d = lab.dispensers["NaOH"]
    assert (d.valve, d.at, d.concentration_mm) == (2, "spout", 450.0)
    assert d.reservoir.volume_ml == 200.0 and d.calibration.flow_ml_per_s == 0.5
    assert lab.probes["ph"].kind == "ph" and lab.probes["ph"].driver == "sim"
    assert lab.camera is None and lab.arduino.watchdog_s == 2.0
    pose = lab.objects["spout"].pose
    np.testing.assert_allclose(pose[:3, 3], [0.5, 0.1, 0.2])
    np.testing.assert_allclose(pose[:3, 0], [0, 1, 0], atol=1e-12)  # yaw 90 deg turns x to y
    assert not pose.flags.writeable
    assert lab.pose("spout").flags.writeable
    assert lab.names("reagent") == {"NaOH"} and lab.names("camera") == set()


def test_rpy_convention_and_inverse():
    R = rotation_from_rpy(0.1, -0.4, 2.0)
    Rz = rotation_from_rpy(0, 0, 2.0)
    Ry = rotation_from_rpy(0, -0.4, 0)
    Rx = rotation_from_rpy(0.1, 0, 0)
    np.testing.assert_allclose(R, Rz @ Ry @ Rx, atol=1e-12)
    np.testing.assert_allclose(rpy_from_rotation(R), (0.1, -0.4, 2.0), atol=1e-12)


def test_yaw_and_rpy_must_agree():
    text = MINIMAL.replace("yaw: 90 deg}", "yaw: 90 deg, rpy: [0 deg, 0 deg, 90 deg]}")
    assert loads_lab(text).objects["spout"].rpy[2] == pytest.approx(math.pi / 2)
    text = MINIMAL.replace("yaw: 90 deg}", "yaw: 90 deg, rpy: [0 deg, 0 deg, 10 deg]}")
    assert any("disagree" in m for _, _, m in problems_of(text))


def test_with_poses_replaces_one_object():
    lab = loads_lab(MINIMAL)
    T = np.eye(4)
    T[:3, 3] = [0.6, 0.0, 0.1]
    moved = lab.with_poses({"flask": T})
    np.testing.assert_allclose(moved.objects["flask"].position, [0.6, 0.0, 0.1])
    np.testing.assert_allclose(lab.objects["flask"].position, [0.4, 0.0, 0.1])
    with pytest.raises(KeyError):
        lab.with_poses({"nope": T})


def test_cross_references_and_duplicates_are_located():
    text = MINIMAL + """\
  thermo: {kind: temperature, vessel: bucket}
  other: {kind: conductivity, vessel: flask}
"""
    text = text.replace("at: spout", "at: spuot").replace("relays:\n  heater: {channel: 0}",
                                                          "relays:\n  heater: {channel: 0}\n"
                                                          "  stirrer: {channel: 0}")
    found = problems_of(text)
    messages = " | ".join(m for _, _, m in found)
    assert "no object named 'spuot' in the lab (did you mean 'spout'?)" in messages
    assert "channel 0 is already used by relay 'heater'" in messages
    assert "no object or vial named 'bucket'" in messages
    assert "kind must be one of: ph, temperature" in messages
    assert (8, 9) in [(line, col) for line, col, m in found if "spuot" in m]


def test_unknown_keys_at_every_level_are_errors():
    text = MINIMAL.replace("valve: 2", "valve: 2\n    valves: 3").replace(
        "lab: tiny", "lab: tiny\ncolour: blue")
    found = problems_of(text)
    assert (2, 1) in [(line, col) for line, col, _ in found]
    assert any("unknown key 'valves' in dispenser 'NaOH' (did you mean 'valve'?)" in m
               for _, _, m in found)


def test_reservoir_and_calibration_are_checked():
    text = MINIMAL.replace("volume: 200 mL}", "volume: 300 mL}").replace(
        "flow: 0.5 mL/s", "flow: -0.5 mL/s")
    messages = [m for _, _, m in problems_of(text)]
    assert any("more than its capacity" in m for m in messages)
    assert any("flow must be more than zero" in m for m in messages)


def test_real_backend_needs_a_port():
    text = MINIMAL.replace("lab: tiny", "lab: tiny\nbackend: real")
    assert any("needs an 'arduino' section" in m for _, _, m in problems_of(text))


def test_vial_click_inside_the_image():
    text = MINIMAL + """\
camera:
  intrinsics: {fx: 600, fy: 600, cx: 320, cy: 240}
vials:
  v: {click: [700, 10]}
"""
    found = problems_of(text)
    assert any("outside the 640x480 image" in m for _, _, m in found)


def test_missing_lab_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_lab(str(tmp_path / "none.yaml"))


CAMERA = """\
camera:
  driver: {driver}
  intrinsics: {{fx: 600, fy: 600, cx: 320, cy: 240}}
"""


def test_real_devices_keys_and_their_defaults():
    sim = load_lab(SIM_LAB)
    assert sim.arduino.boot_wait_s == 0.0  # the emulator does not reset on open
    assert (sim.camera.warmup_frames, sim.camera.exposure, sim.camera.white_balance) == (30, "lock", "lock")
    assert sim.camera.brightness_drift == 8.0 and sim.camera.serial is None
    real = load_lab(REAL_LAB)
    assert real.arduino.boot_wait_s == 2.0  # a classic Uno's bootloader
    assert real.camera.serial == "819112070701"  # the RealSense serial, from its text device
    # (backend: real: since issue 9 a port other than 'sim' under backend: sim is refused, not ignored)
    text = "backend: real\n" + MINIMAL + CAMERA.format(driver="realsense") + """\
  serial: "819112070702"
  warmup_frames: 5
  exposure: 180
  white_balance: AUTO
  brightness_drift: 12.5
arduino: {port: /dev/ttyUSB0, boot_wait: 1500 ms}
"""
    text = text.replace("probes:\n  ph: {kind: pH, vessel: flask}",
                        "probes:\n  ph: {kind: pH, vessel: flask, driver: godirect, godirect: {serial: 0F1002Q7}}")
    lab = loads_lab(text, "lab.yaml")
    c = lab.camera
    assert (c.serial, c.warmup_frames, c.exposure, c.white_balance, c.brightness_drift) == \
        ("819112070702", 5, 180.0, "auto", 12.5)
    assert lab.arduino.boot_wait_s == 1.5
    assert lab.probes["ph"].device == "0F1002Q7"


def test_real_devices_keys_are_checked_and_located():
    text = MINIMAL.replace("probes:\n  ph: {kind: pH, vessel: flask}",
                           "probes:\n  ph: {kind: pH, vessel: flask, driver: godirect,"
                           " godirect: {device: GDX-PH 0F1002Q7, serial: 0F1002Q7}}")
    text += CAMERA.format(driver="opencv") + """\
  serial: "123"
  warmup_frames: -1
  exposure: fixed
  white_balance: -5
  brightness_drift: 0
arduino: {port: sim, boot_wait: 1 h}
"""
    problems = problems_of(text)
    messages = " | ".join(m for _, _, m in problems)
    assert "give the device's name or its serial, not both" in messages
    assert "camera serial is for driver: realsense (this one is opencv)" in messages
    assert "camera warmup_frames" in messages
    assert "camera exposure must be a number, 'lock' or 'auto'; got 'fixed'" in messages
    assert "camera white_balance" in messages and "camera brightness_drift" in messages
    assert "arduino boot_wait" in messages
    assert len(problems) == 7 and all(line > 0 and col > 0 for line, col, _ in problems)


@pytest.mark.parametrize("key", ["device", "serial"])
def test_a_realsense_serial_written_as_a_bare_number_is_a_located_problem(key):
    # YAML reads 819112070701 unquoted as an integer (and 012345 loses its leading zero): taken as
    # no serial, the run would open whichever RealSense is plugged in.
    text = MINIMAL + CAMERA.format(driver="realsense") + f"  {key}: 819112070701\n"
    problems = problems_of(text)
    assert len(problems) == 1, problems
    line, col, message = problems[0]
    assert line == text.splitlines().index(f"  {key}: 819112070701") + 1 and col == len(key) + 5
    assert "RealSense" in message and "quote" in message and '"819112070701"' in message


def test_a_real_lab_cannot_simulate_a_probe_or_the_camera():
    # The real bench has no simulated probes or camera (they would read a simulated flask): the
    # lab file says so where it is written, not the bench when the run starts.
    text = Path(REAL_LAB).read_text()
    text = text.replace("    driver: godirect          # Vernier Go Direct pH sensor over Bluetooth LE\n"
                        "    vessel: flask\n    godirect: {device: GDX-PH 0F1001A2}\n",
                        "    driver: sim\n    vessel: flask\n")
    text = text.replace("  driver: realsense           # Intel RealSense D415 on the wrist\n", "  driver: sim\n")
    assert text.count("driver: sim") == 2
    problems = problems_of(text)
    lines = text.splitlines()
    at = [i + 1 for i, line in enumerate(lines) if line.strip() == "driver: sim"]
    assert [(line, col) for line, col, _ in problems] == [(at[0], 13), (at[1], 11)], problems
    assert "probe 'ph' driver sim needs backend: sim" in problems[0][2]
    assert "camera driver sim needs backend: sim" in problems[1][2]
    robot_sim = Path(REAL_LAB).read_text().replace(
        "backend: panda-python      # the original Panda (libfranka 0.9); franky for an FR3", "backend: sim")
    assert loads_lab(robot_sim, "lab.yaml").robot.backend == "sim"  # a simulated arm with the real devices


def test_two_probes_naming_one_go_direct_device_is_a_located_problem():
    text = Path(REAL_LAB).read_text().replace("godirect: {device: GDX-TMP 0F2002B3}", "godirect: {serial: 0f1001a2}")
    problems = problems_of(text)
    assert len(problems) == 1, problems
    line, col, message = problems[0]
    assert text.splitlines()[line - 1].strip() == "godirect: {serial: 0f1001a2}"
    assert "probe 'thermometer' godirect: 0f1001a2 is the device of probe 'ph' (GDX-PH 0F1001A2)" in message

