"""The three shipped protocol trees, run end to end on the default simulated lab (devices/sim_lab.yaml)
through ``run_protocol``, and the paper's numbers read back from the run folder (algorithms.md section 8).

Each tree runs once per module (about 1-5 s of wall time each); the tests read its run folder:
``journal.jsonl`` (one JSON event a line), ``data/titration.csv``, ``data/colour.csv`` and ``images/``.
Volumes in mL, times in seconds of the run's clock (0 at the start), temperatures in degC.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from bt_lab.config.lab import default_lab_path, load_lab
from bt_lab.drivers.colour import delta_e
from bt_lab.run.session import RunOptions, run_protocol
from bt_lab.sim.chemistry import GOLD_START_LAB

ROOT = Path(__file__).resolve().parents[1]
HOUR = 3600.0


class Run:
    """A finished run: its outcome and what its folder holds."""

    def __init__(self, outcome, folder: Path):
        self.outcome = outcome
        self.folder = Path(folder)
        lines = (self.folder / "journal.jsonl").read_text(encoding="utf-8").splitlines()
        self.journal = [json.loads(line) for line in lines if line.strip()]

    def finished(self, kind: str) -> list[dict]:
        """The ``action_finished`` events of one kind ("motion", "dispense", "relay", "image"), in order."""
        return [e for e in self.journal if e.get("event") == "action_finished" and e.get("kind") == kind]

    def rows(self, name: str) -> list[dict]:
        with open(self.folder / "data" / name, newline="", encoding="utf-8") as f:
            return list(csv.DictReader(f))


def _run(tmp_path_factory, tree: str) -> Run:
    out = tmp_path_factory.mktemp(tree) / "run"
    outcome, folder = run_protocol(RunOptions(protocol=str(ROOT / "trees" / f"{tree}.yaml"), out=str(out),
                                              quiet=True))
    return Run(outcome, folder)


@pytest.fixture(scope="module")
def pick_pour_place(tmp_path_factory):
    return _run(tmp_path_factory, "pick_pour_place")


@pytest.fixture(scope="module")
def magnetite(tmp_path_factory):
    return _run(tmp_path_factory, "magnetite")


@pytest.fixture(scope="module")
def gold(tmp_path_factory):
    return _run(tmp_path_factory, "gold_nanoparticles")


RUNS = ("pick_pour_place", "magnetite", "gold")


@pytest.mark.parametrize("name", RUNS)
def test_the_tree_succeeds_and_the_journal_ends_in_a_safe_state(name, request):
    run = request.getfixturevalue(name)
    assert run.outcome.status == "success", run.outcome.reason
    summary = json.loads((run.folder / "summary.json").read_text(encoding="utf-8"))
    assert summary["status"] == "success"
    failed = [e for e in run.journal if e.get("event") in ("leaf_failed", "error")
              or (e.get("event") == "action_finished" and not e.get("ok"))]
    assert failed == []
    assert run.journal[0]["event"] == "run_started"
    assert run.journal[-1]["event"] == "safe_state"
    assert (run.journal[-2]["event"], run.journal[-2]["status"]) == ("run_finished", "success")


# ---------------------------------------------------------------------------------------------------------
# pick, pour, place: the paper's validation sequence


def test_pick_pour_place_moves_the_beaker_there_and_back(pick_pour_place):
    motions = [(e["skill"], e["object"]) for e in pick_pour_place.finished("motion")]
    assert motions == [("pick", "beaker_pick"), ("pour", "flask"), ("place", "beaker_pick")]
    # every motion's joint path is in the run folder
    paths = [e for e in pick_pour_place.journal if e.get("event") == "motion_path"]
    assert len(paths) == 3
    for e in paths:
        assert (pick_pour_place.folder / e["file"]).is_file()
    pick = next(e for e in paths if e["skill"] == "pick")
    assert [a for _, a in pick["events"]] == ["close"]


# ---------------------------------------------------------------------------------------------------------
# magnetite: 100 mL FeSO4 poured into the flask, heated to 45 degC, titrated with 4 mL of NaOH to pH 12


def test_magnetite_collects_100_ml_of_feso4_then_pours_it_into_the_flask(magnetite):
    actions = [e for e in magnetite.journal if e.get("event") == "action_finished"
               and e.get("kind") in ("motion", "dispense")]
    labels = [(e["skill"], e["object"]) if e["kind"] == "motion" else ("dispense", e["reagent"])
              for e in actions]
    first_naoh = labels.index(("dispense", "NaOH"))
    assert labels[:first_naoh] == [
        ("pick", "beaker_pick"), ("predispense", "feso4_dispenser"), ("dispense", "FeSO4"),
        ("postdispense", "feso4_dispenser"), ("pour", "flask"), ("place", "beaker_pick"),
        ("stirrer_magnetite", "stir_plate")]
    feso4 = [e for e in magnetite.finished("dispense") if e["reagent"] == "FeSO4"]
    assert len(feso4) == 1
    assert feso4[0]["requested_ml"] == pytest.approx(100.0)
    assert feso4[0]["volume_ml"] == pytest.approx(100.0, abs=1.0)


def test_magnetite_titrates_at_45_degc_in_4_ml_doses_up_to_ph_12(magnetite):
    rows = magnetite.rows("titration.csv")
    total = [float(r["total_dispensed_ml"]) for r in rows]
    ph = [float(r["measured_pH"]) for r in rows]
    assert len(rows) >= 40
    # the 0 mL row (the pH before the first dose), then one row per 4 mL dose of NaOH
    assert total[0] == 0.0
    steps = [b - a for a, b in zip(total[:-1], total[1:])]
    assert all(s == pytest.approx(4.0, abs=0.2) for s in steps), steps
    naoh = [e for e in magnetite.finished("dispense") if e["reagent"] == "NaOH"]
    assert len(naoh) == len(rows) - 1
    assert all(e["requested_ml"] == pytest.approx(4.0) for e in naoh)
    # it stops at the first reading of pH 12: the NaOH that 100 mL of 0.45 M FeSO4 takes (2 OH- per Fe),
    # which it only takes if the iron was poured into the flask
    assert ph[-1] >= 12.0
    assert all(p < 12.0 for p in ph[:-1])
    assert 200.0 <= total[-1] <= 215.0
    assert ph[0] < 4.0
    # the titration started once the flask was at 45 degC
    assert float(rows[0]["temperature_C"]) >= 45.0
    heater_on = next(e for e in magnetite.finished("relay") if e["relay"] == "heater" and e["on"])
    assert float(rows[0]["time_s"]) > heater_on["time"]


def test_magnetite_switches_the_heater_and_the_stir_plate_off_at_the_end(magnetite):
    relays = [(e["relay"], e["on"]) for e in magnetite.finished("relay")]
    assert relays == [("stir_plate", True), ("heater", True), ("heater", False), ("stir_plate", False)]
    last_dose = max(e["time"] for e in magnetite.finished("dispense") if e["reagent"] == "NaOH")
    offs = [e for e in magnetite.finished("relay") if not e["on"]]
    assert all(e["time"] >= last_dose for e in offs)


# ---------------------------------------------------------------------------------------------------------
# gold nanoparticles: two vials, 4 mL KAuCl4 and 10 mL T-80 each, photographed at 1, 3 and 5 h


def _dispensed_per_vial(run: Run) -> dict[str, dict[str, float]]:
    """mL of each reagent dispensed while the arm held each vial (between its pick and its place)."""
    held = None
    out: dict[str, dict[str, float]] = {}
    for e in run.journal:
        if e.get("event") != "action_finished":
            continue
        if e["kind"] == "motion" and e["skill"] == "pick" and e["object"].startswith("vial_"):
            held = e["object"].removesuffix("_pick")
        elif e["kind"] == "motion" and e["skill"] == "place" and e["object"].startswith("vial_"):
            held = None
        elif e["kind"] == "dispense":
            assert held is not None, f"{e['reagent']} dispensed with no vial in the hand"
            got = out.setdefault(held, {})
            got[e["reagent"]] = got.get(e["reagent"], 0.0) + float(e["volume_ml"])
    return out


def test_gold_fills_both_vials_with_4_ml_kaucl4_and_10_ml_t80(gold):
    got = _dispensed_per_vial(gold)
    assert set(got) == {"vial_a", "vial_b"}
    for vial, reagents in got.items():
        assert set(reagents) == {"KAuCl4", "T-80"}, vial
        assert reagents["KAuCl4"] == pytest.approx(4.0, abs=0.1), vial
        assert reagents["T-80"] == pytest.approx(10.0, abs=0.2), vial
    motions = [(e["skill"], e["object"]) for e in gold.finished("motion")]
    assert ("place", "vial_a_stand") in motions and ("place", "vial_b_stand") in motions
    assert motions.count(("view", "vial_a_stand")) == 3 and motions.count(("view", "vial_b_stand")) == 3
    assert ("stirrer", "stir_plate") in motions


def test_gold_photographs_each_vial_at_1_3_and_5_hours(gold):
    rows = gold.rows("colour.csv")
    for vial in ("vial_a", "vial_b"):
        times = [float(r["time_s"]) for r in rows if r["vial"] == vial]
        assert len(times) == 3, vial
        for t, hours in zip(times, (1, 3, 5)):
            assert hours * HOUR <= t <= hours * HOUR + 15 * 60, (vial, t)
    images = [e for e in gold.finished("image")]
    assert len(images) == 6
    for e in images:
        assert (gold.folder / e["file"]).is_file()


def test_gold_the_stirred_vial_changes_colour_earlier(gold):
    lab = load_lab(default_lab_path())
    stirred = [name for name, v in lab.vials.items() if v.stir_bar]
    assert stirred == ["vial_b"]
    rows = gold.rows("colour.csv")
    # colour.csv's delta_e is against the vial's first image (at 1 h), so compare with the solution's
    # colour before the reduction instead: how far each vial has come at 1, 3 and 5 h.
    change = {vial: [float(delta_e(GOLD_START_LAB, (float(r["L"]), float(r["a"]), float(r["b"]))))
                     for r in rows if r["vial"] == vial]
              for vial in ("vial_a", "vial_b")}
    assert change["vial_b"][0] > change["vial_a"][0] + 5.0 or change["vial_b"][1] > change["vial_a"][1] + 5.0, change
    # both solutions do change, and never back
    for vial, series in change.items():
        assert len(series) == 3
        assert series[2] > 20.0, (vial, series)
        assert series[0] <= series[1] + 1.0 and series[1] <= series[2] + 1.0, (vial, series)


def test_gold_moves_the_lids_with_a_regrasp_and_leaves_them_on_their_vials(gold):
    """The lids really travel (the simulated fingers hold them) and end covering their vials."""
    import json

    state = json.loads((gold.folder / "sim_state.json").read_text())
    lab = __import__("bt_lab.config.lab", fromlist=["load_lab"]).load_lab(str(ROOT / "devices" / "sim_lab.yaml"))
    for lid in ("lid_a", "lid_b"):
        pose = state["things"][lid]["pose"]
        on_vial = lab.objects[f"{lid}_on_vial"].position
        assert abs(pose[0][3] - on_vial[0]) < 0.01 and abs(pose[1][3] - on_vial[1]) < 0.01
        assert abs(pose[2][3] - on_vial[2]) < 0.01
    grasps = [e for e in state["log"] if (e.get("event") if isinstance(e, dict) else None) == "grasped"]
    assert len(grasps) >= 2 + 2 * 2 + 3 * 2 * 2  # vials, lid covers (2 picks each), 3 inspections x 2 lids x 2
