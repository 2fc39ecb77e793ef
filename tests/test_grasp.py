"""Grasps that can fail: each graspable thing has a grasp width (per labware kind, overridable in the lab
file); a close that ends on nothing, or on something much narrower, fails the pick with
"missed grasp: width W mm, expected V mm"."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bt_lab.clock import SimulatedClock
from bt_lab.config.grasp import expected_grasp_width_m
from bt_lab.config.lab import load_lab
from bt_lab.robot import READY_Q, Panda, plan_through
from bt_lab.robot.backends.sim import SimulatedRobot

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-c", "import sys; from bt_lab.cli import main; sys.exit(main())"]


@pytest.fixture(scope="module")
def panda():
    return Panda()


@pytest.fixture(scope="module")
def grasp_plan(panda):
    G = panda.fk(READY_Q)
    G[:3, 3] += [0.05, 0.05, -0.1]
    plan = plan_through(panda, READY_Q, [G])
    plan.events = [(len(plan.joint_path) - 1, "close")]
    return plan


def test_expected_widths_per_kind_and_per_item(tmp_path):
    lab = load_lab(ROOT / "devices" / "sim_lab.yaml")
    assert expected_grasp_width_m(lab, "beaker_pick") == pytest.approx(0.070)
    assert expected_grasp_width_m(lab, "vial_a_pick") == pytest.approx(0.028)
    assert expected_grasp_width_m(lab, "lid_b_on_vial") == pytest.approx(0.030)  # a pose of lid_b
    assert expected_grasp_width_m(lab, "vial_b_stand") == pytest.approx(0.028)
    assert expected_grasp_width_m(lab, "camera_view") is None
    text = (ROOT / "devices" / "sim_lab.yaml").read_text()
    old = "  beaker:           {kind: beaker, at: beaker_pick}"
    assert old in text
    custom = tmp_path / "lab.yaml"
    custom.write_text(text.replace(old, "  beaker:           {kind: beaker, at: beaker_pick, grasp_width: 62 mm}"))
    assert expected_grasp_width_m(load_lab(custom), "beaker_pick") == pytest.approx(0.062)


class _Hand(SimulatedRobot):
    """A simulated arm whose fingers stop at ``width`` m."""

    width = 0.0

    def _closed_on(self) -> float:
        return self.width


@pytest.mark.parametrize("width,expected,missed", [(0.0, 0.070, True), (0.028, 0.070, True),
                                                   (0.069, 0.070, False), (0.0, None, True), (0.03, None, False)])
def test_a_close_narrower_than_expected_fails(panda, grasp_plan, width, expected, missed):
    clock = SimulatedClock()
    arm = _Hand(panda, clock)
    arm.width = width
    arm.expect_grasp(expected)
    arm.start(grasp_plan)
    while arm.poll().running:
        clock.advance_to(arm.next_deadline())
    status = arm.poll()
    if missed:
        assert status.failed
        want = f"expected {expected * 1e3:.1f} mm" if expected else "expected an object"
        assert status.reason.startswith(f"missed grasp: width {width * 1e3:.1f} mm") and want in status.reason
        np.testing.assert_allclose(arm.q(), grasp_plan.joint_path[-1])  # holds at the grasp row
    else:
        assert status.done
    assert arm.gripper_width() == pytest.approx(width)  # the true width


def test_without_an_expectation_the_bare_simulated_arm_does_not_check(panda, grasp_plan):
    clock = SimulatedClock()
    arm = SimulatedRobot(panda, clock)  # closes to 0 on nothing, as before: no labware, no check
    arm.start(grasp_plan)
    while arm.poll().running:
        clock.advance_to(arm.next_deadline())
    assert arm.poll().done


def test_missed_grasp_fault_fails_the_pick_and_ends_the_run_safe(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run(CLI + ["run", "trees/pick_pour_place.yaml", "--out", str(out), "--quiet",
                              "--fault", "missed-grasp@0s"], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert r.returncode == 1, r.stdout + r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed"
    assert "pick at beaker_pick" in summary["reason"]
    assert "missed grasp: width 0.0 mm, expected 70.0 mm" in summary["reason"]
    events = [json.loads(x) for x in (out / "journal.jsonl").read_text().splitlines()]
    assert events[-1]["event"] == "safe_state"
    world = json.loads((out / "sim_state.json").read_text())
    assert world["held"] is None and world["things"]["beaker"]["at"] == "beaker_pick"


def test_a_good_grasp_reports_the_things_width(tmp_path):
    from bt_lab.learning.library import SkillLibrary
    from bt_lab.sim.lab import simulated_bench

    lab = load_lab(ROOT / "devices" / "sim_lab.yaml")
    bench = simulated_bench(lab, SimulatedClock())
    try:
        skill = SkillLibrary(None)["pick"]
        plan = skill.plan(bench.robot.robot, bench.robot.q(), {skill.object_order[0]: lab.pose("beaker_pick")})
        bench.robot.expect_grasp(expected_grasp_width_m(lab, "beaker_pick"))
        bench.robot.start(plan)
        while bench.robot.poll().running:
            bench.clock.advance_to(bench.robot.next_deadline())
        assert bench.robot.poll().done
        assert bench.robot.gripper_width() == pytest.approx(0.070)  # fingers stopped on the beaker
        assert bench.world.held == "beaker"
    finally:
        bench.close()


def test_franky_missed_grasp_fails_with_the_width(panda, grasp_plan, monkeypatch):
    from test_robot_backend import fake_franky_module

    from bt_lab.robot.backends.franky import FrankyRobot

    log = []
    monkeypatch.setitem(sys.modules, "franky", fake_franky_module(log))
    arm = FrankyRobot("172.16.0.2", panda, SimulatedClock())
    arm.expect_grasp(0.028)
    arm.start(grasp_plan)
    arm._arm.finish()
    arm.poll()
    assert log[-1][0] == "grasp_async" and log[-1][1] == pytest.approx(0.028)
    arm._hand.width = 0.0  # closed on nothing
    arm._hand.futures[-1].ready = True
    status = arm.poll()
    assert status.failed and status.reason == "missed grasp: width 0.0 mm, expected 28.0 mm"


def test_bad_robot_model_and_realtime_are_located_errors(tmp_path):
    text = (ROOT / "devices" / "franka_sim_lab.yaml").read_text()
    bad = tmp_path / "lab.yaml"
    bad.write_text(text.replace("  model: fr3", "  model: fr4").replace("  realtime: ignore", "  realtime: maybe"))
    r = subprocess.run(CLI + ["run", "trees/pick_pour_place.yaml", "--lab", str(bad)], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"{bad}:12:10: robot model must be one of: panda, fr3; got 'fr4' (did you mean 'fr3'?)" in r.stderr
    assert f"{bad}:14:13: robot realtime must be one of: enforce, ignore" in r.stderr
    lab = load_lab(ROOT / "devices" / "franka_sim_lab.yaml")
    assert (lab.robot.backend, lab.robot.model, lab.robot.host, lab.robot.realtime) == \
        ("franky", "fr3", "127.0.0.1", "ignore")
    assert load_lab(ROOT / "devices" / "sim_lab.yaml").robot.model == "panda"


def test_a_robot_model_in_capitals_is_refused_with_its_spelling(tmp_path):
    text = (ROOT / "devices" / "franka_sim_lab.yaml").read_text()
    bad = tmp_path / "lab.yaml"
    bad.write_text(text.replace("  model: fr3", "  model: FR3").replace("  realtime: ignore", "  realtime: no"))
    r = subprocess.run(CLI + ["plan", "trees/pick_pour_place.yaml", "--lab", str(bad)], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"{bad}:12:10: robot model must be one of: panda, fr3; got 'FR3' (did you mean 'fr3'?)" in r.stderr
    assert f"{bad}:14:13: robot realtime must be one of: enforce, ignore; got 'no'" in r.stderr
