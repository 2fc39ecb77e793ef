"""The Panda model against Franka's DH table, and the ScLERP + RMRC planner's accuracy and failure reasons."""

import numpy as np
import pytest

from bt_lab.geometry import position_distance, rotation_about, rotation_distance, sclerp, transform
from bt_lab.robot import Panda, plan_screw_motion, plan_through

# Franka's modified DH table (Craig): a (m), d (m), alpha (rad); the last row is the flange.
DH = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
]
FLANGE_D = 0.107


def dh_flange(q):
    def link(a, d, alpha, theta):
        ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
        Rx = np.array([[1, 0, 0, 0], [0, ca, -sa, 0], [0, sa, ca, 0], [0, 0, 0, 1]])
        Tx = np.eye(4)
        Tx[0, 3] = a
        Rz = np.array([[ct, -st, 0, 0], [st, ct, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
        Tz = np.eye(4)
        Tz[2, 3] = d
        return Rx @ Tx @ Rz @ Tz

    G = np.eye(4)
    for (a, d, alpha), theta in zip(DH, q):
        G = G @ link(a, d, alpha, theta)
    return G @ link(0.0, FLANGE_D, 0.0, 0.0)


@pytest.fixture(scope="module")
def panda():
    return Panda()


def test_model_shape_and_limits(panda):
    assert panda.model.nq == 7
    np.testing.assert_allclose(panda.q_min, [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
    np.testing.assert_allclose(panda.q_max, [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
    np.testing.assert_allclose(panda.v_max, [2.175] * 4 + [2.61] * 3)
    assert panda.within_limits(panda.q_ready)
    assert not panda.within_limits(np.zeros(7))  # q = 0 breaks joint 4's limit


def test_link8_matches_franka_dh_table(panda):
    rng = np.random.default_rng(7)
    for _ in range(50):
        q = rng.uniform(panda.q_min, panda.q_max)
        np.testing.assert_allclose(panda.frame_pose(q, "panda_link8"), dh_flange(q), atol=1e-9)


def test_tool_frames(panda):
    q = panda.q_ready
    flange = panda.frame_pose(q, "panda_link8")
    hand = panda.frame_pose(q, "panda_hand")
    tcp = panda.fk(q)
    np.testing.assert_allclose(hand[:3, :3], flange[:3, :3] @ rotation_about([0, 0, 1], -np.pi / 4), atol=1e-12)
    np.testing.assert_allclose(tcp[:3, 3], hand[:3, 3] + 0.1034 * hand[:3, 2], atol=1e-12)
    np.testing.assert_allclose(Panda(tcp="panda_link8").fk(q), flange, atol=1e-12)
    with pytest.raises(ValueError, match="unknown tool frame"):
        Panda(tcp="no_such_frame")


def test_jacobian_is_the_tool_point_velocity_in_base_axes(panda):
    rng = np.random.default_rng(3)
    q = panda.q_ready + rng.normal(scale=0.2, size=7)
    J = panda.jacobian(q)
    assert J.shape == (6, 7)
    dq = rng.normal(size=7) * 1e-7
    G0, G1 = panda.fk(q), panda.fk(q + dq)
    np.testing.assert_allclose((G1[:3, 3] - G0[:3, 3]), J[:3] @ dq, atol=1e-12)
    dR = G1[:3, :3] @ G0[:3, :3].T
    w = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / 2
    np.testing.assert_allclose(w, J[3:] @ dq, atol=1e-12)


def random_goal(panda, rng, max_m=0.12, max_rad=np.pi / 4):
    G0 = panda.fk(panda.q_ready)
    d = rng.normal(size=3)
    d *= rng.uniform(0, max_m) / np.linalg.norm(d)
    axis = rng.normal(size=3)
    return transform(rotation_about(axis, rng.uniform(0, max_rad)) @ G0[:3, :3], G0[:3, 3] + d)


def deviation_from_curve(panda, plan, G_start, G_goal, dense=4):
    """Largest distance and chord from the ideal screw curve over the joint path, also between its rows
    (joint-space linear interpolation, as a robot executes it)."""
    taus = np.linspace(0, 1, 4001)
    curve = sclerp(G_start, G_goal, taus)
    worst_m = worst_c = 0.0
    path = plan.joint_path
    for k in range(len(path) - 1):
        for s in np.linspace(0, 1, dense, endpoint=False):
            G = panda.fk(path[k] + s * (path[k + 1] - path[k]))
            d = position_distance(curve, G)
            i = int(np.argmin(d))
            worst_m = max(worst_m, d[i])
            worst_c = max(worst_c, rotation_distance(curve[i], G))
    return worst_m, worst_c


def test_planner_reaches_goals_and_stays_on_the_screw(panda):
    rng = np.random.default_rng(11)
    for _ in range(12):
        G_goal = random_goal(panda, rng)
        plan = plan_screw_motion(panda, panda.q_ready, G_goal)
        assert plan.success, plan.message
        assert plan.failure is None
        G_end = panda.fk(plan.q_end)
        assert position_distance(G_end, G_goal) < 1e-4
        assert rotation_distance(G_end, G_goal) < 1e-3
        assert plan.max_deviation_m < 1e-3 and plan.max_deviation_chord < 0.01
        dev_m, dev_c = deviation_from_curve(panda, plan, panda.fk(panda.q_ready), G_goal)
        assert dev_m < 1e-3, dev_m
        assert dev_c < 0.01, dev_c
        assert plan.iterations >= len(plan.joint_path)
        assert all(panda.within_limits(q) for q in plan.joint_path)
        assert np.abs(np.diff(plan.joint_path, axis=0)).max() <= 0.15 + 1e-9  # max_joint_step per row


def test_pour_like_rotation_about_an_offset_axis_follows_the_arc(panda):
    """A 60 deg tilt about a horizontal axis 10 cm in front of the tool: the tool must move on the circle."""
    G0 = panda.fk(panda.q_ready)
    pivot = G0[:3, 3] + np.array([0.10, 0.0, 0.0])
    R = rotation_about([0, 1, 0], np.deg2rad(60))
    G_goal = transform(R @ G0[:3, :3], R @ (G0[:3, 3] - pivot) + pivot)
    plan = plan_screw_motion(panda, panda.q_ready, G_goal)
    assert plan.success, plan.message
    for q in plan.joint_path:
        assert abs(np.linalg.norm(panda.fk(q)[:3, 3] - pivot) - 0.10) < 1e-3


def test_goal_out_of_reach(panda):
    G_goal = transform(None, [1.4, 0.0, 0.4])
    plan = plan_screw_motion(panda, panda.q_ready, G_goal)
    assert not plan.success
    assert plan.failure == "unreachable"
    assert "reaches at most" in plan.message


def test_path_through_a_joint_limit(panda):
    """From joint 7 near its upper stop, a turn whose screw needs joint 7 past it (found by a seeded search;
    the Panda's redundancy absorbs most such turns, so the planner holds a joint at its stop and goes on
    with the other six as long as they can follow the screw)."""
    q = np.array([0.0, -0.7854, 0.0, -2.3562, 0.0, 1.5708, 2.8473])
    G_goal = np.array([
        [-0.787405, 0.070742, 0.612363, 0.308656],
        [0.612076, -0.028215, 0.790295, -0.061522],
        [0.073185, 0.997096, -0.021082, 0.423531],
        [0.0, 0.0, 0.0, 1.0],
    ])
    G_goal[:3, :3] = np.linalg.svd(G_goal[:3, :3])[0] @ np.linalg.svd(G_goal[:3, :3])[2]  # re-orthonormalise
    plan = plan_screw_motion(panda, q, G_goal)
    assert not plan.success
    assert plan.failure == "joint_limit", plan.message
    assert plan.failure_joint == "panda_joint7"
    assert "panda_joint7 reached its limit" in plan.message
    assert all(panda.within_limits(qk) for qk in plan.joint_path)


def test_start_outside_the_limits(panda):
    q = panda.q_ready.copy()
    q[3] = 0.0
    plan = plan_screw_motion(panda, q, panda.fk(panda.q_ready))
    assert plan.failure == "joint_limit" and plan.failure_joint == "panda_joint4"


# Found by minimising the smallest singular value within the limits: joints 1 and 3 aligned (q2 = 0).
SINGULAR_Q = np.array([-0.50069, 0.0, -1.75940, -0.41128, 0.22107, 2.26709, 0.66461])


def test_singular_configuration(panda):
    J = panda.body_jacobian(SINGULAR_Q)
    U, S, Vt = np.linalg.svd(J)
    assert S[-1] < 1e-4
    assert panda.manipulability(SINGULAR_Q) < 1e-4
    # Ask for a move along the direction the arm has lost.
    lost = U[:, -1]
    G0 = panda.fk(SINGULAR_Q)
    from bt_lab.geometry import se3_exp

    G_goal = G0 @ se3_exp(-0.05 * lost / np.linalg.norm(lost[:3]))
    plan = plan_screw_motion(panda, SINGULAR_Q, G_goal)
    assert not plan.success
    assert plan.failure == "singularity", plan.message
    assert plan.min_manipulability < 1e-3


def test_plan_through_concatenates_screw_motions(panda):
    G0 = panda.fk(panda.q_ready)
    poses = [
        G0 @ transform(None, [0.05, 0, 0]),
        G0 @ transform(rotation_about([1, 0, 0], 0.3), [0.05, 0.05, 0]),
        G0,
    ]
    plan = plan_through(panda, panda.q_ready, poses)
    assert plan.success, plan.message
    assert len(plan.segment_ends) == 3
    for end, G in zip(plan.segment_ends, poses):
        assert position_distance(panda.fk(plan.joint_path[end]), G) < 1e-4
    assert plan.segment_ends[-1] == len(plan.joint_path) - 1
    # junction rows are not repeated
    assert np.all(np.linalg.norm(np.diff(plan.joint_path, axis=0), axis=1) > 0)


def test_plan_through_reports_the_failing_motion(panda):
    G0 = panda.fk(panda.q_ready)
    poses = [G0 @ transform(None, [0.05, 0, 0]), transform(None, [1.5, 0, 0.3])]
    plan = plan_through(panda, panda.q_ready, poses)
    assert not plan.success
    assert plan.failed_segment == 1
    assert plan.failure == "unreachable"
    assert "motion 2 of 2" in plan.message
