"""Gaps found by attacking the collision pre-flight as a careless user: the run-time check on resume, a
pick that closes on nothing, vials and probe vessels that are not labware."""

import json
from pathlib import Path

from bt_lab.cli import main
from bt_lab.run.journal import read_journal

ROOT = Path(__file__).resolve().parents[1]
SIM_LAB = ROOT / "devices" / "sim_lab.yaml"
WALL = "  wall: {kind: box, position: [0.465, 0.175, 0.0], size: [0.02, 0.25, 0.35]}\n"


def lab_file(tmp_path, text: str, name="lab.yaml") -> Path:
    lab = tmp_path / name
    lab.write_text(text)
    return lab


def with_labware(extra: str) -> str:
    text = SIM_LAB.read_text()
    assert "\nlabware:\n" in text
    return text.replace("\nlabware:\n", "\nlabware:\n" + extra, 1)


# -- resume ---------------------------------------------------------------------------------------------


def test_a_resumed_run_checks_the_geometry_of_the_motions_it_re_plans(tmp_path, capsys):
    """A run is killed after its pick; the bench changes (a wall now stands between the beaker and the
    flask) before the resume. The resumed pour re-plans from where the arm is and is refused before it
    moves, naming the wall."""
    lab = lab_file(tmp_path, SIM_LAB.read_text())
    full = tmp_path / "full"
    assert main(["run", "trees/pick_pour_place.yaml", "--lab", str(lab), "--out", str(full), "--quiet"]) == 0
    lines = (full / "journal.jsonl").read_text().splitlines()
    events = [json.loads(line) for line in lines]
    pick_done = next(i for i, e in enumerate(events) if e["event"] == "node_finished" and e.get("path") == "root/0")
    killed = tmp_path / "killed"
    killed.mkdir()
    (killed / "journal.jsonl").write_text("\n".join(lines[:pick_done + 1]) + "\n")
    lab.write_text(with_labware(WALL))  # the bench changed while the run was down
    capsys.readouterr()
    assert main(["resume", str(killed), "--quiet"]) == 2  # the lab file changed: refused until accepted
    assert "lab file" in capsys.readouterr().err
    code = main(["resume", str(killed), "--quiet", "--accept-changes"])
    err = capsys.readouterr().err
    assert code == 1, err
    after = read_journal(killed)
    resumed = next(i for i, e in enumerate(after) if e["event"] == "run_resumed")
    moved = [e for e in after[resumed:] if e["event"] == "action_started" and e.get("kind") == "motion"]
    assert moved == []  # the pour never started
    summary = json.loads((killed / "summary.json").read_text())
    assert summary["status"] == "failed"
    assert "collides" in summary["reason"] and "wall" in summary["reason"], summary["reason"]
    assert after[-1]["event"] == "safe_state"


def test_a_resumed_run_on_an_unchanged_bench_still_finishes(tmp_path, capsys):
    full = tmp_path / "full"
    assert main(["run", "trees/pick_pour_place.yaml", "--out", str(full), "--quiet"]) == 0
    lines = (full / "journal.jsonl").read_text().splitlines()
    events = [json.loads(line) for line in lines]
    pick_done = next(i for i, e in enumerate(events) if e["event"] == "node_finished" and e.get("path") == "root/0")
    killed = tmp_path / "killed"
    killed.mkdir()
    (killed / "journal.jsonl").write_text("\n".join(lines[:pick_done + 1]) + "\n")
    assert main(["resume", str(killed), "--quiet"]) == 0
    summary = json.loads((killed / "summary.json").read_text())
    assert summary["status"] == "success" and summary["sessions"] == 2


# -- a pick that closes on nothing ------------------------------------------------------------------------

THIRD_VIAL_OBJECTS = ("  vial_c_pick:      {position: [0.38, -0.46, 0.04], yaw: 0 deg, note: vpick of vial C}\n"
                      "  vial_c_stand:     {position: [0.62, -0.30, 0.04], yaw: 0 deg, note: vplace of vial C}\n")
PICK_C = "protocol: c\ntree:\n  sequence:\n    - pick: {object: vial_c_pick}\n    - place: {object: vial_c_stand}\n"


def third_vial_lab(declared: bool) -> str:
    text = SIM_LAB.read_text().replace("\nobjects:\n", "\nobjects:\n" + THIRD_VIAL_OBJECTS, 1)
    return text.replace("\nlabware:\n", "\nlabware:\n  vial_c: {kind: vial, at: vial_c_pick}\n", 1) if declared \
        else text


def test_a_pick_of_an_object_with_no_labware_item_is_refused(tmp_path, capsys):
    """Vial C's poses were added but not the vial itself: what the hand would carry is unknown to the
    check, so the pick is refused, located, instead of passing as a pick of air."""
    tree = tmp_path / "c.yaml"
    tree.write_text(PICK_C)
    lab = lab_file(tmp_path, third_vial_lab(declared=False))
    capsys.readouterr()
    assert main(["plan", str(tree), "--lab", str(lab)]) == 1
    out, err = capsys.readouterr()
    fail = [line for line in out.splitlines() if line.startswith("FAIL")]
    assert len(fail) == 1 and "pick vial_c_pick" in fail[0] and "closes on nothing" in fail[0]
    assert f"{tree}:4:7: pick vial_c_pick: pick at vial_c_pick closes on nothing" in err, err
    assert "labware" in err and "Traceback" not in err
    # run refuses it before anything moves, exit 2
    assert main(["run", str(tree), "--lab", str(lab), "--out", str(tmp_path / "run"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "closes on nothing" in err
    assert not any(e["event"] == "action_started" for e in read_journal(tmp_path / "run"))
    # declared, the same pick carries vial C
    lab.write_text(third_vial_lab(declared=True))
    assert main(["plan", str(tree), "--lab", str(lab)]) == 0, capsys.readouterr()


# -- vials and probe vessels the labware does not hold ------------------------------------------------------


def test_a_watched_vial_that_is_not_labware_is_refused_located(tmp_path, capsys):
    """The third vial added to ``vials:`` (and its poses) but not to ``labware:``: the simulated world
    would have no vial C to fill or photograph. validate says so, located, exit 2."""
    text = third_vial_lab(declared=False).replace("\nvials:\n", "\nvials:\n  vial_c: {click: [320, 300]}\n", 1)
    lab = lab_file(tmp_path, text)
    line = next(i for i, ln in enumerate(text.splitlines(), 1) if ln.startswith("  vial_c: {click"))
    capsys.readouterr()
    assert main(["validate", str(lab)]) == 2
    err = capsys.readouterr().err
    assert f"{lab}:{line}:3: vial 'vial_c' is not in the lab's labware" in err, err
    assert "kind: vial" in err and "Traceback" not in err
    # declared, it is fine
    lab.write_text(third_vial_lab(declared=True).replace("\nvials:\n", "\nvials:\n  vial_c: {click: [320, 300]}\n", 1))
    assert main(["validate", str(lab)]) == 0, capsys.readouterr().err


def test_a_probe_in_a_vessel_that_is_not_labware_is_refused_located(tmp_path, capsys):
    text = SIM_LAB.read_text()
    assert "  flask:            {kind: flask, at: flask}\n" in text
    text = text.replace("  flask:            {kind: flask, at: flask}\n", "")
    lab = lab_file(tmp_path, text)
    lines = text.splitlines()
    ph = next(i for i, ln in enumerate(lines, 1) if ln.startswith("  ph: {kind: ph"))
    capsys.readouterr()
    assert main(["validate", str(lab)]) == 2
    err = capsys.readouterr().err
    assert f"{lab}:{ph}:" in err and "probe 'ph' vessel: no vessel in the lab's labware is 'flask'" in err, err
    assert "probe 'thermometer'" in err  # every problem at once
    # a vessel standing at the object the probe names is fine (the item named otherwise)
    lab.write_text(text.replace("\nlabware:\n", "\nlabware:\n  rbf: {kind: flask, at: flask}\n", 1))
    assert main(["validate", str(lab)]) == 0, capsys.readouterr().err
    # a lid is not a vessel
    lab.write_text(text.replace("vessel: flask", "vessel: lid_a_pick"))
    assert main(["validate", str(lab)]) == 2
    assert "probe 'ph' vessel: 'lid_a_pick' is a lid (lid_a), not a vessel" in capsys.readouterr().err


# -- motions pre-flight did not walk (a selector's later children) -----------------------------------------

FALLBACK = """protocol: fallbacks
tree:
  sequence:
    - pick: {object: beaker_pick}
    - selector:
        - elapsed: {at_least: 1 h}
        - pour: {object: flask}
    - place: {object: beaker_pick}
    - selector:
        - pick: {object: vial_a_pick}
        - pick: {object: vial_b_pick}
"""


def test_a_motion_in_a_selectors_fallback_is_checked_at_run_time(tmp_path):
    """Pre-flight walks a selector's first child only; a later child's motion re-plans at run time and
    must still be checked, from the scene expected when that child starts."""
    import numpy as np

    from bt_lab.robot import Panda, Plan
    from bt_lab.run.geometry import protocol_guard
    from bt_lab.run.preflight import preflight
    from bt_lab.run.session import RunOptions, prepare

    tree = tmp_path / "fallbacks.yaml"
    tree.write_text(FALLBACK)
    lab, skills, protocol = prepare(RunOptions(protocol=str(tree), lab=str(SIM_LAB), skills=None))
    panda = Panda()
    checks = preflight(protocol, lab, skills, panda, panda.q_ready)
    assert [c.path for c in checks] == ["root/0", "root/2", "root/3/0"]
    assert all(c.ok for c in checks)
    guard = protocol_guard(protocol, lab, panda, checks)
    # the fallback pour starts with the beaker in the hand (after the pick, the selector's first child
    # moved nothing); the fallback pick of vial B starts as the selector did, vial A not picked
    assert guard.scene_for("root/1/1").held == ["beaker"]
    assert guard.scene_for("root/3/1").held == []
    # a fallback motion that folds the arm onto itself is refused
    folding = np.array([0.88, 0.22, 1.54, -3.04, -1.71, 2.24, 0.44])
    plan = Plan(True, np.linspace(panda.q_ready, folding, 20))
    refusal = guard("root/3/1", plan, "vial_b_pick")
    assert refusal and "collides" in refusal and "panda_link5" in refusal
    # and on the simulated lab the fallbacks run (the pour re-plans and is checked clear)
    assert main(["run", str(tree), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    events = read_journal(tmp_path / "run")
    assert any(e["event"] == "action_started" and e.get("skill") == "pour" for e in events)


# -- a knob is grasped, the stir plate's housing is not ------------------------------------------------------


def test_turning_the_knob_allows_the_fingers_on_the_knob_only_not_on_the_housing():
    """The stirrer closes on the stir plate's knob: the fingers may touch the knob, not the housing under
    it. Raised 5 mm, the housing meets the fingertips; that is a collision. As shipped, the fingertips
    clear the housing."""
    import dataclasses

    import numpy as np

    from bt_lab.config.labware import Shape
    from bt_lab.robot import Panda
    from bt_lab.run.preflight import preflight
    from bt_lab.run.session import RunOptions, prepare

    lab, skills, protocol = prepare(RunOptions(protocol=str(ROOT / "trees" / "magnetite.yaml"), lab=str(SIM_LAB),
                                               skills=None))
    panda = Panda()
    checks = preflight(protocol, lab, skills, panda, panda.q_ready)
    stir = next(c for c in checks if c.name.startswith("stirrer"))
    assert stir.ok
    c = stir.geometry.geometry.clearance
    assert c.distance_m > 0.001 and {c.body_a, c.body_b} != {"panda_leftfinger", "stir_plate"}
    # the same plate with its housing 5 mm higher
    plate = lab.labware["stir_plate"]
    raised = []
    for part in plate.shape.parts:
        if part.role == "body":
            pose = np.array(part.pose)
            pose[2, 3] += 0.005
            pose.setflags(write=False)
            part = dataclasses.replace(part, pose=pose)
        raised.append(part)
    labware = dict(lab.labware, stir_plate=dataclasses.replace(plate, shape=Shape(tuple(raised))))
    lab = dataclasses.replace(lab, labware=labware)
    checks = preflight(protocol, lab, skills, panda, panda.q_ready)
    stir = next(c for c in checks if c.name.startswith("stirrer"))
    assert stir.planned and not stir.ok
    pairs = {frozenset((x.body_a, x.body_b)) for x in stir.geometry.geometry.collisions}
    assert frozenset(("panda_leftfinger", "stir_plate")) in pairs or frozenset(("panda_rightfinger", "stir_plate")) in pairs


def test_a_dispenser_that_is_not_labware_is_refused_located(tmp_path, capsys):
    """A dispenser in ``dispensers:`` with no labware item: the motions under its spout would not be checked
    against it."""
    text = SIM_LAB.read_text()
    assert "  naoh_dispenser:   {kind: dispenser, at: naoh_dispenser}\n" in text
    text = text.replace("  naoh_dispenser:   {kind: dispenser, at: naoh_dispenser}\n", "")
    lab = lab_file(tmp_path, text)
    naoh = next(i for i, ln in enumerate(text.splitlines(), 1) if ln.startswith("  NaOH:"))
    capsys.readouterr()
    assert main(["validate", str(lab)]) == 2
    err = capsys.readouterr().err
    assert f"{lab}:{naoh}:3: dispenser 'NaOH': nothing in the lab's labware is 'naoh_dispenser' or stands there" in err, err
    assert "kind: dispenser, at: naoh_dispenser" in err
    # modelled as a box of the user's own, named so, it is fine
    lab.write_text(text.replace("\nlabware:\n", "\nlabware:\n  naoh_dispenser: {kind: box, position: [0.70, 0.15, 0.33], "
                                                 "size: [0.04, 0.04, 0.06]}\n", 1))
    assert main(["validate", str(lab)]) == 0, capsys.readouterr().err
