"""Skills: guiding poses, transfer, planning, files and the library, on the real scoop-and-pour data."""

from pathlib import Path

import numpy as np
import pytest

from bt_lab.geometry import position_distance, rotation_about, transform, transform_inverse
from bt_lab.learning import (
    Demonstration,
    Skill,
    SkillError,
    SkillLibrary,
    load_demonstration,
    read_pose_csv,
    save_demonstration,
)
from bt_lab.robot import Panda, plan_through

DATA = Path(__file__).parent / "data" / "scoop_and_pour"


@pytest.fixture(scope="module")
def panda():
    return Panda()


@pytest.fixture(scope="module")
def scene():
    """The Baxter recording moved by one rigid transform into the Panda's workspace (see the data README)."""
    P = read_pose_csv(DATA / "ee_trajectory.csv")
    O = read_pose_csv(DATA / "object_poses.csv")
    c = P[:, :3, 3].mean(axis=0)
    W = transform(rotation_about([0, 0, 1], -np.pi / 2))
    W[:3, 3] = np.array([0.5, 0.0, 0.35]) - W[:3, :3] @ c
    return W @ P, {"bowl": W @ O[0], "container": W @ O[1]}


def test_guiding_poses_are_segment_ends_inside_each_region(scene):
    P, objects = scene
    skill = Skill.learn(P, objects, radius=0.30)
    assert skill.object_order == ["bowl", "container"]
    assert skill.segment_ends[-1] == len(P) - 1
    sparse = [0] + skill.segment_ends
    for name, idx in skill.guiding_indices.items():
        assert idx == sorted(idx) and set(idx) <= set(sparse)
        for i, G in zip(idx, skill.guiding_poses[name]):
            np.testing.assert_allclose(G, transform_inverse(objects[name]) @ P[i], atol=1e-12)
            d = {k: position_distance(P[i], O) for k, O in objects.items()}
            assert d[name] <= 0.30 and d[name] == min(d.values())
    # every sparse pose inside a sphere was kept
    inside = [i for i in sparse if min(position_distance(P[i], O) for O in objects.values()) <= 0.30]
    assert sorted(sum(skill.guiding_indices.values(), [])) == inside
    assert len(skill.guiding_poses["container"]) >= 3


def test_transfer_is_new_object_times_inverse_old_times_pose(scene):
    P, objects = scene
    skill = Skill.learn(P, objects, radius=0.30)
    rng = np.random.default_rng(2)
    new = {k: transform(rotation_about([0, 0, 1], rng.uniform(-0.3, 0.3)), rng.normal(scale=0.05, size=3)) @ O
           for k, O in objects.items()}
    out = skill.transfer(new)
    chronological = sorted((i, k) for k, idx in skill.guiding_indices.items() for i in idx)
    assert [k for k, _ in out] == [k for _, k in chronological]
    for (name, G), (i, _) in zip(out, chronological):
        np.testing.assert_allclose(G, new[name] @ transform_inverse(objects[name]) @ P[i], atol=1e-12)
    # unchanged task instance: the demonstrated poses come back
    for (_name, G), (i, _) in zip(skill.transfer(objects), chronological):
        np.testing.assert_allclose(G, P[i], atol=1e-12)


def test_guiding_poses_pair_with_objects_by_name_not_by_order(scene):
    P, objects = scene
    skill = Skill.learn(P, objects, radius=0.30)
    swapped = dict(reversed(list(objects.items())))  # same names, other listing order
    for (n1, G1), (n2, G2) in zip(skill.transfer(objects), skill.transfer(swapped)):
        assert n1 == n2
        np.testing.assert_array_equal(G1, G2)
    with pytest.raises(SkillError, match="needs the pose of container"):
        skill.transfer({"bowl": objects["bowl"]})


def test_skill_plans_for_a_moved_task_instance(panda, scene):
    P, objects = scene
    skill = Skill.learn(P, objects, radius=0.30, name="scoop_and_pour")
    moved = {k: transform(rotation_about([0, 0, 1], np.deg2rad(5)), [0.02, -0.02, 0.0]) @ O
             for k, O in objects.items()}
    plan = skill.plan(panda, panda.q_ready, moved)
    assert plan.success, plan.message
    targets = [G for _, G in skill.transfer(moved)]
    assert len(plan.segment_ends) == len(targets)
    for row, G in zip(plan.segment_ends, targets):
        assert position_distance(panda.fk(plan.joint_path[row]), G) < 1e-4
    assert plan.max_deviation_m < 1e-3


def test_gripper_events_fire_at_their_guiding_pose(panda):
    """A pick: approach from above, descend, close, lift. The close lands on the guiding pose where it was shown."""
    vial = transform(None, [0.5, 0.1, 0.05])
    down = transform(rotation_about([1, 0, 0], np.pi), [0.5, 0.1, 0.06])  # tool pointing down
    above = down.copy()
    above[2, 3] += 0.12
    lifted = down.copy()
    lifted[2, 3] += 0.10
    from bt_lab.geometry import sclerp

    poses = np.concatenate([sclerp(above, down, np.linspace(0, 1, 60)), sclerp(down, lifted, np.linspace(0, 1, 60))[1:]])
    skill = Skill.learn(poses, {"vial": vial}, gripper_events=[(59, "close")], name="pick")
    assert 59 in skill.segment_ends
    new_vial = transform(rotation_about([0, 0, 1], 0.3), [0.45, -0.05, 0.05])
    plan = skill.plan(panda, panda.q_ready, {"vial": new_vial})
    assert plan.success, plan.message
    assert len(plan.events) == 1
    row, action = plan.events[0]
    assert action == "close"
    expected = new_vial @ transform_inverse(vial) @ down
    assert position_distance(panda.fk(plan.joint_path[row]), expected) < 1e-4


def joint_demo(panda, tmp_path):
    """A small joint-space recording made with the planner, saved in the skill-folder format."""
    G0 = panda.fk(panda.q_ready)
    beaker = transform(None, G0[:3, 3] + [0.05, 0.0, -0.20])
    poses = [G0 @ transform(None, [0.0, 0.0, 0.05]), G0 @ transform(rotation_about([1, 0, 0], 0.4), [0.0, 0.05, 0.08])]
    plan = plan_through(panda, panda.q_ready, poses, step_m=0.005, step_rad=0.02)
    assert plan.success
    n = len(plan.joint_path)
    demo = Demonstration(name="nudge", poses=np.array([panda.fk(q) for q in plan.joint_path]),
                         times=np.arange(n) * 0.01, objects={"beaker": beaker}, joints=plan.joint_path,
                         gripper=np.full(n, 0.08))
    return save_demonstration(demo, tmp_path / "nudge"), demo


def test_from_demonstration_save_load_and_library(panda, tmp_path):
    folder, demo = joint_demo(panda, tmp_path)
    loaded = load_demonstration(folder)
    np.testing.assert_allclose(loaded.poses, demo.poses, atol=1e-5)  # csv keeps 6 decimals of the joints
    skill = Skill.from_demonstration(folder, radius=0.3)
    assert skill.name == "nudge" and skill.source["sha256"]
    skill.save(folder)
    again = Skill.load(folder)
    assert again.segment_ends == skill.segment_ends
    for k in skill.guiding_poses:
        np.testing.assert_allclose(np.array(again.guiding_poses[k]), np.array(skill.guiding_poses[k]), atol=1e-11)

    library = SkillLibrary(tmp_path)
    assert "nudge" in library and "pour" not in library
    assert library.names() == ["nudge"]
    assert library["nudge"].segment_ends == skill.segment_ends
    with pytest.raises(KeyError, match="no skill 'pour'"):
        library["pour"]


def test_library_relearns_a_stale_skill(panda, tmp_path):
    folder, _ = joint_demo(panda, tmp_path)
    skill = Skill.from_demonstration(folder, radius=0.3)
    skill.guiding_poses = {k: v[:1] for k, v in skill.guiding_poses.items()}  # a skill.json that lies
    skill.guiding_indices = {k: v[:1] for k, v in skill.guiding_indices.items()}
    skill.source["sha256"] = "0" * 64
    skill.save(folder)
    fresh = SkillLibrary(tmp_path)["nudge"]
    assert sum(map(len, fresh.guiding_poses.values())) >= 1
    assert fresh.source["sha256"] != "0" * 64


def test_learning_refuses_a_demonstration_far_from_its_objects(scene):
    P, objects = scene
    far = {"bowl": transform(None, [5.0, 5.0, 5.0])}
    with pytest.raises(SkillError, match="within r"):
        Skill.learn(P, far)
