"""``bt-lab devices check`` and the device settings a run journals: the simulated lab, and a real lab
file whose devices are the real drivers against the emulator on a pty and stand-ins of the vendor
packages (godirect, pyrealsense2)."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import serial
from test_camera import fake_pyrealsense2
from test_godirect import PH, TMP, stand_in_godirect

from bt_lab.clock import SimulatedClock
from bt_lab.config.lab import load_lab
from bt_lab.config.located import ConfigError
from bt_lab.drivers.cameras.opencv import OpenCVCamera
from bt_lab.run.devices_check import check_devices, format_table
from bt_lab.run.journal import read_journal
from bt_lab.sim.arduino import ArduinoEmulator
from bt_lab.testing import make_context, mock_bench, tick_until
from bt_lab.tree.builder import build_tree
from bt_lab.tree.loader import loads_protocol

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-c", "import sys; from bt_lab.cli import main; sys.exit(main())"]


def bt_lab(*args):
    return subprocess.run(CLI + list(args), cwd=ROOT, capture_output=True, text=True, timeout=240)


def test_devices_check_passes_on_the_simulated_lab():
    r = bt_lab("devices", "check", "--lab", "devices/sim_lab.yaml")
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("name"))
    assert lines[header].split() == ["name", "driver", "status", "reading"]
    rows = {line.split()[0]: line for line in lines[header + 2:] if line and not line.startswith("all ")}
    assert set(rows) == {"arduino", "ph", "thermometer", "wrist", "robot"}
    assert all("  OK  " in row for row in rows.values())
    assert "firmware btio v1" in rows["arduino"] and "6 valves" in rows["arduino"]
    assert "degC" in rows["thermometer"]
    assert "640x480" in rows["wrist"] and "mean colour BGR" in rows["wrist"]
    assert "all 5 devices OK" in r.stdout


def test_devices_check_reports_a_bad_lab_file_located_with_exit_2(tmp_path):
    bad = tmp_path / "lab.yaml"
    bad.write_text((ROOT / "devices/sim_lab.yaml").read_text().replace("  width: 640", "  width: wide"))
    r = bt_lab("devices", "check", "--lab", str(bad))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert f"{bad}:" in r.stderr and "camera width" in r.stderr


def real_lab(tmp_path, port, camera="realsense"):
    text = (ROOT / "devices/real_lab.example.yaml").read_text()
    text = text.replace("backend: panda-python      # the original Panda (libfranka 0.9); franky for an FR3",
                        "backend: sim")
    text = text.replace("port: /dev/ttyACM0         # Arduino UNO R4 WiFi with the L293D shield",
                        f"port: {port}\n  boot_wait: 0.4 s")
    text = text.replace("godirect: {device: GDX-PH 0F1001A2}", "godirect: {device: GDX-PH 0F1002Q7}")
    text = text.replace("godirect: {device: GDX-TMP 0F2002B3}", "godirect: {serial: 1A2B3C}")
    assert "backend: sim" in text and "boot_wait" in text and "1A2B3C" in text
    path = tmp_path / "real_lab.yaml"
    path.write_text(text)
    return load_lab(str(path))


@pytest.fixture
def classic_uno():
    emu = ArduinoEmulator(watchdog_s=2.0, reset_on_open_s=0.3)
    emu.start()
    yield emu
    emu.stop()


def test_devices_check_on_a_real_lab_reads_every_device_once(tmp_path, monkeypatch, classic_uno):
    godirect = stand_in_godirect([PH, TMP])
    rs = fake_pyrealsense2(np.full((480, 640, 3), (40, 80, 160), np.uint8))
    monkeypatch.setitem(sys.modules, "godirect", godirect)
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    lab = real_lab(tmp_path, classic_uno.path)
    rows = {r.name: r for r in check_devices(lab, probe_timeout_s=5.0)}
    table = format_table(list(rows.values()))
    assert all(r.ok for r in rows.values()), table
    assert rows["arduino"].reading.startswith("firmware btio v1")
    assert classic_uno.resets == 1  # one opening, the bootloader waited out
    assert not any(classic_uno.relays) and not any(classic_uno.valves)
    assert rows["ph"].reading.startswith("4.0") and "(GDX-PH 0F1002Q7)" in rows["ph"].reading
    assert "degC (GDX-TMP 1A2B3C)" in rows["thermometer"].reading
    assert godirect.state["quit"] == 1 and godirect.state["scans"] == 1
    assert rows["wrist"].reading.startswith("640x480, mean colour BGR (40, 80, 160), exposure locked at warm-up")
    assert rs.calls["serial"] == "819112070701" and rs.calls["stopped"]
    assert rows["robot"].reading.startswith("q = [")


def test_devices_check_goes_on_after_a_device_fails(tmp_path, monkeypatch, classic_uno):
    godirect = stand_in_godirect([PH])  # the thermometer is off
    monkeypatch.setitem(sys.modules, "godirect", godirect)
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake_pyrealsense2(fail_start=True))
    rows = {r.name: r for r in check_devices(real_lab(tmp_path, classic_uno.path), probe_timeout_s=5.0)}
    assert [n for n, r in rows.items() if not r.ok] == ["thermometer", "wrist"]
    assert "probe 'thermometer' [1A2B3C]: no Go Direct device matches '1A2B3C'" in rows["thermometer"].reading
    assert "found: GDX-PH 0F1002Q7" in rows["thermometer"].reading
    assert "No device connected" in rows["wrist"].reading
    assert rows["ph"].ok and rows["arduino"].ok and rows["robot"].ok
    assert godirect.state["quit"] == 1


def test_a_run_journals_the_cameras_settings_and_each_images_brightness(tmp_path):
    proto = tmp_path / "snap.yaml"
    proto.write_text("protocol: snap\ntree:\n  sequence:\n    - capture: {name: first, vial: vial_a}\n"
                     "    - wait: 1 h\n    - capture: {name: later, vial: vial_a}\n")
    r = bt_lab("run", str(proto), "--out", str(tmp_path / "run"), "--quiet")
    assert r.returncode == 0, r.stderr
    events = read_journal(tmp_path / "run")
    settings = [e for e in events if e["event"] == "camera_settings"]
    assert len(settings) == 1
    assert settings[0]["driver"] == "sim" and settings[0]["exposure"]["mode"] == "fixed (simulated)"
    assert settings[0]["brightness_drift"] == 8.0
    images = [e for e in events if e["event"] == "action_finished" and e["kind"] == "image"]
    assert len(images) == 2 and all(0 < e["brightness"] < 255 for e in images)
    assert not [e for e in events if e["event"] == "camera_drift"]


def test_a_brightness_drift_is_journalled_with_the_image(tmp_path):
    pattern = str(tmp_path / "f_%03d.png")
    for i, level in enumerate([120, 121, 150]):  # the lab's lights went on before the third image
        cv2.imwrite(pattern % i, np.full((48, 64, 3), level, np.uint8))
    clock = SimulatedClock()
    bench = mock_bench(clock=clock)
    bench.camera = OpenCVCamera(pattern, width=64, height=48, brightness_drift=10)
    ctx = make_context(bench)
    text = "protocol: p\ntree:\n  sequence:\n" + "".join(f"    - capture: {{name: img{i}}}\n" for i in range(3))
    root = build_tree(loads_protocol(text, lab=bench.lab).root, ctx)
    tick_until(root, clock)
    drift = [e for e in ctx.recorder.events if e["event"] == "camera_drift"]
    assert len(drift) == 1 and drift[0]["image"] == "img2"
    assert drift[0]["brightness"] == pytest.approx(150.0)
    assert "drifted by +30.0 grey levels" in drift[0]["warning"]


def test_the_real_cameras_locked_settings_and_the_probes_devices_are_journalled(monkeypatch):
    from bt_lab.drivers.bench import Bench
    from bt_lab.drivers.cameras.realsense import RealSenseCamera
    from bt_lab.drivers.probes.godirect import GoDirectPhProbe
    from bt_lab.run.devices_check import record_device_settings
    from bt_lab.tree.context import Recorder

    monkeypatch.setitem(sys.modules, "pyrealsense2", fake_pyrealsense2(np.zeros((480, 640, 3), np.uint8)))
    monkeypatch.setitem(sys.modules, "godirect", stand_in_godirect([PH]))
    clock = SimulatedClock()
    bench = Bench(lab=load_lab(str(ROOT / "devices/real_lab.example.yaml")), clock=clock, robot=None)
    bench.camera = RealSenseCamera(serial="819112070701", warmup_frames=10, white_balance=4500)
    bench.probes["ph"] = GoDirectPhProbe(device="0F1002Q7", period_s=0.05, clock=clock, name="ph")
    bench.probes["ph"].open()
    try:
        recorder = Recorder()
        record_device_settings(bench, recorder)
    finally:
        bench.probes["ph"].close()
        bench.camera.close()
    (settings,) = [e for e in recorder.events if e["event"] == "camera_settings"]
    assert settings["driver"] == "realsense" and settings["serial"] == "819112070701"
    assert settings["warmup_frames"] == 10
    assert settings["exposure"]["mode"] == "locked at warm-up" and settings["exposure"]["value"] > 100
    assert settings["white_balance"] == {"mode": "lab file", "value": 4500.0}
    assert [e for e in recorder.events if e["event"] == "probe_device"] == \
        [{"event": "probe_device", "probe": "ph", "device": "GDX-PH 0F1002Q7"}]


def test_ctrl_c_during_a_real_devices_check_closes_the_probes_already_open(tmp_path, monkeypatch, classic_uno):
    import bt_lab.run.bench as real_bench

    godirect = stand_in_godirect([PH, TMP])
    monkeypatch.setitem(sys.modules, "godirect", godirect)
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake_pyrealsense2(np.zeros((480, 640, 3), np.uint8)))
    opened = []

    def probe_then_ctrl_c(p, clock):
        if opened:  # Ctrl-C while the second probe connects
            raise KeyboardInterrupt
        opened.append(real_bench._probe_before(p, clock))
        return opened[-1]

    monkeypatch.setattr(real_bench, "_probe_before", real_bench._probe, raising=False)
    monkeypatch.setattr(real_bench, "_probe", probe_then_ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        check_devices(real_lab(tmp_path, classic_uno.path), probe_timeout_s=5.0)
    assert len(opened) == 1 and not opened[0].is_open
    assert godirect.state["closed"] == ["GDX-PH 0F1002Q7"] and godirect.state["quit"] == 1
    assert not any(classic_uno.relays) and not any(classic_uno.valves)


def test_a_sim_lab_that_names_real_drivers_is_not_reported_as_checking_them(tmp_path):
    # A real lab file whose author forgot 'backend: real' (the default is sim): every device is
    # simulated, so the table must not say the Go Direct probe, the RealSense or the port were OK.
    text = (ROOT / "devices/real_lab.example.yaml").read_text().replace("backend: real\n", "")
    lab_file = tmp_path / "forgot_backend.yaml"
    lab_file.write_text(text)
    with pytest.raises(ConfigError, match="backend: sim uses the in-process emulator"):
        load_lab(str(lab_file))  # the board's port is the first thing that gives the mistake away
    lab_file.write_text(text.replace("port: /dev/ttyACM0", "port: sim"))
    lab = load_lab(str(lab_file))
    assert lab.backend == "sim" and lab.probes["ph"].driver == "godirect" and lab.camera.driver == "realsense"
    rows = {r.name: r for r in check_devices(lab)}
    assert all(r.ok for r in rows.values()), format_table(list(rows.values()))
    assert rows["arduino"].driver == "serial sim (emulator on a pty)"
    assert rows["ph"].driver == "sim ph (lab: godirect)"
    assert rows["thermometer"].driver == "sim temperature (lab: godirect)"
    assert rows["wrist"].driver == "sim (lab: realsense)"
    assert rows["robot"].driver == "sim (lab: panda-python)"
    r = bt_lab("devices", "check", "--lab", str(lab_file))
    assert r.returncode == 0, r.stderr
    assert "backend sim: every device above is simulated" in r.stdout and "backend: real" in r.stdout
    plain = bt_lab("devices", "check", "--lab", "devices/sim_lab.yaml")
    assert "every device above is simulated" not in plain.stdout  # a lab that says sim needs no note


def test_ctrl_c_while_the_real_bench_opens_closes_what_was_opened(tmp_path, monkeypatch, classic_uno):
    import serial

    import bt_lab.run.bench as real_bench
    from bt_lab.clock import WallClock

    godirect = stand_in_godirect([PH, TMP])
    monkeypatch.setitem(sys.modules, "godirect", godirect)
    probe = real_bench._probe

    def probe_then_ctrl_c(p, clock):
        if p.name == "thermometer":  # Ctrl-C during the second probe's BLE scan
            raise KeyboardInterrupt
        return probe(p, clock)

    monkeypatch.setattr(real_bench, "_probe", probe_then_ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        real_bench.real_bench(real_lab(tmp_path, classic_uno.path), WallClock())
    assert godirect.state["closed"] == ["GDX-PH 0F1002Q7"] and godirect.state["quit"] == 1
    with serial.Serial(classic_uno.path, exclusive=True):  # the driver let go of the port
        pass


def test_after_a_resume_the_drift_is_measured_from_the_runs_first_image(tmp_path):
    # The 1 h image was taken before the run stopped, the 5 h one after `bt-lab resume` reopened the
    # camera: the drift guard must compare the 5 h image with the run's first image, not with the
    # first image the new process happened to take.
    proto = tmp_path / "snap.yaml"
    proto.write_text("protocol: snap\ntree:\n  sequence:\n    - capture: {name: first, vial: vial_a}\n"
                     "    - wait: 4 h\n    - capture: {name: later, vial: vial_a}\n")
    folder = tmp_path / "run"
    r = bt_lab("run", str(proto), "--out", str(folder), "--quiet")
    assert r.returncode == 0, r.stderr
    journal = folder / "journal.jsonl"
    lines = journal.read_text().splitlines()
    events = [json.loads(line) for line in lines]
    first = next(i for i, e in enumerate(events) if e["event"] == "action_finished" and e["kind"] == "image")
    assert not [e for e in events if e["event"] == "camera_drift"]
    # As if the run was killed after its first image, in a session whose light was 40 grey levels
    # brighter than the resumed session's:
    events[first]["brightness"] += 40.0
    kept = [json.dumps(e) for e in events[:first + 1]]
    kept += [line for line in lines[first + 1:first + 3] if json.loads(line)["event"] == "node_finished"]
    journal.write_text("\n".join(kept) + "\n")
    r = bt_lab("resume", str(folder), "--quiet")
    assert r.returncode == 0, r.stdout + r.stderr
    after = read_journal(folder)
    images = [e for e in after if e["event"] == "action_finished" and e["kind"] == "image"]
    assert [e["name"] for e in images] == ["first", "later"]
    drift = [e for e in after if e["event"] == "camera_drift"]
    assert len(drift) == 1 and drift[0]["image"] == "later", drift
    assert "drifted by -40.0 grey levels" in drift[0]["warning"]


def test_a_lab_channel_the_board_does_not_have_fails_the_check_and_the_bench(tmp_path, monkeypatch, classic_uno):
    # The board answers (6 valves, 2 relays), but the lab wires NaOH to valve 7 and the stirrer to
    # relay 2: the run would fail at its first NaOH dose, hours in. The check and the bench say so first.
    from bt_lab.clock import WallClock
    from bt_lab.run.bench import real_bench

    godirect = stand_in_godirect([PH, TMP])
    monkeypatch.setitem(sys.modules, "godirect", godirect)
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake_pyrealsense2(np.zeros((480, 640, 3), np.uint8)))
    path = tmp_path / "lab.yaml"
    real_lab(tmp_path, classic_uno.path)
    text = (tmp_path / "real_lab.yaml").read_text()
    text = text.replace("    valve: 3\n", "    valve: 7\n").replace("stir_plate: {channel: 1}", "stir_plate: {channel: 2}")
    path.write_text(text)
    lab = load_lab(str(path))
    rows = {r.name: r for r in check_devices(lab, probe_timeout_s=5.0)}
    assert not rows["arduino"].ok and rows["ph"].ok and rows["wrist"].ok
    reading = rows["arduino"].reading
    assert "the board has 6 valves (0-5) and 2 relays (0-1)" in reading
    assert "dispenser 'NaOH' valve 7" in reading and "relay 'stir_plate' channel 2" in reading
    assert "firmware btio v1" in reading
    godirect = stand_in_godirect([PH, TMP])
    monkeypatch.setitem(sys.modules, "godirect", godirect)
    with pytest.raises(ValueError, match=r"dispenser 'NaOH' valve 7.*the board has 6 valves"):
        real_bench(lab, WallClock())
    assert godirect.state["scans"] == 0  # refused before any probe was looked for
    with serial.Serial(classic_uno.path, exclusive=True):  # and the port was let go
        pass
