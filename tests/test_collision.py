"""Collision checking (coal through pinocchio) and the geometry pre-flight: the arm, the bench, the labware,
held objects, allowed contacts, the CLI's clearances and the run-time check of a re-planned motion."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from py_trees.common import Status

from bt_lab.config.lab import load_lab, loads_lab
from bt_lab.robot import Panda, Plan
from bt_lab.robot.collision import CollisionChecker, Scene, densify
from bt_lab.run.geometry import GeometryGuard, check_geometry
from bt_lab.run.preflight import MotionCheck, preflight
from bt_lab.run.session import RunOptions, prepare
from bt_lab.testing import MockSkill, tick_until
from bt_lab.tree.builder import build_tree
from bt_lab.tree.loader import loads_protocol

ROOT = Path(__file__).resolve().parents[1]
SIM_LAB = ROOT / "devices" / "sim_lab.yaml"
REAL_LAB = ROOT / "devices" / "real_lab.example.yaml"
#: the arm folded onto itself: link 5 inside link 2 (found by sampling; no world body near)
SELF_COLLIDING_Q = np.array([0.88, 0.22, 1.54, -3.04, -1.71, 2.24, 0.44])
COLLISION_TEXT = re.compile(r"at \d+\.\d\d s into the motion, \d+\.\d mm deep")


@pytest.fixture(scope="module")
def panda():
    return Panda()


@pytest.fixture(scope="module")
def checker(panda):
    return CollisionChecker(panda)


def bt_lab(*args):
    return subprocess.run([sys.executable, "-c", "import sys; from bt_lab.cli import main; sys.exit(main())", *args],
                          capture_output=True, text=True, cwd=ROOT, timeout=600)


def lab_with(tmp_path, extra_labware: str) -> Path:
    text = SIM_LAB.read_text()
    assert "\nlabware:\n" in text
    lab = tmp_path / "lab.yaml"
    lab.write_text(text.replace("\nlabware:\n", "\nlabware:\n" + extra_labware, 1))
    return lab


def plan_tree(tree, lab, panda):
    lab_, skills, protocol = prepare(RunOptions(protocol=str(ROOT / "trees" / tree), lab=str(lab), skills=None))
    return lab_, preflight(protocol, lab_, skills, panda, panda.q_ready)


# -- the arm itself ------------------------------------------------------------------------------------


def test_a_self_collision_is_refused(checker, panda):
    path = np.linspace(panda.q_ready, SELF_COLLIDING_Q, 20)
    g = checker.check(path, Scene({}, 0.0))
    assert not g.ok
    first = g.first
    assert {first.body_a, first.body_b} == {"panda_link2", "panda_link5"}
    assert first.depth_m > 0.01
    # pre-flight refuses it, naming the leaf and the two links
    check = MotionCheck("root/3", "pick vial_a_pick", "pick", "vial_a_pick", "p.yaml:4:7",
                        Plan(True, path, iterations=1))
    check_geometry([check], load_lab(str(SIM_LAB)), panda, checker)
    assert not check.ok and check.planned
    assert "panda_link2" in check.problem and "panda_link5" in check.problem
    assert COLLISION_TEXT.search(check.problem)
    assert check.line().startswith("FAIL")


def test_the_srdf_disabled_pairs_are_not_checked_and_the_ready_pose_is_clear(checker, panda):
    owners = {frozenset((checker.arm.bodies[i].owner, checker.arm.bodies[j].owner))
              for i, j in checker.arm.self_pairs}
    assert frozenset(("panda_link6", "panda_link7")) not in owners  # adjacent (SRDF)
    assert frozenset(("panda_link0", "panda_link3")) not in owners  # never (SRDF)
    assert frozenset(("panda_link1", "panda_link6")) in owners
    assert frozenset(("camera", "panda_link2")) in owners
    g = checker.check(np.array([panda.q_ready]), Scene({}, 0.0))
    assert g.ok and g.clearance.distance_m > 0.02


def test_the_bench_is_a_plane_at_the_lab_bench_height(checker, panda):
    _, checks = plan_tree("pick_pour_place.yaml", SIM_LAB, panda)
    pick = checks[0].plan
    (row, action), = pick.events
    q = pick.joint_path[row]  # the fingers closing on the beaker, pointing down
    tips = panda.fk(q)[2, 3] - 0.0095  # the fingertips reach 9.5 mm past the tool point
    assert checker.check(np.array([q]), Scene({}, tips - 0.002)).ok
    g = checker.check(np.array([q]), Scene({}, tips + 0.005))
    assert not g.ok
    assert {(c.body_a, c.body_b) for c in g.collisions} == {("panda_leftfinger", "bench"),
                                                             ("panda_rightfinger", "bench")}
    assert g.first.depth_m == pytest.approx(0.005, abs=1e-3)  # the hand is not exactly vertical


def test_the_bodies_stand_where_pinocchio_puts_them(checker, panda):
    import pinocchio as pin

    arm = checker.arm
    rng = np.random.default_rng(3)
    Q = rng.uniform(panda.q_min, panda.q_max, size=(5, 7))
    widths = rng.uniform(0.0, 0.08, size=5)
    T, tcps = arm.place(Q, widths)
    for s in range(5):
        pin.forwardKinematics(arm.model, arm.data, np.r_[Q[s], widths[s] / 2, widths[s] / 2])
        pin.updateGeometryPlacements(arm.model, arm.data, arm.geom, arm.geom_data)
        for k in range(arm.n_geom):
            np.testing.assert_allclose(T[s, k], arm.geom_data.oMg[k].homogeneous, atol=1e-12)
        np.testing.assert_allclose(tcps[s], panda.fk(Q[s]), atol=1e-12)


def test_samples_are_dense_enough_that_no_point_moves_more_than_5_mm(checker, panda):
    path = np.array([panda.q_ready, panda.q_ready + [0.4, -0.3, 0.2, 0.5, -0.6, 0.4, 1.0]])
    radii = checker.arm.joint_radii(checker.arm.end_effector_extent())
    samples, _ = densify(path, radii)
    T, _ = checker.arm.place(samples, np.full(len(samples), 0.08))
    worst = 0.0
    for k, body in enumerate(checker.arm.bodies):
        g = body.geometry
        if hasattr(g, "num_points"):
            V = np.asarray(g.points(), dtype=float)
        else:
            h = np.asarray(g.halfSide)
            V = np.array([[a * h[0], b * h[1], c * h[2]] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)])
        W = np.einsum("sij,vj->svi", T[:, k, :3, :3], V) + T[:, k, None, :3, 3]
        worst = max(worst, float(np.linalg.norm(np.diff(W, axis=0), axis=2).max()))
    assert 0.001 < worst <= 0.005


# -- the world and what the hand holds -----------------------------------------------------------------


def test_a_box_across_the_path_between_the_beaker_and_the_flask_refuses_the_plan(tmp_path):
    lab = lab_with(tmp_path, "  wall: {kind: box, position: [0.465, 0.175, 0.0], size: [0.02, 0.25, 0.35]}\n")
    r = bt_lab("plan", "trees/pick_pour_place.yaml", "--lab", str(lab))
    assert r.returncode == 1, r.stdout + r.stderr
    fail = [line for line in r.stdout.splitlines() if line.startswith("FAIL")]
    assert fail and all("wall" in line for line in fail)
    assert any("pour flask" in line for line in fail)
    located = [line for line in r.stderr.splitlines() if line.startswith("trees/pick_pour_place.yaml:")]
    assert len(located) == len(fail)
    pour = next(line for line in located if "pour flask" in line)
    assert pour.startswith("trees/pick_pour_place.yaml:9:7: pour flask: pour at flask collides:")
    assert all("wall" in line and COLLISION_TEXT.search(line) for line in located)
    assert "Traceback" not in r.stderr


def test_run_refuses_a_collision_before_anything_moves(tmp_path):
    lab = lab_with(tmp_path, "  wall: {kind: box, position: [0.465, 0.175, 0.0], size: [0.02, 0.25, 0.35]}\n")
    r = bt_lab("run", "trees/pick_pour_place.yaml", "--lab", str(lab), "--out", str(tmp_path / "run"), "--quiet")
    assert r.returncode == 2, r.stdout + r.stderr
    assert re.search(r"trees/pick_pour_place.yaml:\d+:7: \w+ \w+: \w+ at \w+ collides: \S+ hits wall", r.stderr)
    assert "wall" in r.stderr and "Traceback" not in r.stderr
    journal = (tmp_path / "run" / "journal.jsonl").read_text()
    assert '"action_started"' not in journal  # nothing moved
    assert '"collision"' in journal


def test_a_held_beaker_swung_through_a_dispenser_is_refused(tmp_path, panda):
    lab = load_lab(str(SIM_LAB))
    _, checks = plan_tree("pick_pour_place.yaml", SIM_LAB, panda)
    pour = checks[1]
    assert pour.ok and pour.geometry.scene_before.held == ["beaker"]
    # where the held beaker's middle is half-way through the pour
    q = pour.plan.joint_path[len(pour.plan.joint_path) // 2]
    beaker = panda.fk(q) @ pour.geometry.scene_before.attached["beaker"]
    middle = beaker[:3, 3] + 0.045 * beaker[:3, 2]
    # a dispenser's valve block (0.16 m along x from the outlet, 0.03-0.09 m above it) right there
    outlet = middle - np.array([0.16, 0.0, 0.06])
    extra = f"  stray_dispenser: {{kind: dispenser, position: [{outlet[0]:.4f}, {outlet[1]:.4f}, {outlet[2]:.4f}]}}\n"
    _, checks = plan_tree("pick_pour_place.yaml", lab_with(tmp_path, extra), panda)
    pour = checks[1]
    assert pour.planned and not pour.ok
    pairs = {frozenset((c.body_a, c.body_b)) for c in pour.geometry.geometry.collisions}
    assert frozenset(("beaker", "stray_dispenser")) in pairs
    del lab


#: tool_T_vial for a vial held as the pick skill holds it: tool z down, the tool point 40 mm above its base
HELD_VIAL = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 0.04], [0, 0, 0, 1.0]])


def test_a_held_object_does_not_collide_with_the_fingers_holding_it_but_with_the_arm(checker, panda):
    lab = load_lab(str(SIM_LAB))
    scene = Scene.of_lab(lab)
    scene.attached["vial_a"] = HELD_VIAL.copy()
    scene.width_m = lab.labware["vial_a"].grasp_width_m
    g = checker.check(np.array([panda.q_ready]), scene)
    assert g.ok, g.collisions
    # the same vial 17 cm farther up the tool axis is inside link 7: a collision with the arm
    scene.attached["vial_a"] = HELD_VIAL @ np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.17], [0, 0, 0, 1]])
    g = checker.check(np.array([panda.q_ready]), scene)
    assert any({c.body_a, c.body_b} == {"vial_a", "panda_link7"} for c in g.collisions), g.collisions


def test_allowed_contacts_hold_only_in_the_motion_that_grasps(checker, panda):
    lab, checks = plan_tree("pick_pour_place.yaml", SIM_LAB, panda)
    pick = checks[0]
    assert pick.ok  # the walk allows the hand and the fingers on the beaker they close on
    (row, _), = pick.plan.events
    # the same rows without the pick's allowances: the beaker's rim in the hand is a collision
    g = checker.check(pick.plan.joint_path[: row + 1], Scene.of_lab(lab), times=None)
    assert any({c.body_a, c.body_b} == {"panda_hand", "beaker"} for c in g.collisions)


def test_a_held_vessels_lip_may_touch_the_mouth_it_pours_into_by_2_mm(checker, panda):
    from bt_lab.config.labware import make_labware

    lab = load_lab(str(SIM_LAB))
    tool = panda.fk(panda.q_ready)  # pointing down
    held = np.eye(4)  # the vial upside down in the hand (as when pouring), its base at the tool point
    mouth = (tool @ held @ np.array([0, 0, 0.061, 1.0]))[:3]

    def scene_with_flask_rim_at(depth):
        flask = np.eye(4)  # upright under the vial's mouth, its rim `depth` into the vial's
        flask[:3, 3] = mouth + [0, 0, depth]
        labware = {"vial_a": lab.labware["vial_a"], "flask": make_labware("flask", "flask", flask)}
        return Scene(labware, -1.0, {"flask": flask, "vial_a": np.eye(4)}, {"vial_a": held}, 0.028)

    one = checker.check(np.array([panda.q_ready]), scene_with_flask_rim_at(0.001), lip_pairs=[("vial_a", "flask")])
    assert one.ok, one.collisions
    three = checker.check(np.array([panda.q_ready]), scene_with_flask_rim_at(0.003), lip_pairs=[("vial_a", "flask")])
    assert [{c.body_a, c.body_b} for c in three.collisions] == [{"vial_a", "flask"}]
    assert three.first.depth_m == pytest.approx(0.003, abs=5e-4)
    unpaired = checker.check(np.array([panda.q_ready]), scene_with_flask_rim_at(0.001))
    assert not unpaired.ok  # only the leaf's pour target is allowed


def test_the_walk_places_items_and_a_lid_goes_with_its_vial(panda):
    lab, checks = plan_tree("gold_nanoparticles.yaml", SIM_LAB, panda)
    assert all(c.ok for c in checks)
    i = next(k for k, c in enumerate(checks) if c.name == "place vial_a_stand")
    assert checks[i].geometry.scene_before.held == ["vial_a"]  # the pick attached the vial nearest the fingers
    after = checks[i + 1].geometry.scene_before
    assert after.held == []
    np.testing.assert_allclose(after.poses["vial_a"], lab.objects["vial_a_stand"].pose, atol=1e-9)
    j = next(k for k, c in enumerate(checks) if c.name == "place lid_a_on_vial")
    later = checks[j + 1].geometry.scene_before
    assert later.on.get("lid_a") == "vial_a"
    # picking the vial now carries its lid
    from bt_lab.run.geometry import _event

    scene = later.copy()
    tool = panda.fk(panda.q_ready)
    lid_on_vial = np.linalg.inv(scene.poses["vial_a"]) @ scene.poses["lid_a"]
    scene.poses["vial_a"] = tool @ HELD_VIAL
    scene.poses["lid_a"] = scene.poses["vial_a"] @ lid_on_vial
    _event(scene, panda, panda.q_ready, "close", None, set())
    assert scene.held == ["vial_a", "lid_a"] and scene.width_m == pytest.approx(0.028)
    np.testing.assert_allclose(scene.attached["lid_a"], HELD_VIAL @ lid_on_vial, atol=1e-9)


# -- the shipped trees on the shipped labs ------------------------------------------------------------


@pytest.mark.parametrize("tree", ["pick_pour_place.yaml", "gold_nanoparticles.yaml", "magnetite.yaml"])
def test_the_shipped_trees_are_collision_free_on_the_sim_lab_with_their_clearances_printed(tree):
    r = bt_lab("plan", f"trees/{tree}")
    assert r.returncode == 0, r.stdout + r.stderr
    lines = [line for line in r.stdout.splitlines() if line.startswith(("ok", "FAIL"))]
    assert lines and all(line.startswith("ok") for line in lines)
    for line in lines:
        m = re.search(r"clearance +(-?\d+\.\d) mm \((\S+) - (\S+)\)", line)
        assert m, line
        assert float(m.group(1)) >= 0.0
    print(r.stdout)


@pytest.mark.parametrize("tree", ["pick_pour_place.yaml", "gold_nanoparticles.yaml", "magnetite.yaml"])
def test_the_shipped_trees_are_collision_free_on_the_real_lab_example(tree, panda):
    _, checks = plan_tree(tree, REAL_LAB, panda)
    assert all(c.ok for c in checks), [c.line() for c in checks if not c.ok]
    assert all(c.geometry.geometry.clearance is not None for c in checks)


@pytest.mark.parametrize("tree", ["pick_pour_place.yaml", "gold_nanoparticles.yaml", "magnetite.yaml"])
def test_the_shipped_trees_are_collision_free_on_the_franky_sim_lab(tree):
    """devices/franka_sim_lab.yaml is the simulated bench with the arm reached through franky: its trees must
    pass the same pre-flight (``bt-lab run`` refuses to start otherwise, before it connects to the arm)."""
    r = bt_lab("plan", f"trees/{tree}", "--lab", "devices/franka_sim_lab.yaml")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "FAIL" not in r.stdout


def test_the_franky_sim_lab_is_the_sim_lab_but_for_its_arm():
    sim, franky = load_lab(SIM_LAB), load_lab(ROOT / "devices" / "franka_sim_lab.yaml")
    assert (franky.robot.backend, franky.robot.model, franky.robot.host, franky.robot.realtime) == \
        ("franky", "fr3", "127.0.0.1", "ignore")
    assert sorted(sim.objects) == sorted(franky.objects)
    for name, obj in sim.objects.items():
        np.testing.assert_allclose(franky.objects[name].pose, obj.pose, atol=1e-12, err_msg=name)
    assert sorted(sim.labware) == sorted(franky.labware)
    for name, item in sim.labware.items():
        np.testing.assert_allclose(franky.labware[name].pose, item.pose, atol=1e-12, err_msg=name)
        a, b = franky.labware[name].shape.parts, item.shape.parts
        assert [(p.kind, p.dims, p.role) for p in a] == [(p.kind, p.dims, p.role) for p in b], name
        for pa, pb in zip(a, b):
            np.testing.assert_allclose(pa.pose, pb.pose, atol=1e-12, err_msg=name)


# -- at run time ---------------------------------------------------------------------------------------


def test_a_leaf_that_re_plans_into_a_collision_fails_before_moving(run_context, sim_clock, panda):
    lab = run_context.bench.lab
    run_context.panda = panda
    q0 = run_context.bench.robot.q()
    run_context.skills["pick"] = MockSkill("pick", ("vial",), plan=Plan(True, np.linspace(q0, SELF_COLLIDING_Q, 20)))
    run_context.geometry_guard = GeometryGuard(lab, panda, scenes={"root": Scene.of_lab(lab)})
    root = build_tree(loads_protocol("protocol: t\ntree:\n  pick: {object: vial_a_pick}\n", lab=lab).root,
                      run_context)
    assert tick_until(root, sim_clock, Status.FAILURE) == Status.FAILURE
    assert "collides" in root.feedback_message and "panda_link5" in root.feedback_message
    assert not run_context.bench.robot.called("start")
    # a clear motion runs
    run_context.skills["pick"] = MockSkill("pick", ("vial",), plan=Plan(True, np.stack([q0, q0])))
    root = build_tree(loads_protocol("protocol: t\ntree:\n  pick: {object: vial_a_pick}\n", lab=lab).root,
                      run_context)
    assert tick_until(root, sim_clock) == Status.SUCCESS
    assert run_context.bench.robot.called("start")


def test_a_lab_overlap_message_names_both_items():
    text = SIM_LAB.read_text().replace("\nlabware:\n", "\nlabware:\n  vial_c: {kind: vial, at: vial_a_pick}\n", 1)
    from bt_lab.config.located import ConfigError

    with pytest.raises(ConfigError) as e:
        loads_lab(text, "lab.yaml")
    (p,) = e.value.problems
    assert "'vial_a'" in p.message and "'vial_c'" in p.message and "overlaps" in p.message


# -- the motion the arm executes, not the rows ---------------------------------------------------------


def _hits(checker, q, scene, name):
    return [c for c in checker.check(np.array([q]), scene).collisions if name in (c.body_a, c.body_b)]


def test_a_collision_is_reported_at_the_time_the_trajectory_reaches_it(tmp_path, checker, panda):
    """The pre-flight walks the Trajectory the arm executes: the time it reports is the trajectory's, so the
    arm is clear of a shelf over the beaker just before it and in the shelf just after it (on the old row
    time law the same contact was reported 0.18 s earlier)."""
    from bt_lab.robot.timelaw import trajectory

    lab_file = lab_with(tmp_path, "  shelf: {kind: box, position: [0.40, 0.18, 0.27], size: [0.04, 0.04, 0.02]}\n")
    lab, checks = plan_tree("pick_pour_place.yaml", lab_file, panda)
    pick = checks[0]
    hit = pick.geometry.geometry.first
    assert hit is not None and "shelf" in (hit.body_a, hit.body_b)
    traj = trajectory(pick.plan, model=lab.robot.model, speed_scale=0.3, robot=panda)
    assert 0.1 < hit.time_s < traj.stops[0]  # on the way down to the beaker, before the gripper closes
    scene = pick.geometry.scene_before
    assert not _hits(checker, traj.q_at(hit.time_s - 0.04), scene, "shelf")
    assert _hits(checker, traj.q_at(hit.time_s + 0.04), scene, "shelf")


def test_the_checked_samples_follow_the_trajectory_in_space_and_time(panda):
    from bt_lab.robot.timelaw import _polyline_distance, trajectory
    from bt_lab.run.geometry import phase_samples

    _, checks = plan_tree("pick_pour_place.yaml", SIM_LAB, panda)
    for c in checks:
        traj = trajectory(c.plan, model="panda", speed_scale=0.3, robot=panda)
        assert len(traj.pieces) == len(c.plan.events) + 1
        for (t0, t1), (r0, r1) in zip(traj.pieces, traj.piece_rows):
            q, t = phase_samples(traj, r0, r1)
            assert t[0] == pytest.approx(t0) and t[-1] == pytest.approx(t1)
            assert np.all(np.diff(t) > 0) and np.diff(t).max() <= 0.02 + 1e-9
            np.testing.assert_allclose(q, np.array([traj.q_at(x) for x in t]), atol=1e-6)
            dense = traj.sample(1000.0)[1][int(round(t0 * 1000)) + 1:int(t1 * 1000)]
            assert _polyline_distance(dense, q).max() < 5e-4  # rad: the checker's joint-linear path is the arm's


def test_a_motion_that_cannot_be_timed_is_still_checked_along_its_rows(checker, panda):
    """trajectory() refuses it (here an unknown gripper action; the arm's start() refuses it too): the
    geometry walk checks its rows instead of failing the whole pre-flight with a traceback."""
    from bt_lab.run.geometry import motion_geometry

    lab = load_lab(SIM_LAB)
    path = np.linspace(panda.q_ready, panda.q_ready + [0.2, 0.1, 0.0, 0.1, 0.0, 0.1, 0.0], 5)
    plan = Plan(True, path, events=[(2, "wiggle")])
    g, _ = motion_geometry(checker, Scene.of_lab(lab), panda, plan, lab, None)
    assert g.ok and g.samples >= len(path)
