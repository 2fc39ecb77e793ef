"""The trajectory a Franka accepts (bt_lab.robot.timelaw) and the limit checker (bt_lab.robot.limits)."""

from __future__ import annotations

import numpy as np
import pytest

from bt_lab.robot import READY_Q, Panda, plan_through
from bt_lab.robot.limits import MODELS, check, robot_model
from bt_lab.robot.timelaw import Trajectory, TrajectoryError, tool_deviation, trajectory
from bt_lab.robot.timing import PANDA_A_MAX, path_timing
from bt_lab.run.preflight import preflight
from bt_lab.run.session import RunOptions, prepare

TREES = ("trees/pick_pour_place.yaml", "trees/magnetite.yaml", "trees/gold_nanoparticles.yaml")


@pytest.fixture(scope="module")
def panda():
    return Panda()


@pytest.fixture(scope="module")
def shipped_plans(panda):
    plans = []
    for tree in TREES:
        lab, skills, protocol = prepare(RunOptions(protocol=tree, lab=None, skills=None))
        for check_ in preflight(protocol, lab, skills, panda, panda.q_ready):
            assert check_.ok, check_.line()
            plans.append((tree, check_.name, check_.plan))
    return plans


def random_plans(panda, n, seed):
    """Seeded random multi-segment moves around the ready pose (two screw motions, a gripper event)."""
    rng = np.random.default_rng(seed)
    G0 = panda.fk(READY_Q)
    out = []
    while len(out) < n:
        poses, G = [], G0.copy()
        for _ in range(2):
            G = G.copy()
            G[:3, 3] += rng.uniform(-0.12, 0.12, size=3)
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            angle = rng.uniform(0, np.deg2rad(40))
            K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
            G[:3, :3] = (np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K) @ G[:3, :3]
            poses.append(G)
        plan = plan_through(panda, READY_Q, poses)
        if plan.success:
            plan.events = [(plan.segment_ends[0], "close")]
            out.append(plan)
    return out


def assert_accepted(traj: Trajectory, plan, panda, model):
    t, q = traj.sample(1000)
    assert q.shape == (len(t), 7) and t[0] == 0.0 and t[-1] >= traj.duration - 1e-12
    report = check(t, q, model, 0.3)
    assert report.worst <= 1.0, report.line()
    assert not report.position.any()
    np.testing.assert_allclose(q[0], plan.joint_path[0], atol=1e-12)
    np.testing.assert_allclose(q[-1], plan.joint_path[-1], atol=1e-12)
    assert tool_deviation(q, plan.joint_path, panda) <= 1e-3
    tool = np.array([panda.fk_se3(x).translation for x in q[::5]])
    assert np.linalg.norm(np.diff(tool, axis=0), axis=1).max() / 0.005 <= 0.25 * (1 + 1e-6)


@pytest.mark.parametrize("model", ["panda", "fr3"])
def test_every_motion_of_every_shipped_tree_is_within_the_limits(panda, shipped_plans, model):
    assert len(shipped_plans) >= 60
    for _, _, plan in shipped_plans:
        traj = trajectory(plan, model=model, speed_scale=0.3, robot=panda)
        assert_accepted(traj, plan, panda, model)


@pytest.mark.parametrize("model", ["panda", "fr3"])
def test_random_planned_moves_are_within_the_limits(panda, model):
    limits = robot_model(model)
    plans = [p for p in random_plans(panda, 14, seed=10 if model == "panda" else 11)
             if (p.joint_path >= limits.q_min).all() and (p.joint_path <= limits.q_max).all()]
    assert len(plans) >= 8  # (the planner plans in the Panda URDF's ranges; the FR3's joint 4 is shorter)
    for plan in plans:
        traj = trajectory(plan, model=model, speed_scale=0.3, robot=panda)
        assert_accepted(traj, plan, panda, model)


def test_the_arm_stops_only_at_gripper_events_and_the_ends(panda, shipped_plans):
    plan = next(p for tree, name, p in shipped_plans if "pick" in name and len(p.segment_ends) >= 2)
    traj = trajectory(plan, robot=panda)
    assert len(traj.stops) == len(plan.events)
    t, q = traj.sample(1000)
    speed = np.abs(np.diff(q, axis=0)).max(axis=1) * 1000
    at_rest = t[1:][speed < 1e-4]
    stop_times = np.array([0.0, *traj.stops, traj.duration])
    # Every standstill is at an event or an end: none at a planner's row or between screw motions.
    assert all(np.min(np.abs(stop_times - x)) < 0.02 for x in at_rest)
    for stop, (row, _) in zip(traj.stops, plan.events):
        np.testing.assert_allclose(traj.q_at(stop), plan.joint_path[row], atol=1e-12)
        np.testing.assert_allclose(traj.velocity_at(stop), 0.0, atol=1e-9)
    inner_ends = [r for r in plan.segment_ends if r not in {row for row, _ in plan.events} and r < len(plan.joint_path) - 1]
    assert inner_ends, "the plan should have a joint between screw motions without an event"


def test_the_old_time_law_was_jerky_and_the_new_one_is_not(panda, shipped_plans):
    # The figure: rows sampled on the old trapezoids exceed the Panda's acceleration limit.
    _, _, plan = shipped_plans[0]
    old = path_timing(plan.joint_path, panda.v_max, PANDA_A_MAX * 0.3, 0.3,
                      stop_rows=sorted({r for r, _ in plan.events} | set(plan.segment_ends)), robot=panda)
    t = np.arange(0.0, old.duration, 0.001)
    q_old = np.array([old.q_at(x) for x in t])
    assert check(t, q_old, "panda").acceleration.max() > 1.0  # over the *unscaled* limit
    traj = trajectory(plan, robot=panda)
    assert check(*traj.sample(1000), "panda", 0.3).worst <= 1.0


def test_speed_scale_and_models(panda, shipped_plans):
    _, _, plan = shipped_plans[0]
    slow = trajectory(plan, speed_scale=0.1, robot=panda)
    fast = trajectory(plan, speed_scale=0.3, robot=panda)
    assert slow.duration > fast.duration
    assert check(*slow.sample(), "panda", 0.1).worst <= 1.0
    assert set(MODELS) == {"panda", "fr3"}
    assert robot_model("fr3").a_max[1] == 10.0 and robot_model("panda").a_max[1] == 7.5
    with pytest.raises(ValueError, match="did you mean 'fr3'"):
        robot_model("fr4")


def test_bad_input(panda):
    with pytest.raises(TrajectoryError, match="shape"):
        trajectory(np.zeros((3, 6)), robot=panda)
    with pytest.raises(TrajectoryError, match="speed_scale"):
        trajectory(np.array([READY_Q, READY_Q + 0.1]), speed_scale=0.0, robot=panda)
    with pytest.raises(TrajectoryError, match="outside"):
        trajectory(np.array([READY_Q, READY_Q + 0.1]), events=[(5, "close")], robot=panda)
    one = trajectory(READY_Q[None, :], events=[(0, "close")], robot=panda)
    assert one.duration == 0.0 and one.stops == (0.0,)
    t, q = one.sample()
    np.testing.assert_allclose(q, READY_Q[None, :])


def test_checker_measures_finite_differences():
    t = np.arange(2001) * 0.001  # 0 .. 2 s
    q = np.zeros((len(t), 7))
    q[:, 1] = 0.5 * (1 - np.cos(2 * np.pi * t))  # at rest at both ends; v pi, a 2 pi^2 on joint 2
    report = check(t, q, "panda")
    assert report.velocity[1] == pytest.approx(np.pi / 2.175, rel=1e-3)
    assert report.acceleration[1] == pytest.approx(0.5 * (2 * np.pi) ** 2 / 7.5, rel=1e-2)
    assert report.worst_joint == 1 and report.position[3] == 1.0  # q4 = 0 is outside the Panda range
    step = np.zeros((10, 7))
    step[5:, 0] = 0.001  # a 1 mrad jump: an infinite-bandwidth command
    assert check(np.arange(10) * 0.001, step, "panda").jerk[0] > 100
    with pytest.raises(ValueError, match="constant rate"):
        check(np.array([0, 0.001, 0.003]), np.zeros((3, 7)), "panda")


def test_careless_input_is_refused_with_a_reason(panda):
    path = np.linspace(READY_Q, READY_Q + [0.3, 0.2, -0.1, 0.3, 0.1, -0.2, 0.4], 20)
    with pytest.raises(TrajectoryError, match=r"unknown gripper action 'wiggle' at row 3; expected 'close' or 'open'"):
        trajectory(path, events=[(3, "wiggle")], robot=panda)
    # a speed scale so small that a motion would last for days (the 1 kHz check alone would exhaust memory)
    with pytest.raises(TrajectoryError, match=r"speed_scale must be in \[0.01, 1\], got 1e-06"):
        trajectory(path, speed_scale=1e-6, robot=panda)
    assert trajectory(path, speed_scale=0.01, robot=panda).duration > 10.0
    bad = path.copy()
    bad[5, 2] = np.nan
    with pytest.raises(TrajectoryError, match="non-finite"):
        trajectory(bad, robot=panda)


def test_a_tool_tolerance_that_cannot_be_met_still_gives_a_trajectory_within_the_limits(panda):
    path = np.linspace(READY_Q, READY_Q + [0.3, 0.2, -0.1, 0.3, 0.1, -0.2, 0.4], 20)
    path[10] += [0.0, 0.05, 0.0, -0.05, 0.0, 0.05, 0.0]  # a bend the spline must round off
    traj = trajectory(path, robot=panda, tool_tol_m=1e-12)
    assert check(*traj.sample(1000), "panda", 0.3).worst <= 1.0
    assert 0.0 < traj.tool_deviation_m(panda) < trajectory(path, robot=panda).tool_deviation_m(panda) + 1e-12


def test_consecutive_gripper_events_stop_the_arm_for_each(panda):
    path = np.linspace(READY_Q, READY_Q + [0.3, 0.2, -0.1, 0.3, 0.1, -0.2, 0.4], 20)
    same = trajectory(path, events=[(10, "close"), (10, "open")], robot=panda)
    assert same.stops[0] == same.stops[1] and len(same.pieces) == 2
    adjacent = trajectory(path, events=[(10, "close"), (11, "open")], robot=panda)
    assert len(adjacent.pieces) == 3 and adjacent.stops[0] < adjacent.stops[1]
    for traj in (same, adjacent):
        assert check(*traj.sample(1000), "panda", 0.3).worst <= 1.0
        for stop, (row, _) in zip(traj.stops, traj.events):
            np.testing.assert_allclose(traj.q_at(stop), path[row], atol=1e-12)
            np.testing.assert_allclose(traj.velocity_at(stop), 0.0, atol=1e-9)
