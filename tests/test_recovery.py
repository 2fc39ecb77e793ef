"""A robot error mid-motion: the backend recovers automatically, the arm holds and keeps what it holds, the
leaf fails with the robot's text; a retry re-plans from where the arm is, and without one the run ends
safe with the reason. On the simulated arm (``--fault robot-stop@TIME``)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-c", "import sys; from bt_lab.cli import main; sys.exit(main())"]

RETRY_TREE = """protocol: pick, pour with a retry, place
tree:
  sequence:
    - pick: {object: beaker_pick}
    - retry:
        times: 2
        do:
          pour: {object: flask}
    - place: {object: beaker_pick}
"""


def bt_lab(*args, timeout=300):
    return subprocess.run(CLI + [str(a) for a in args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def events_of(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "journal.jsonl").read_text().splitlines()]


def motion_rows(folder: Path, event: dict) -> np.ndarray:
    with open(folder / event["file"]) as f:
        rows = list(csv.reader(f))
    return np.array([[float(x) for x in r[-7:]] for r in rows[1:]])


def pour_window(events):
    started = [e for e in events if e["event"] == "action_started" and e.get("skill") == "pour"]
    return started


def check_retried_from_where_the_arm_stopped(out: Path, reason_text: str):
    events = events_of(out)
    assert json.loads((out / "summary.json").read_text())["status"] == "success"
    failed = [e for e in events if e["event"] == "leaf_failed"]
    assert len(failed) == 1 and reason_text in failed[0]["reason"] and "pour" in failed[0]["reason"]
    pours = [e for e in events if e["event"] == "motion_path" and e.get("skill") == "pour"]
    assert len(pours) == 2
    first, second = motion_rows(out, pours[0]), motion_rows(out, pours[1])
    # The second attempt was planned from where the arm held after the error: not the first's start, and
    # on (or within the arm's tracking of) the first attempt's path.
    assert np.abs(second[0] - first[0]).max() > 0.01
    gaps = np.abs(first - second[0]).max(axis=1)
    assert gaps.min() < 0.05
    world = json.loads((out / "sim_state.json").read_text())
    assert world["held"] is None and world["things"]["beaker"]["at"] == "beaker_pick"  # carried on, put back


def test_sim_robot_stop_mid_pour_is_retried_from_where_the_arm_holds(tmp_path):
    tree = tmp_path / "retry.yaml"
    tree.write_text(RETRY_TREE)
    out = tmp_path / "run"
    r = bt_lab("run", tree, "--out", out, "--quiet", "--fault", "robot-stop@8s")
    assert r.returncode == 0, r.stdout + r.stderr
    check_retried_from_where_the_arm_stopped(out, "robot-stop")


def test_sim_robot_stop_mid_pour_without_retry_ends_safe_holding_the_beaker(tmp_path):
    out = tmp_path / "run"
    r = bt_lab("run", "trees/pick_pour_place.yaml", "--out", out, "--quiet", "--fault", "robot-stop@8s")
    assert r.returncode == 1, r.stdout + r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "robot-stop" in summary["reason"]
    events = events_of(out)
    assert events[-1]["event"] == "safe_state"
    world = json.loads((out / "sim_state.json").read_text())
    assert world["held"] == "beaker"  # the gripper was never opened on the held beaker
