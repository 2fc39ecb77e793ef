"""The labware model: kinds and their defaults, the lab file's labware section, and the lab checks
(overlap, below the bench, out of reach), located and naming both items."""

import os
import subprocess
import sys

import numpy as np
import pytest

from bt_lab.config.lab import load_lab, loads_lab
from bt_lab.config.labware import ARM_REACH_M, ARM_SHOULDER, KINDS, LID_BELOW_M, lowest_z
from bt_lab.config.located import ConfigError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SIM_LAB = os.path.join(ROOT, "devices", "sim_lab.yaml")
REAL_LAB = os.path.join(ROOT, "devices", "real_lab.example.yaml")

BASE = """\
lab: labware test
objects:
  vial_a_pick:  {position: [0.38, -0.30, 0.04], yaw: 0 deg}
  vial_a_stand: {position: [0.55, -0.22, 0.04], yaw: 0 deg}
  flask:        {position: [0.55, 0.15, 0.14], yaw: 20 deg}
labware:
  vial_a: {kind: vial, at: vial_a_pick}
  flask:  {kind: flask, at: flask}
"""


def problems_of(text):
    with pytest.raises(ConfigError) as e:
        loads_lab(text, "lab.yaml")
    return [(p.line, p.col, p.message) for p in e.value.problems]


def test_every_kind_has_a_shape_and_the_records_carry_capacity_and_grasp_width():
    lab = loads_lab(BASE + """\
  lid_a:  {kind: lid, position: [0.36, -0.18, -0.012]}
  beaker: {kind: beaker, position: [0.40, 0.15, 0.05], yaw: 30 deg}
  plate:  {kind: stir_plate, position: [0.50, -0.05, 0.05]}
  spout:  {kind: dispenser, position: [0.45, 0.30, 0.28]}
  rack:   {kind: box, position: [0.30, 0.40, 0.0], size: [0.10, 0.06, 0.04]}
  mantle: {kind: cylinder, position: [0.20, -0.40, 0.0], radius: 0.07, height: 5 cm}
""")
    w = lab.labware
    assert set(w) == {"vial_a", "flask", "lid_a", "beaker", "plate", "spout", "rack", "mantle"}
    assert {x.kind for x in w.values()} == set(KINDS)
    assert w["vial_a"].capacity_ml == 20.0 and w["vial_a"].grasp_width_m == pytest.approx(0.028)
    assert w["beaker"].capacity_ml == 250.0 and w["beaker"].grasp_width_m == pytest.approx(0.070)
    assert w["flask"].capacity_ml == 500.0 and w["flask"].grasp_width_m is None
    assert w["lid_a"].capacity_ml is None and w["lid_a"].grasp_width_m == pytest.approx(0.030)
    assert w["spout"].capacity_ml is None and w["spout"].grasp_width_m is None
    assert w["rack"].grasp_width_m is None and not w["rack"].movable
    assert w["vial_a"].movable and w["lid_a"].movable and not w["flask"].movable
    # poses: `at` takes the object's pose; position + yaw otherwise
    np.testing.assert_allclose(w["vial_a"].pose, lab.objects["vial_a_pick"].pose)
    np.testing.assert_allclose(w["beaker"].pose[:3, 0], [np.cos(np.pi / 6), np.sin(np.pi / 6), 0], atol=1e-12)
    # a box's / a cylinder's position is the centre of its bottom face
    assert min(lowest_z(p, w["rack"].pose) for p in w["rack"].shape.parts) == pytest.approx(0.0)
    assert w["rack"].shape.parts[0].pose[2, 3] == pytest.approx(0.02)
    assert w["mantle"].size == pytest.approx((0.07, 0.05))
    # a lid's shape lies above its (vial-grasp) frame
    assert min(lowest_z(p, w["lid_a"].pose) for p in w["lid_a"].shape.parts) == pytest.approx(-0.012 + LID_BELOW_M)
    assert w["vial_a"].pose.flags.writeable is False


def test_size_grasp_width_and_capacity_override_the_kinds_defaults():
    lab = loads_lab(BASE + """\
  big:   {kind: vial, position: [0.30, 0.30, 0.0], size: [0.040, 0.080], capacity: 60 mL}
  block: {kind: box, position: [0.30, 0.10, 0.0], size: [0.03, 0.03, 0.06], grasp_width: 30 mm}
""")
    big, block = lab.labware["big"], lab.labware["block"]
    assert big.grasp_width_m == pytest.approx(0.040) and big.capacity_ml == 60.0
    assert big.mouth_height_m == pytest.approx(0.080)
    assert block.grasp_width_m == pytest.approx(0.030) and block.movable


def test_two_overlapping_items_are_refused_naming_both():
    # a third vial's stand put exactly on vial A's
    text = BASE.replace("labware:\n", "  vial_c_pick: {position: [0.38, -0.30, 0.04], yaw: 0 deg}\nlabware:\n") \
        + "  vial_c: {kind: vial, at: vial_c_pick}\n"
    (line, col, message), = problems_of(text)
    assert (line, col) == (10, 3)  # the second of the two
    assert "'vial_c'" in message and "'vial_a'" in message and "overlaps" in message
    assert "lab.yaml:8:3" in message  # where the first one is written
    depth = float(message.rsplit("by ", 1)[1].split(" mm")[0])
    assert depth == pytest.approx(28.0, abs=0.5)  # coincident vials: a diameter deep


def test_touching_is_not_overlapping():
    lab = loads_lab(BASE + "  stand: {kind: box, position: [0.38, -0.30, 0.0], size: [0.05, 0.05, 0.04]}\n")
    assert "stand" in lab.labware  # the vial stands on it (base at z = 0.04)


def test_below_the_bench_and_out_of_reach_are_refused():
    problems = problems_of(BASE.replace("lab: labware test\n", "lab: labware test\nbench_height: 5 cm\n")
                           + "  far: {kind: box, position: [1.5, 0.0, 0.05], size: [0.1, 0.1, 0.1]}\n")
    by_line = {line: message for line, col, message in problems}
    assert "'vial_a'" in by_line[8] and "below the bench top" in by_line[8] and "10.0 mm" in by_line[8]
    assert "'flask'" in by_line[9] and "below the bench top" in by_line[9]
    assert "'far'" in by_line[10] and "out of the arm's reach" in by_line[10]


def test_bad_labware_entries_are_located_with_suggestions():
    problems = problems_of(BASE + """\
  a: {kind: vail, at: vial_a_pick}
  b: {kind: vial, at: vial_a_pik}
  c: {kind: box, position: [0.3, 0.3, 0.0]}
  d: {kind: cylinder, position: [0.3, 0.4, 0.0], size: [1, 2, 3]}
  e: {kind: flask, at: flask, grasp_width: 0.03}
  f: {kind: vial}
  g: {kind: vial, at: vial_a_pick, position: [0.3, 0.3, 0.0]}
  h: {kind: box, position: [0.3, 0.2, 0.0], size: [0.1, 0.1]}
""")
    text = "\n".join(f"{line}:{col}: {m}" for line, col, m in problems)
    assert "9:" in text and "did you mean 'vial'" in text
    assert "did you mean 'vial_a_pick'" in text
    assert "labware 'c' is missing 'size'" in text
    assert "labware 'd': a cylinder takes 'radius' and 'height'" in text
    assert "a flask is not held" in text
    assert "labware 'f' is missing 'at'" in text
    assert "either 'at'" in text
    assert "labware 'h' size must be [x, y, z]" in text


def test_the_shipped_labs_declare_their_labware():
    for path in (SIM_LAB, REAL_LAB):
        lab = load_lab(path)
        assert {"vial_a", "vial_b", "lid_a", "lid_b", "beaker", "flask", "stir_plate"} <= set(lab.labware)
        assert {w.kind for w in lab.labware.values()} >= {"vial", "lid", "beaker", "flask", "dispenser",
                                                          "stir_plate"}
        assert all(not w.note.startswith("implied") for w in lab.labware.values())
        for d in lab.dispensers.values():
            assert lab.labware[d.at].kind == "dispenser"


def test_a_lab_without_a_labware_section_implies_it_from_the_names():
    lab = loads_lab(BASE.split("labware:")[0])
    assert lab.labware["vial_a"].kind == "vial" and lab.labware["flask"].kind == "flask"
    assert lab.labware["vial_a"].note.startswith("implied")


def test_labware_at_finds_an_item_by_its_name_or_by_the_object_it_stands_at():
    lab = load_lab(SIM_LAB)
    assert lab.labware_at("vial_a_pick").name == "vial_a"
    assert lab.labware_at("vial_a").name == "vial_a"
    assert lab.labware_at("beaker_pick").grasp_width_m == pytest.approx(0.070)
    assert lab.labware_at("camera_view") is None


def test_moving_an_object_moves_the_labware_standing_at_it():
    lab = loads_lab(BASE)
    T = np.eye(4)
    T[:3, 3] = (0.5, 0.0, 0.05)
    moved = lab.with_poses({"vial_a_pick": T})
    np.testing.assert_allclose(moved.labware["vial_a"].pose, T)


def test_the_reach_bound_holds_the_panda_models_own():
    from bt_lab.robot import Panda

    panda = Panda()
    np.testing.assert_allclose(panda.shoulder, ARM_SHOULDER, atol=1e-3)
    assert panda.reach <= ARM_REACH_M


def test_validate_refuses_an_overlap_with_exit_2(tmp_path):
    lab = tmp_path / "lab.yaml"
    lab.write_text(BASE + "  vial_c: {kind: vial, position: [0.385, -0.30, 0.04]}\n")
    r = subprocess.run([sys.executable, "-m", "bt_lab.cli", "validate", str(lab)], capture_output=True,
                       text=True, cwd=ROOT)
    assert r.returncode == 2, r.stderr
    assert f"{lab}:9:3: labware 'vial_c' (vial) overlaps 'vial_a'" in r.stderr
    assert "Traceback" not in r.stderr


def test_validate_with_lab_refuses_an_overlapping_lab(tmp_path):
    lab = tmp_path / "lab.yaml"
    lab.write_text(open(SIM_LAB).read().replace("\nlabware:\n", "\nlabware:\n  vial_c: {kind: vial, at: vial_a_pick}\n", 1))
    r = subprocess.run([sys.executable, "-m", "bt_lab.cli", "validate", "trees/pick_pour_place.yaml", "--lab",
                        str(lab)], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2, r.stderr
    assert "labware 'vial_c' (vial) overlaps 'vial_a'" in r.stderr or "labware 'vial_a' (vial) overlaps 'vial_c'" in r.stderr
    assert f"{lab}:" in r.stderr and "Traceback" not in r.stderr


def test_a_things_places_are_the_objects_its_name_begins():
    from bt_lab.config.labware import places_of

    objects = ["vial_a_pick", "vial_ab_pick", "vial_a_stand", "vial_a", "lid_a_on_vial", "flask"]
    assert places_of("vial_a", objects) == ("vial_a_pick", "vial_a_stand")
    assert places_of("lid_a", objects) == ("lid_a_on_vial",)
    assert places_of("beaker", objects) == ()
