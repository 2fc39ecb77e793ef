"""The synthetic demonstration generator: human-like recordings that follow the designed paths."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bt_lab.config.located import ConfigError
from bt_lab.geometry import rotation_about, screw_parameters, transform_inverse
from bt_lab.learning import Skill, load_demonstration
from bt_lab.learning import synthetic as S
from bt_lab.learning.commands import skills_learn, skills_list
from bt_lab.robot import Panda

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def robot():
    return Panda()


@pytest.fixture(scope="module")
def scene():
    return S.load_demo_scene()


@pytest.fixture(scope="module")
def recordings(robot, scene):
    return {name: S.record(name, scene, seed=5, robot=robot) for name in ("pick", "pour", "stirrer_magnetite")}


def fk_poses(robot, joints):
    return np.array([robot.fk(q) for q in joints])


def test_same_seed_same_recording_other_seed_other(robot, scene, recordings):
    again = S.record("pick", scene, seed=5, robot=robot)
    assert np.array_equal(again.joints, recordings["pick"].joints)
    assert np.array_equal(again.gripper, recordings["pick"].gripper)
    other = S.record("pick", scene, seed=6, robot=robot)
    assert len(other.times) != len(again.times) or not np.allclose(other.joints, again.joints)


def test_tremor_is_about_a_millimetre_and_band_limited(robot, recordings):
    rec = recordings["pour"]
    fk = fk_poses(robot, rec.joints)
    dev = fk[:, :3, 3] - rec.designed[:, :3, 3]
    rms = float(np.sqrt(np.mean(np.sum(dev ** 2, axis=1))))
    assert 0.7e-3 < rms < 1.3e-3
    # Band-limited: sample-to-sample changes are far smaller than the amplitude (white noise would not be).
    step = np.diff(dev, axis=0)
    assert np.sqrt(np.mean(np.sum(step ** 2, axis=1))) < 0.15 * rms
    angle = np.array([np.linalg.norm(S.pin.log3(a[:3, :3].T @ b[:3, :3])) for a, b in zip(rec.designed, fk)])
    assert 0.003 < np.sqrt(np.mean(angle ** 2)) < 0.007


def test_fk_of_the_recording_follows_the_designed_path(robot, recordings):
    for rec in recordings.values():
        fk = fk_poses(robot, rec.joints)
        err = np.linalg.norm(fk[:, :3, 3] - rec.designed[:, :3, 3], axis=1)
        assert err.max() < 5e-3, rec.skill
        # and the arm follows the trembling hand itself closely (the tracking error)
        assert np.linalg.norm(fk[:, :3, 3] - rec.targets[:, :3, 3], axis=1).max() < 2e-4
        assert np.all(rec.joints >= robot.q_min) and np.all(rec.joints <= robot.q_max)


def test_pauses_stop_the_hand(robot, recordings):
    for rec in recordings.values():
        assert 1 <= len(rec.pauses) <= 2
        for t0, t1 in rec.pauses:
            assert 0.5 - 1e-9 <= t1 - t0 <= 2.0 + 1e-9
            idx = rec.during(t0, t1)
            designed = rec.designed[idx, :3, 3]
            assert np.abs(designed - designed[0]).max() < 1e-9  # the designed hand stands still
            p = fk_poses(robot, rec.joints[idx])[:, :3, 3]
            assert np.linalg.norm(p - p.mean(axis=0), axis=1).max() < 5e-3  # only tremor remains


def test_written_recording_has_a_rate_within_100_to_1000_hz(tmp_path, recordings):
    rec = recordings["pick"]
    S.write_demonstration(rec, tmp_path / "pick")
    header = (tmp_path / "pick" / "demonstration.csv").read_text().splitlines()[0]
    assert header == "time_s,q1,q2,q3,q4,q5,q6,q7,gripper"
    demo = load_demonstration(tmp_path / "pick")
    dt = np.diff(demo.times)
    assert np.allclose(dt, dt[0], atol=1e-6) and 100 <= 1 / dt[0] <= 1000
    assert np.allclose(demo.joints, rec.joints, atol=1e-6)
    # the gripper closes once, at the grasp, while the hand is still there
    assert [a for _, a in demo.gripper_events] == ["close"]
    arrive, leave = rec.waypoint_times["grasp"]
    assert arrive <= demo.times[demo.gripper_events[0][0]] <= leave
    assert (tmp_path / "pick" / "demonstration.csv").stat().st_size < 1.5e6


def test_pour_tilts_about_the_beakers_lip(robot, recordings):
    rec = recordings["pour"]
    f = rec.script.features
    t0 = rec.waypoint_times["pour_start"][1]
    t1 = rec.waypoint_times["tilted"][0]
    fk = fk_poses(robot, rec.joints[rec.during(t0, t1)])
    lips = fk[:, :3, :3] @ f["lip_in_tool"] + fk[:, :3, 3]
    tool_travel = np.linalg.norm(fk[:, :3, 3] - fk[0, :3, 3], axis=1).max()
    assert tool_travel > 0.05  # the tool point swings ...
    assert np.linalg.norm(lips - f["lip"], axis=1).max() < 4e-3  # ... while the lip stays put
    s = screw_parameters(fk[-1] @ transform_inverse(fk[0]))
    assert abs(math.degrees(s.theta) - 100.0) < 3.0
    assert abs(abs(s.omega @ np.array([0.0, 0.0, 1.0]))) < 0.05  # a horizontal axis
    # the axis passes within a few mm of the lip: |(lip - r) x omega| with m = r x omega
    r = np.cross(s.omega, s.m)
    assert np.linalg.norm(np.cross(f["lip"] - r, s.omega)) < 4e-3


def test_stirrer_turns_about_the_knobs_axis(robot, recordings):
    rec = recordings["stirrer_magnetite"]
    f = rec.script.features
    t0 = rec.waypoint_times["grasp"][1]
    t1 = rec.waypoint_times["turned"][0]
    fk = fk_poses(robot, rec.joints[rec.during(t0, t1)])
    s = screw_parameters(fk[-1] @ transform_inverse(fk[0]))
    assert abs(math.degrees(s.theta) - 150.0) < 3.0
    assert abs(abs(s.omega @ f["knob_axis"]) - 1.0) < 2e-3
    # the tool point stays on the knob's axis throughout the turn
    d = fk[:, :3, 3] - f["knob_point"]
    off_axis = np.linalg.norm(d - np.outer(d @ f["knob_axis"], f["knob_axis"]), axis=1)
    assert off_axis.max() < 4e-3


def test_view_puts_the_vial_on_the_cameras_optical_axis(robot, scene):
    rec = S.record("view", scene, seed=1, robot=robot)
    f = rec.script.features
    arrive, leave = rec.waypoint_times["view"]
    G = robot.fk(rec.joints[rec.during(arrive, leave)][len(rec.during(arrive, leave)) // 2])
    cam = G @ f["camera_mount"]
    v = transform_inverse(cam)[:3, :3] @ f["vial_centre"] + transform_inverse(cam)[:3, 3]
    assert abs(v[2] - scene.view_distance) < 5e-3  # 25 cm in front of the camera
    assert np.linalg.norm(v[:2]) < 5e-3  # on the optical axis


def test_a_bad_scene_file_is_a_located_error(tmp_path):
    text = (REPO / "devices" / "demo_scene.yaml").read_text()
    bad = tmp_path / "scene.yaml"
    bad.write_text(text.replace("position: [0.40, 0.32, 0.00]", "position: [0.40, 0.32]"))
    with pytest.raises(ConfigError) as e:
        S.load_demo_scene(str(bad))
    assert f"{bad}:26:32: object 'beaker' position (metres) must be a list of 3 numbers" in str(e.value)
    assert S.main(["nonsense"]) == 2


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    out = tmp_path_factory.mktemp("skills")
    S.generate(("pick", "pour", "place"), str(out), seed=0, log=lambda *_: None)
    return out


def test_pick_pour_place_plans_for_a_moved_task_instance(robot, scene, learned):
    rng = np.random.default_rng(11)

    def moved(G):
        out = G.copy()
        out[:2, 3] += rng.uniform(-0.05, 0.05, 2)
        out[:3, :3] = rotation_about(np.array([0.0, 0.0, 1.0]), math.radians(rng.uniform(-20, 20))) @ out[:3, :3]
        return out

    pick, pour, place = (Skill.load(learned / n) for n in ("pick", "pour", "place"))
    beaker = moved(scene.objects["beaker"])
    p1 = pick.plan(robot, robot.q_ready, {"vial": beaker})
    assert p1.success, p1.message
    assert [a for _, a in p1.events] == ["close"]
    # the gripper closes with the tool at the beaker's grasp height, above its middle
    rel = transform_inverse(beaker) @ robot.fk(p1.joint_path[p1.events[0][0]])
    assert np.linalg.norm(rel[:2, 3]) < 5e-3 and abs(rel[2, 3] - scene.vessel("vial", "grasp_height")) < 5e-3
    p2 = pour.plan(robot, p1.q_end, {"flask": moved(scene.objects["flask"])})
    assert p2.success, p2.message
    assert p2.max_deviation_m < 1e-3
    p3 = place.plan(robot, p2.q_end, {"vial_stand": moved(scene.objects["beaker"])})
    assert p3.success, p3.message
    assert [a for _, a in p3.events] == ["open"]


def test_committed_library_is_what_the_generator_makes(robot, scene, tmp_path):
    rec = S.record("place", scene, seed=0, robot=robot)
    committed = np.loadtxt(REPO / "skills" / "place" / "demonstration.csv", delimiter=",", skiprows=1)
    assert committed.shape == (len(rec.times), 9)
    assert np.allclose(committed[:, 1:8], rec.joints, atol=2e-6)


def test_skills_learn_and_list(learned, capsys):
    assert skills_learn(learned / "pick") == 0
    line = capsys.readouterr().out
    assert "learned pick" in line and "segments" in line and "vial: 3" in line
    assert skills_list(learned) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[:3] == ["skill", "objects", "segments"]
    assert [row.split()[0] for row in table[1:]] == ["pick", "place", "pour"]
    assert skills_learn(learned / "no-such-skill") == 2
    assert "no such folder" in capsys.readouterr().err
