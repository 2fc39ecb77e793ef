"""Screw parameters, exp/log and ScLERP: properties that must hold everywhere, near 0 and near pi included."""

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from bt_lab.geometry import (
    matrix_from_quaternion,
    position_distance,
    quaternion_from_matrix,
    rotation_about,
    rotation_distance,
    sclerp,
    screw_parameters,
    se3_exp,
    se3_log,
    transform,
    transform_from_screw,
    transform_inverse,
    unit_twist,
)

unit = st.tuples(*[st.floats(-1, 1)] * 3).map(np.array).filter(lambda v: np.linalg.norm(v) > 1e-3)
unit = unit.map(lambda v: v / np.linalg.norm(v))
coordinate = st.floats(-2, 2).map(lambda x: 0.0 if abs(x) < 1e-9 else x)  # no subnormal positions
position = st.tuples(*[coordinate] * 3).map(np.array)
# Angles spread over (0, pi], with extra weight at the numerically hard ends (below 1e-12 rad a
# displacement counts as a pure translation, see PURE_TRANSLATION_ANGLE).
angle = st.one_of(
    st.floats(1e-11, np.pi),
    st.floats(1e-11, 1e-5),
    st.floats(np.pi - 1e-5, np.pi),
    st.sampled_from([1e-9, 1e-7, np.pi - 1e-8, np.pi - 1e-12, np.pi]),
)


def pose(axis, theta, p):
    return transform(rotation_about(axis, theta), p)


@settings(max_examples=300, deadline=None)
@given(unit, angle, position)
def test_screw_parameters_reconstruct_the_displacement(axis, theta, p):
    T = pose(axis, theta, p)
    s = screw_parameters(T)
    assert np.isclose(np.linalg.norm(s.omega), 1.0, atol=1e-12)
    assert abs(s.theta - theta) < 1e-9
    # omega is the rotation axis up to sign (the sign at pi is a convention)
    assert abs(abs(s.omega @ axis) - 1.0) < 1e-7
    # m is perpendicular to omega: it is r x omega for a point r of the axis
    assert abs(s.m @ s.omega) < 1e-9 * max(1.0, np.linalg.norm(s.m))
    np.testing.assert_allclose(transform_from_screw(s), T, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(unit, angle, position)
def test_screw_axis_points_are_fixed_up_to_the_pitch_slide(axis, theta, p):
    """Points on the screw axis move only along it, by h * theta (the definition of a screw)."""
    T = pose(axis, theta, p)
    s = screw_parameters(T)
    if abs(s.h) * theta > 1e6:  # tiny rotation with a large translation: the axis is far away
        return
    r = s.point
    moved = T[:3, :3] @ r + T[:3, 3]
    np.testing.assert_allclose(moved, r + s.h * s.theta * s.omega, atol=1e-7 * max(1.0, np.linalg.norm(r)))


def test_pure_translation_has_infinite_pitch():
    p = np.array([0.3, -0.4, 0.0])
    s = screw_parameters(transform(None, p))
    assert np.isinf(s.h)
    np.testing.assert_array_equal(s.m, np.zeros(3))
    assert s.theta == pytest.approx(0.5)
    np.testing.assert_allclose(s.omega, p / 0.5)
    np.testing.assert_allclose(unit_twist(s), [0.6, -0.8, 0, 0, 0, 0])
    np.testing.assert_allclose(transform_from_screw(s), transform(None, p), atol=1e-15)


def test_half_turn_axis_sign_is_canonical():
    for axis in (np.array([0, 0, -1.0]), np.array([-1.0, 0.2, 0.1]) / np.linalg.norm([-1.0, 0.2, 0.1])):
        T = pose(axis, np.pi, [0.1, 0.2, 0.3])
        s = screw_parameters(T)
        k = np.argmax(np.abs(s.omega))
        assert s.omega[k] > 0
        np.testing.assert_allclose(transform_from_screw(s), T, atol=1e-12)


def test_paper_formula_for_v():
    """v = [(I - exp(w^ theta)) w^ + theta w w^T]^-1 p, h = w.v, m = v - h w (the paper's section on screws)."""
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    T = pose(axis, 1.1, [0.2, -0.1, 0.4])
    R, p = T[:3, :3], T[:3, 3]
    W = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    v = np.linalg.solve((np.eye(3) - R) @ W + 1.1 * np.outer(axis, axis), p)
    s = screw_parameters(T)
    assert s.h == pytest.approx(axis @ v, abs=1e-12)
    np.testing.assert_allclose(s.m, v - (axis @ v) * axis, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(unit, angle, position)
def test_exp_log_round_trip_and_agreement_with_pinocchio(axis, theta, p):
    T = pose(axis, theta, p)
    xi = se3_log(T)
    np.testing.assert_allclose(se3_exp(xi), T, atol=1e-9)
    np.testing.assert_allclose(se3_exp(xi), pin.exp6(xi).homogeneous, atol=1e-12)


def test_exp_is_vectorised_and_exact_at_zero():
    xi = np.array([[0.0] * 6, [1e-9, 0, 0, 1e-9, 0, 0], [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]])
    out = se3_exp(xi)
    assert out.shape == (3, 4, 4)
    np.testing.assert_array_equal(out[0], np.eye(4))
    for k in range(3):
        np.testing.assert_allclose(out[k], pin.exp6(xi[k]).homogeneous, atol=1e-15)


@settings(max_examples=150, deadline=None)
@given(unit, angle, position, unit, st.floats(0, np.pi), position)
# a half turn less 1e-12: ScLERP and screw_parameters must pick the same axis sign
@example(np.array([0, 0, 1.0]), 3.141592653588793, np.zeros(3), np.array([0, 0, 1.0]), 0.0, np.zeros(3))
def test_sclerp_end_points_and_constant_screw(a1, t1, p1, a2, t2, p2):
    Gi, Gf = pose(a1, t1, p1), pose(a2, t2, p2)
    np.testing.assert_allclose(sclerp(Gi, Gf, 0.0), Gi, atol=1e-12)
    np.testing.assert_allclose(sclerp(Gi, Gf, 1.0), Gf, atol=1e-8)
    taus = np.linspace(0, 1, 7)
    path = sclerp(Gi, Gf, taus)
    assert path.shape == (7, 4, 4)
    # Each step is the same displacement: the spatial increments G(k+1) G(k)^-1 are all equal.
    steps = path[1:] @ transform_inverse(path[:-1])
    for S in steps[1:]:
        np.testing.assert_allclose(S, steps[0], atol=1e-8)
    # The screw of the whole motion, scaled, gives every intermediate pose.
    whole = screw_parameters(Gf @ transform_inverse(Gi))
    mid = transform_from_screw(whole, 0.5 * whole.theta) @ Gi
    np.testing.assert_allclose(sclerp(Gi, Gf, 0.5), mid, atol=1e-8)


def test_sclerp_takes_the_shorter_way_round():
    Gi = np.eye(4)
    Gf = transform(rotation_about([0, 0, 1], np.deg2rad(270)))  # the same as -90 deg
    half = sclerp(Gi, Gf, 0.5)
    assert rotation_distance(half, transform(rotation_about([0, 0, 1], -np.pi / 4))) < 1e-12


def test_sclerp_near_pi_is_continuous():
    Gi = np.eye(4)
    Gf = pose(np.array([0, 1.0, 0]), np.pi - 1e-9, [0.2, 0, 0])
    path = sclerp(Gi, Gf, np.linspace(0, 1, 101))
    assert np.all(rotation_distance(path[1:], path[:-1]) < 0.02)
    assert np.all(position_distance(path[1:], path[:-1]) < 0.01)


@settings(max_examples=200, deadline=None)
@given(unit, angle, unit, angle)
def test_rotation_distance_is_the_quaternion_chord(a1, t1, a2, t2):
    G1, G2 = pose(a1, t1, [0, 0, 0]), pose(a2, t2, [1, 0, 0])
    dtheta = np.linalg.norm(pin.log3(G1[:3, :3].T @ G2[:3, :3]))
    assert rotation_distance(G1, G2) == pytest.approx(2 * np.sin(dtheta / 4), abs=1e-9)
    assert rotation_distance(G1, G2) == pytest.approx(rotation_distance(G2, G1), abs=1e-12)


def test_eps_phi_015_is_about_0300_rad():
    # docs/geometry.md: the paper's eps_phi = 0.15 is a chord, an angle of about 0.300 rad
    G = transform(rotation_about([1, 0, 0], 0.3003))
    assert rotation_distance(np.eye(4), G) == pytest.approx(0.15, abs=1e-4)
    # and 0.15 rad, which it is often mistaken for, is only half that chord
    assert rotation_distance(np.eye(4), transform(rotation_about([1, 0, 0], 0.15))) < 0.076


def test_distances_broadcast():
    a = np.stack([np.eye(4)] * 5)
    b = np.stack([transform(rotation_about([0, 0, 1], k * 0.1), [k, 0, 0]) for k in range(5)])
    np.testing.assert_allclose(position_distance(a, b), np.arange(5.0))
    np.testing.assert_allclose(rotation_distance(a, b), 2 * np.sin(np.arange(5) * 0.1 / 4), atol=1e-12)
    assert isinstance(position_distance(a[0], b[1]), float)


@settings(max_examples=200, deadline=None)
@given(unit, angle)
def test_quaternion_round_trip(axis, theta):
    R = rotation_about(axis, theta)
    q = quaternion_from_matrix(R)
    assert q[0] >= 0
    np.testing.assert_allclose(matrix_from_quaternion(q), R, atol=1e-12)
    assert 2 * np.arctan2(np.linalg.norm(q[1:]), q[0]) == pytest.approx(theta, abs=1e-9)
