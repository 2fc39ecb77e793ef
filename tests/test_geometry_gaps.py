"""Gaps found by attacking the collision pre-flight as a careless user: the run-time check on resume, a
pick that closes on nothing, vials and probe vessels that are not labware."""

import json
from pathlib import Path

import pytest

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
    code = main(["resume", str(killed), "--quiet"])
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
