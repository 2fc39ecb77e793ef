"""Bringing a real arm to the start joints (bt_lab.run.start_pose), on the simulated arm's interface."""

from pathlib import Path

import numpy as np
import pytest

from bt_lab.clock import SimulatedClock
from bt_lab.config.lab import load_lab
from bt_lab.robot import Panda
from bt_lab.robot.backends.sim import SimulatedRobot
from bt_lab.run.start_pose import StartPoseError, bring_to_start, start_move_guard

ROOT = Path(__file__).resolve().parent.parent
SIM_LAB = ROOT / "devices" / "sim_lab.yaml"
#: where franky-sim starts its arm
FRANKY_SIM_Q = np.array([0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785])


@pytest.fixture(scope="module")
def panda():
    return Panda()


def arm_at(panda, q):
    clock = SimulatedClock()
    return SimulatedRobot(panda, clock, q0=q), clock


def lab_with_box(tmp_path, position, size):
    text = SIM_LAB.read_text()
    lab = tmp_path / "lab.yaml"
    box = f"  shelf: {{kind: box, position: {[float(x) for x in position]}, size: {[float(x) for x in size]}}}\n"
    lab.write_text(text.replace("\nlabware:\n", "\nlabware:\n" + box, 1))
    return load_lab(lab)


def test_the_arm_is_brought_from_where_franky_sim_leaves_it_along_a_clear_line(panda):
    arm, clock = arm_at(panda, FRANKY_SIM_Q)
    guard = start_move_guard(load_lab(SIM_LAB), panda)
    assert bring_to_start(arm, panda.q_ready, sleep=clock.advance, guard=guard)
    np.testing.assert_allclose(arm.q(), panda.q_ready, atol=1e-9)
    assert not bring_to_start(arm, panda.q_ready, sleep=clock.advance, guard=guard)  # already there


def test_a_move_to_the_start_joints_through_labware_is_refused_before_the_arm_moves(tmp_path, panda):
    arm, clock = arm_at(panda, FRANKY_SIM_Q)
    path = np.linspace(FRANKY_SIM_Q, panda.q_ready, 41)
    tool = panda.fk(path[20])[:3, 3]  # halfway: a shelf across the fingers there
    lab = lab_with_box(tmp_path, np.round(tool - [0.0, 0.0, 0.015], 3), [0.12, 0.12, 0.03])
    for end in (0, 40):  # the shelf is clear of the arm at both ends of the line
        assert start_move_guard(lab, panda)(path[end:end + 1], 0.08) is None
    with pytest.raises(StartPoseError, match=r"the move to the start joints .* would collide: \S+ would hit "
                                             r"shelf \d+ % of the way, [\d.]+ mm deep; bring the arm nearer"):
        bring_to_start(arm, panda.q_ready, sleep=clock.advance, guard=start_move_guard(lab, panda))
    np.testing.assert_allclose(arm.q(), FRANKY_SIM_Q, atol=1e-12)
    assert not arm.poll().running


def test_an_arm_too_far_from_the_start_joints_is_not_moved(panda):
    q = panda.q_ready.copy()
    q[0] += 1.7
    arm, clock = arm_at(panda, q)
    with pytest.raises(StartPoseError, match=r"1\.700 rad from the start joints at panda_joint1"):
        bring_to_start(arm, panda.q_ready, sleep=clock.advance)
    np.testing.assert_allclose(arm.q(), q, atol=1e-12)
