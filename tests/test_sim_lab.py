"""The simulated lab, end to end: the real Arduino driver over pyserial on a real pty to the firmware
emulator, real dispensers, the learned skills planned for devices/sim_lab.yaml and run on the simulated
arm, the world that carries, dispenses and pours, and the chemistry the probes and the camera see."""

from __future__ import annotations

import math
import os
import threading

import numpy as np
import pytest

from bt_lab.clock import SimulatedClock
from bt_lab.config.lab import load_lab
from bt_lab.config.labware import VESSELS
from bt_lab.drivers.arduino import ArduinoDisconnected
from bt_lab.drivers.cameras.base import CameraError
from bt_lab.drivers.colour import delta_e, vial_colour
from bt_lab.drivers.probes.base import ProbeError
from bt_lab.learning.library import SkillLibrary
from bt_lab.learning.synthetic import load_demo_scene
from bt_lab.sim.lab import FAULTS, simulated_bench
from bt_lab.sim.world import VIEW_DISTANCE_M, WRIST_CAMERA_MOUNT, SimWorld

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SIM_LAB = os.path.join(ROOT, "devices", "sim_lab.yaml")
DEMO_SCENE = os.path.join(ROOT, "devices", "demo_scene.yaml")


@pytest.fixture(scope="module")
def lab():
    return load_lab(SIM_LAB)


@pytest.fixture(scope="module")
def skills():
    return SkillLibrary(os.path.join(ROOT, "skills"))


@pytest.fixture
def bench(lab):
    bench = simulated_bench(lab, SimulatedClock(), seed=0)
    yield bench
    bench.close()


def run_skill(bench, skills, skill_name, obj, pose=None):
    """Plan a learned skill for lab object ``obj`` (or ``pose``) and run it to the end on the clock."""
    skill = skills[skill_name]
    target = bench.lab.pose(obj) if pose is None else pose
    plan = skill.plan(bench.robot.robot, bench.robot.q(), {skill.object_order[0]: target})
    assert plan.success, plan.message
    bench.robot.start(plan.joint_path, plan.events)
    while True:
        status = bench.robot.poll()
        if not status.running:
            break
        bench.clock.advance_to(bench.robot.next_deadline())
    assert status.done, status


def dispense(bench, reagent, volume_ml):
    dispenser = bench.dispensers[reagent]
    dispenser.start(volume_ml)
    while not dispenser.poll():
        bench.clock.advance_to(dispenser.next_deadline())
    return dispenser.last_volume_ml


def measure(bench, probe_name):
    probe = bench.probes[probe_name]
    probe.request()
    while True:
        reading = probe.poll()
        if reading is not None:
            return reading.value
        bench.clock.advance(0.5)


def pty_fds():
    out = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("/dev/pts/") or target == "/dev/ptmx":
            out.append(target)
    return sorted(out)


def bench_threads():
    return [t.name for t in threading.enumerate() if t.name.startswith("arduino")]


# ----------------------------------------------------------------------------------------------


def test_glassware_and_camera_geometry_are_those_of_the_demonstration_scene():
    scene = load_demo_scene(DEMO_SCENE)
    for kind in ("vial", "beaker", "lid"):
        v = scene.vessels[kind]
        assert (VESSELS[kind].diameter_m, VESSELS[kind].height_m) == pytest.approx((v["diameter"], v["height"]))
        if kind != "lid":
            assert VESSELS[kind].grasp_height_m == pytest.approx(v["grasp_height"])
    # A lid is handled with the skills taught on a vial: its lab frame is that skill's (docs/lab-file.md),
    # so its grasp point sits where a vial's does, which is the lid's rim.
    lid, vial = scene.vessels["lid"], scene.vessels["vial"]
    assert VESSELS["lid"].grasp_height_m == pytest.approx(vial["grasp_height"])
    assert lid["grasp_height"] < lid["height"]  # the lid's own rim is lower than a vial's grasp
    assert VESSELS["knob"].grasp_height_m == pytest.approx(-scene.vessels["knob"]["grasp_depth"])
    np.testing.assert_allclose(WRIST_CAMERA_MOUNT, scene.camera_mount, atol=1e-12)
    assert VIEW_DISTANCE_M == pytest.approx(scene.view_distance)


def top_down_tool(point):
    """A tool pose at ``point`` (m) with the tool's z axis pointing down, as a top-down grasp."""
    tool = np.diag([1.0, -1.0, -1.0, 1.0])
    tool[:3, 3] = point
    return tool


def test_world_rules_grasp_snap_dispense_and_stir_bar_without_devices(lab):
    clock = SimulatedClock()
    world = SimWorld(lab, clock)
    vial = world.things["vial_a"]
    world.gripper("close", top_down_tool(vial.grasp_point + [0.01, 0.0, 0.0]))
    assert world.held == "vial_a"
    spout = lab.pose("kaucl4_dispenser")[:3, 3]
    world.arm_moved(top_down_tool(spout - [0.0, 0.0, 0.05]))  # held under the outlet
    world.valve_opened("KAuCl4", clock.now())
    world.delivered("KAuCl4", 4.0, clock.now())
    world.arm_moved(top_down_tool(lab.pose("t80_dispenser")[:3, 3] - [0.0, 0.0, 0.05]))
    world.valve_opened("T-80", clock.now())
    world.delivered("T-80", 10.0, clock.now())
    assert world.contents("vial_a") == {"KAuCl4": 4.0, "T-80": 10.0} and vial.gold is not None
    stand = lab.pose("vial_b_stand")[:3, 3]  # on the stir plate
    world.arm_moved(top_down_tool(stand + [0.0, 0.015, VESSELS["vial"].grasp_height_m + 0.003]))
    world.gripper("open", top_down_tool(stand + [0.0, 0.015, VESSELS["vial"].grasp_height_m + 0.003]))
    assert world.held is None and world.at("vial_a") == "vial_b_stand"
    np.testing.assert_allclose(world.pose("vial_a"), lab.pose("vial_b_stand"))
    world.relay_changed("stir_plate", True, clock.now())
    world.knob_turned(on=True)
    assert not world.stirred("vial_a")  # no stir bar in it
    world.gripper("close", top_down_tool([0.3, 0.3, 0.2]))  # nothing there
    assert world.held is None and world.log[-1]["event"] == "grasped_nothing"


def test_the_bench_has_every_device_of_the_lab_file(bench, lab):
    assert set(bench.dispensers) == set(lab.dispensers)
    assert set(bench.relays) == set(lab.relays) and set(bench.probes) == set(lab.probes)
    assert bench.vials == {"vial_a": (320, 300), "vial_b": (320, 300)}
    assert set(bench.faults) == set(FAULTS)
    assert bench.robot.robot.tcp == lab.robot.tcp
    status = bench.arduino.status()  # over the wire, from the emulator
    assert len(status["valves"]) >= 4 and not any(status["valves"]) and not any(status["relays"])
    assert bench.dispensers["FeSO4"].fill_ml == lab.dispensers["FeSO4"].reservoir.volume_ml
    world = bench.world
    assert {n: world.at(n) for n in ("vial_a", "vial_b", "beaker", "lid_a", "lid_b", "flask")} == {
        "vial_a": "vial_a_pick", "vial_b": "vial_b_pick", "beaker": "beaker_pick", "lid_a": "lid_a_pick",
        "lid_b": "lid_b_pick", "flask": "flask"}
    assert world.things["vial_b"].stir_bar and not world.things["vial_a"].stir_bar
    assert not world.things["lid_a"].is_container and world.things["flask"].is_container
    flows = [r.flow_ml_per_s / lab.dispensers[name].calibration.flow_ml_per_s
             for name, r in world.reservoirs.items()]
    assert all(0.98 <= f <= 1.02 for f in flows) and len(set(flows)) == len(flows)


def test_the_heater_relay_heats_the_flask_and_the_thermometer_sees_it(bench):
    heater = bench.relays["heater"]
    start = measure(bench, "thermometer")
    assert start == pytest.approx(22.0, abs=0.5)
    heater.set(True)
    assert heater.confirmed() is True
    assert bench.arduino.status()["relays"][bench.lab.relays["heater"].channel]
    readings = []
    while not readings or readings[-1][1] < 45.0:
        bench.clock.advance(60.0)
        readings.append((bench.clock.now(), measure(bench, "thermometer")))
        assert len(readings) < 120, "the flask never reached 45 degC"
    values = [v for _, v in readings]
    assert all(b > a - 0.5 for a, b in zip(values, values[1:]))  # rises (up to probe noise)
    assert 5 * 60 < readings[-1][0] < 30 * 60
    heater.set(False)
    bench.clock.advance(1800.0)
    assert measure(bench, "thermometer") < values[-1] - 5.0


def test_magnetite_collect_pour_and_titrate_to_ph_12(bench, skills):
    world = bench.world
    run_skill(bench, skills, "pick", "beaker_pick")
    assert world.held == "beaker" and world.at("beaker") is None
    run_skill(bench, skills, "predispense", "feso4_dispenser")
    dispense(bench, "FeSO4", 100.0)
    in_beaker = world.contents("beaker")["FeSO4"]
    assert in_beaker == pytest.approx(world.reservoirs["FeSO4"].delivered_ml)  # all of it, nothing spilled
    assert 97.0 < in_beaker < 103.0 and not world.spills
    run_skill(bench, skills, "postdispense", "feso4_dispenser")
    run_skill(bench, skills, "pour", "flask")
    assert world.contents("beaker") == {} and world.contents("flask") == {"FeSO4": pytest.approx(in_beaker)}
    run_skill(bench, skills, "place", "beaker_pick")
    assert world.held is None and world.at("beaker") == "beaker_pick"

    ph = [measure(bench, "ph")]
    doses = 0
    while ph[-1] < 12.0:
        dispense(bench, "NaOH", 4.0)  # the NaOH spout drips straight into the flask
        doses += 1
        ph.append(measure(bench, "ph"))
        assert doses < 80, "pH 12 never reached"
    assert ph[0] < 3.0 and 48 <= doses <= 58  # ~210 mL of 0.45 M NaOH for 100 mL of 0.45 M FeSO4
    assert sum(b < a - 0.1 for a, b in zip(ph, ph[1:])) == 0
    naoh = world.contents("flask")["NaOH"]
    assert naoh == pytest.approx(world.reservoirs["NaOH"].delivered_ml)
    assert naoh == pytest.approx(4.0 * doses, rel=0.03)
    assert not world.spills


def test_liquid_with_nothing_under_the_spout_or_the_lip_is_spilled(bench, skills):
    world = bench.world
    dispense(bench, "KAuCl4", 2.0)  # the arm holds nothing
    assert [s.source for s in world.spills] == ["dispenser KAuCl4"]
    assert world.spills[0].contents["KAuCl4"] == pytest.approx(2.0, rel=0.03)
    assert all(world.contents(n) == {} for n in world.containers)
    run_skill(bench, skills, "pick", "beaker_pick")
    run_skill(bench, skills, "predispense", "feso4_dispenser")
    dispense(bench, "FeSO4", 20.0)
    run_skill(bench, skills, "postdispense", "feso4_dispenser")
    away = bench.lab.pose("flask")
    away[:3, 3] += [-0.12, 0.05, 0.0]  # pour where the flask is not
    run_skill(bench, skills, "pour", "flask", pose=away)
    assert world.spills[-1].source == "beaker" and world.spills[-1].contents["FeSO4"] > 19.0
    assert world.contents("beaker") == {} and world.contents("flask") == {}


def test_gold_vials_change_colour_over_hours_and_the_stirred_one_first(bench, skills):
    world, camera = bench.world, bench.camera
    for vial in ("vial_a", "vial_b"):
        run_skill(bench, skills, "pick", f"{vial}_pick")
        assert world.held == vial
        for reagent, ml in (("KAuCl4", 4.0), ("T-80", 10.0)):
            spout = bench.lab.dispensers[reagent].at
            run_skill(bench, skills, "predispense", spout)
            dispense(bench, reagent, ml)
            run_skill(bench, skills, "postdispense", spout)
        run_skill(bench, skills, "place", f"{vial}_stand")
        assert world.at(vial) == f"{vial}_stand"
        assert world.contents(vial) == {"KAuCl4": pytest.approx(4.0, rel=0.03),
                                        "T-80": pytest.approx(10.0, rel=0.03)}
    bench.relays["stir_plate"].set(True)
    assert not world.stirred("vial_b")  # the knob is still at off
    run_skill(bench, skills, "stirrer", "stir_plate")
    assert world.knob_angle_rad == pytest.approx(-math.radians(90.0), abs=math.radians(5.0))
    assert world.stirred("vial_b") and not world.stirred("vial_a") and world.held is None

    image = camera.capture()  # the arm is above the stir plate: no vial in view
    assert camera.last_subject is None
    assert camera.renderer.last_liquid_mask is not None and not camera.renderer.last_liquid_mask.any()

    start = bench.clock.now()
    colours = {"vial_a": [], "vial_b": []}
    for hours in (0.0, 1.0, 5.0):
        bench.clock.advance_to(start + hours * 3600.0)
        for vial in colours:
            run_skill(bench, skills, "view", f"{vial}_stand")
            image = camera.capture()
            assert camera.last_subject == vial
            colours[vial].append(vial_colour(image, bench.vials[vial]))
    for series in colours.values():
        assert series[0][2] > 25.0  # pale yellow at first
        assert series[-1][1] > 45.0 and delta_e(series[0], series[-1]) > 30.0  # ruby red after 5 h
    change_1h = {v: delta_e(s[0], s[1]) for v, s in colours.items()}
    assert change_1h["vial_b"] > change_1h["vial_a"] + 10.0

    world.knob_turned(on=False)
    assert not world.stirred("vial_b")


def test_make_safe_turns_the_heater_off_and_closes_the_valves(bench):
    bench.relays["heater"].set(True)
    bench.relays["stir_plate"].set(True)
    bench.dispensers["FeSO4"].start(50.0)  # valve open, not polled
    status = bench.arduino.status()
    assert status["valves"][bench.lab.dispensers["FeSO4"].valve] and all(status["relays"][:2])
    done = bench.make_safe()
    assert not any("FAILED" in step for step in done)
    status = bench.arduino.status()
    assert not any(status["valves"]) and not any(status["relays"])
    assert not bench.dispensers["FeSO4"].busy
    assert bench.world.relays_on == {"heater": False, "stir_plate": False}
    assert not bench.world.things["flask"].mantle.relay_on


def test_serial_disconnect_fault(bench):
    bench.relays["heater"].set(True)
    bench.faults["serial-disconnect"]()
    with pytest.raises(ArduinoDisconnected):
        bench.arduino.status()
    with pytest.raises(ArduinoDisconnected):
        bench.relays["heater"].set(False)
    assert not bench.world.relays_on["heater"]  # the board lost power: its relay dropped
    assert any("FAILED" in step for step in bench.make_safe())  # tried, reported, did not raise


def test_ph_dropout_fault(bench):
    dispense(bench, "NaOH", 4.0)
    assert measure(bench, "ph") > 13.0  # NaOH alone in the flask
    bench.faults["ph-dropout"]()
    probe = bench.probes["ph"]
    probe.request()
    bench.clock.advance(2.0)
    with pytest.raises(ProbeError):
        probe.poll()
    bench.clock.advance(200.0)
    assert measure(bench, "ph") > 13.0
    assert measure(bench, "thermometer") == pytest.approx(22.0, abs=0.5)  # only the pH probe drops out


def test_camera_fail_fault(bench):
    assert bench.camera.capture().shape == (480, 640, 3)
    bench.faults["camera-fail"]()
    with pytest.raises(CameraError):
        bench.camera.capture()
    bench.camera.repair()
    assert bench.camera.capture().dtype == np.uint8


def test_robot_stop_fault(bench, skills):
    skill = skills["pick"]
    plan = skill.plan(bench.robot.robot, bench.robot.q(), {"vial": bench.lab.pose("vial_a_pick")})
    bench.robot.start(plan.joint_path, plan.events)
    bench.clock.advance(1.0)
    assert bench.robot.poll().running
    bench.faults["robot-stop"]()
    status = bench.robot.poll()
    assert status.failed and status.reason == "robot-stop" and 0.0 < status.progress < 1.0
    # The backend ran its automatic error recovery (issue 10): the arm holds and a new motion starts.
    assert bench.robot.recoveries == 1
    q_held = bench.robot.q()
    bench.clock.advance(2.0)
    np.testing.assert_allclose(bench.robot.q(), q_held)
    bench.robot.start(bench.robot.q()[None, :])


def test_close_leaves_no_thread_and_no_pty_open(lab):
    simulated_bench(lab, SimulatedClock()).close()  # warm: the firmware core is built and cached
    fds, threads = pty_fds(), bench_threads()
    bench = simulated_bench(lab, SimulatedClock())
    emulator = bench.world.emulator
    assert emulator.running and len(pty_fds()) > len(fds) and len(bench_threads()) > len(threads)
    bench.relays["heater"].set(True)
    bench.close()
    assert not emulator.running
    assert bench_threads() == threads and pty_fds() == fds
    assert not bench.world.relays_on["heater"]


def test_the_sim_only_parts_are_the_sim_benchs_and_a_plain_bench_has_none(bench, lab):
    """``simulated_bench`` returns a ``SimBench`` (its world and faults typed); a ``Bench`` has neither, so a
    fault scheduled on one is journalled as unavailable, not raised."""
    from bt_lab.drivers.bench import Bench
    from bt_lab.run.session import _FaultSchedule
    from bt_lab.sim.lab import SimBench
    from bt_lab.tree.context import Recorder

    assert isinstance(bench, SimBench) and isinstance(bench.world, SimWorld)
    plain = Bench(lab=lab, clock=SimulatedClock(), robot=None)
    assert not hasattr(plain, "world") and not hasattr(plain, "faults")
    recorder = Recorder()
    schedule = _FaultSchedule([("ph-dropout", 5.0)], plain, recorder)
    schedule.due(10.0)
    assert [e["event"] for e in recorder.events] == ["fault_unavailable"]
    recorder = Recorder()
    schedule = _FaultSchedule([("ph-dropout", 5.0)], bench, recorder)
    schedule.due(10.0)
    assert [e["event"] for e in recorder.events] == ["fault_injected"]
    with pytest.raises(ProbeError):
        bench.world.ph("flask")
