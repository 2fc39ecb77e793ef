"""Constant-screw segmentation on the real scoop-and-pour demonstration (tests/data/scoop_and_pour)."""

from pathlib import Path

import numpy as np
import pytest

from bt_lab.geometry import position_distance, rotation_about, rotation_distance, sclerp, transform
from bt_lab.learning import filter_poses, read_pose_csv, segment
from bt_lab.learning.segmentation import STATIONARY_TOOL_M

DATA = Path(__file__).parent / "data" / "scoop_and_pour"


@pytest.fixture(scope="module")
def demo():
    return read_pose_csv(DATA / "ee_trajectory.csv")


def brute_force_property(poses, s, e, eps_p, eps_phi):
    """The defining property, checked independently of the segmenter: a dense grid of t on the ScLERP curve
    built by bt_lab.geometry.sclerp, the nearest curve point in position for each intermediate pose."""
    if e - s < 2:
        return True, 0.0, 0.0
    curve = sclerp(poses[s], poses[e], np.linspace(0, 1, 4001))
    travel = np.sum(position_distance(curve[1:], curve[:-1]))
    worst_p = worst_r = 0.0
    for k in range(s + 1, e):
        d = position_distance(curve, poses[k])
        # nearest in position; for a turn in place (travel < STATIONARY_TOOL_M) nearest in orientation
        i = int(np.argmin(d if travel >= STATIONARY_TOOL_M else rotation_distance(curve, poses[k])))
        worst_p = max(worst_p, d[i])
        worst_r = max(worst_r, rotation_distance(curve[i], poses[k]))
    # the grid's spacing adds at most half a step of position error
    step = position_distance(curve[1], curve[0])
    return worst_p <= eps_p + step and worst_r <= eps_phi + 1e-3, worst_p, worst_r


@pytest.mark.parametrize("eps_p,eps_phi", [(0.01, 0.15), (0.015, 0.15)])
def test_every_segment_has_the_defining_property(demo, eps_p, eps_phi):
    ends = segment(demo, eps_p, eps_phi)
    assert ends[-1] == len(demo) - 1
    assert ends == sorted(set(ends))
    starts = [0] + ends[:-1]
    for s, e in zip(starts, ends):
        ok, wp, wr = brute_force_property(demo, s, e, eps_p, eps_phi)
        assert ok, (s, e, wp, wr)
    # Segments end where the property stops holding: one pose more breaks it (unless at the end).
    # (The grid's slack is left out here: a pose 15.02 mm off breaks a 15 mm tolerance.)
    for s, e in zip(starts, ends[:-1]):
        _, wp, wr = brute_force_property(demo, s, e + 1, eps_p, eps_phi)
        assert wp > eps_p - 1e-5 or wr > eps_phi - 1e-5, (s, e, wp, wr)


def test_segment_count_is_close_to_the_reference(demo):
    # kinlib's C++ finds 18 with its first-failing-index rule; the last-valid rule gives about 21.
    assert 17 <= len(segment(demo, 0.01, 0.15)) <= 23
    assert 14 <= len(segment(demo, 0.015, 0.15)) <= 19


def test_change_of_world_frame_gives_the_same_indices(demo):
    rng = np.random.default_rng(4)
    ends = segment(demo)
    for _ in range(3):
        W = transform(rotation_about(rng.normal(size=3), rng.uniform(0, np.pi)), rng.normal(size=3))
        assert segment(W @ demo) == ends


def test_deterministic(demo):
    assert segment(demo) == segment(demo.copy())


def resample(poses, factor, noise_m, seed=0):
    rng = np.random.default_rng(seed)
    taus = np.linspace(0, 1, factor, endpoint=False)
    dense = [sclerp(poses[i], poses[i + 1], taus) for i in range(len(poses) - 1)]
    dense = np.concatenate(dense + [poses[-1:]], axis=0)
    dense[:, :3, 3] += rng.normal(scale=noise_m, size=(len(dense), 3))
    return dense


def test_dense_noisy_recording_gives_about_as_many_segments(demo):
    """20x resampled with 0.3 mm noise: the reference's consecutive-t rule made 1076 segments of it."""
    original = len(segment(demo))
    dense = resample(demo, 20, 0.0003)
    assert len(dense) == 20 * (len(demo) - 1) + 1
    kept = filter_poses(dense)
    n_filtered = len(segment(dense[kept]))
    n_raw = len(segment(dense))
    assert abs(n_filtered - original) <= 0.25 * original, (n_filtered, original)
    assert abs(n_raw - original) <= 0.25 * original, (n_raw, original)


def test_a_pause_creates_no_segment():
    """A straight 20 cm move, then a 3 s pause at 1 kHz with 0.3 mm tremor, then a turn in place: two
    segments. (The first may reach a little into the turn: position alone places t_k, and the turn starts
    where the move ended, so its first ~17 deg still lie within eps_phi of the move's screw.)"""
    rng = np.random.default_rng(1)
    A = transform(None, [0.4, 0.0, 0.3])
    B = transform(None, [0.6, 0.0, 0.3])
    C = transform(rotation_about([0, 0, 1], 0.8), [0.6, 0.0, 0.3])
    move = sclerp(A, B, np.linspace(0, 1, 400))
    pause = np.repeat(B[None], 3000, axis=0)
    pause[:, :3, 3] += rng.normal(scale=0.0003, size=(3000, 3))
    turn = sclerp(B, C, np.linspace(0, 1, 400))
    poses = np.concatenate([move, pause, turn])
    ends = segment(poses)
    assert len(ends) == 2, ends
    assert 3399 <= ends[0] < len(poses) - 1
    assert len(segment(poses[filter_poses(poses)])) == 2


def test_a_knob_turn_with_tremor_is_one_segment():
    """A 90 deg turn about the tool's own axis with 1 mm hand tremor: one constant screw, not pieces."""
    rng = np.random.default_rng(3)
    G = transform(rotation_about([1, 0, 0], np.pi), [0.5, 0.0, 0.2])
    turn = G @ np.array([transform(rotation_about([0, 0, 1], a)) for a in np.linspace(0, np.pi / 2, 200)])
    turn[:, :3, 3] += rng.normal(scale=0.0003, size=(200, 3))
    ends = segment(turn)
    assert len(ends) == 1, ends
    ok, _, _ = brute_force_property(turn, 0, ends[0], 0.01, 0.15)
    assert ok


def test_forward_then_back_along_one_screw_is_two_segments():
    A = transform(None, [0.4, 0.0, 0.3])
    B = transform(None, [0.6, 0.0, 0.3])
    there = sclerp(A, B, np.linspace(0, 1, 50))
    back = sclerp(B, A, np.linspace(0, 1, 50))[1:26]  # halfway back
    ends = segment(np.concatenate([there, back]))
    assert len(ends) == 2
    assert 49 <= ends[0] <= 52  # up to eps_p = 1 cm (2.5 steps of 4 mm) back along the screw is tolerated


def test_filter_poses_keeps_first_and_last_and_spacing(demo):
    dense = resample(demo, 10, 0.0)
    kept = filter_poses(dense, delta_p=0.005, delta_phi=0.01)
    assert kept[0] == 0 and kept[-1] == len(dense) - 1
    steps_p = position_distance(dense[kept[1:-1]], dense[kept[:-2]])
    steps_r = rotation_distance(dense[kept[1:-1]], dense[kept[:-2]])
    assert np.all((steps_p >= 0.005) | (steps_r >= 0.01))
    # nothing between two kept poses had moved far enough
    for a, b in zip(kept[:-2], kept[1:-1]):
        between = dense[a + 1:b]
        assert np.all((position_distance(between, dense[a]) < 0.005) & (rotation_distance(between, dense[a]) < 0.01))
