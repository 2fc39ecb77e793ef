"""Kill a run at random points with SIGKILL, then resume it: nothing finished is done again, nothing is
lost, an interrupted action is never redone silently (exit 3 until the operator says how)."""

import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bt_lab.cli import main
from bt_lab.run.journal import read_journal

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-c", "import sys; from bt_lab.cli import main; sys.exit(main())"]


def kill_at(folder: Path, actions: int, delay_s: float) -> None:
    """Run magnetite at 1000x real time and SIGKILL it ``delay_s`` after its ``actions``-th action
    started (the protocol has about 65 actions: motions, relay switches, dispenses)."""
    proc = subprocess.Popen(CLI + ["run", "trees/magnetite.yaml", "--out", str(folder), "--speed", "1000",
                                   "--quiet"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60 and sum(
                e["event"] == "action_started" for e in read_journal(folder)) < actions:
            time.sleep(0.005)
        time.sleep(delay_s)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()


def resume(folder: Path, capsys) -> tuple[int, str]:
    code = main(["resume", str(folder), "--quiet"])
    err = capsys.readouterr().err
    if code == 3:  # an action was cut by the kill: the operator decides; here, redo what never started
        events = read_journal(folder)
        finished = {e["action_id"] for e in events if e["event"] == "action_finished"}
        cut = [e for e in events if e["event"] == "action_started" and e["action_id"] not in finished]
        assert cut and all(e["action_id"] in err for e in cut), err
        # (a dose cut by the kill: deliver the rest; 'done' records only what it delivered since issue 9)
        choice = "redo" if all(e["kind"] in ("motion", "relay", "image") for e in cut) else "rest"
        code = main(["resume", str(folder), "--quiet", "--interrupted", choice])
        capsys.readouterr()
    return code, err


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_killed_at_a_random_point_then_resumed(tmp_path, capsys, seed):
    folder = tmp_path / "run"
    rng = random.Random(seed)
    actions, delay = rng.randint(1, 60), rng.uniform(0.0, 0.05)
    kill_at(folder, actions, delay)
    before = read_journal(folder)
    assert before[-1]["event"] != "safe_state", "the run ended before the kill"
    code, _ = resume(folder, capsys)
    assert code == 0, f"resume after a kill {delay:.3f} s after action {actions} failed"
    events = read_journal(folder)
    assert events[-1]["event"] == "safe_state"
    # every action finished once at most (a redo follows an interrupted start, never a finished one)
    finished = [e["action_id"] for e in events if e["event"] == "action_finished" and e.get("ok", True)]
    assert len(finished) == len(set(finished))
    # the titration file: one row per dose, volumes strictly rising in 4 mL steps, no gap
    rows = (folder / "data" / "titration.csv").read_text().splitlines()[1:]
    volumes = [float(r.split(",")[0]) for r in rows]
    steps = [b - a for a, b in zip(volumes, volumes[1:])]
    assert all(3.5 < s < 4.5 for s in steps), steps
    assert float(rows[-1].split(",")[1]) >= 12
    # what reached the flask is what the journal says was dispensed
    state = json.loads((folder / "sim_state.json").read_text())
    naoh_journal = sum(e["volume_ml"] for e in events if e["event"] == "action_finished"
                       and e.get("kind") == "dispense" and e.get("reagent") == "NaOH" and e.get("ok", True))
    naoh_journal += sum(e["volume_ml"] for e in events if e["event"] == "dispense_cancelled"
                        and e.get("reagent") == "NaOH")  # what a cut dose delivered before its rest
    flask = next(v for k, v in state["things"].items() if k == "flask")
    assert flask["contents"]["NaOH"] == pytest.approx(naoh_journal, rel=0.025)  # the true flow is within 2 %
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "success" and summary["sessions"] == 2


def test_resume_refuses_an_interrupted_dispense_and_names_it(tmp_path, capsys):
    finished = tmp_path / "full"
    assert main(["run", "trees/magnetite.yaml", "--out", str(finished), "--quiet"]) == 0
    lines = (finished / "journal.jsonl").read_text().splitlines()
    cut = next(i for i, line in enumerate(lines)
               if '"action_started"' in line and '"dispense"' in line and "NaOH" in line)
    killed = tmp_path / "killed"
    killed.mkdir()
    (killed / "journal.jsonl").write_text("\n".join(lines[:cut + 1]) + '\n{"time": 12')  # + a torn line
    capsys.readouterr()
    assert main(["resume", str(killed)]) == 3
    err = capsys.readouterr().err
    started = json.loads(lines[cut])
    assert started["action_id"] in err and "4.0 mL NaOH" in err and "--interrupted done" in err
    assert main(["resume", str(killed), "--interrupted", "sometimes"]) == 2


def test_resume_of_a_folder_without_a_run(tmp_path, capsys):
    assert main(["resume", str(tmp_path)]) == 2
    assert "not a run folder" in capsys.readouterr().err


def test_a_dispense_cut_short_by_an_abort_is_not_redone_silently(tmp_path, capsys):
    """SIGTERM during the 100 mL FeSO4 dose: the valve closes, the cut volume is journaled, and resume
    stops (exit 3) until the operator decides; 'done' then counts the dose once."""
    folder = tmp_path / "run"
    proc = subprocess.Popen(CLI + ["run", "trees/magnetite.yaml", "--out", str(folder), "--speed", "100",
                                   "--quiet"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60 and not any(
                e["event"] == "action_started" and e.get("kind") == "dispense" for e in read_journal(folder)):
            time.sleep(0.01)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 1
    finally:
        if proc.poll() is None:
            proc.kill()
    events = read_journal(folder)
    cut = [e for e in events if e["event"] == "dispense_cancelled"]
    assert cut and cut[0]["volume_ml"] < 100
    assert any(e["event"] == "action_finished" and not e["ok"] and e.get("reason") == "interrupted" for e in events)
    capsys.readouterr()
    assert main(["resume", str(folder), "--quiet"]) == 3
    assert "100.0 mL FeSO4" in capsys.readouterr().err
    assert main(["resume", str(folder), "--quiet", "--interrupted", "done"]) == 0
    events = read_journal(folder)
    feso4 = [e for e in events if e["event"] == "action_finished" and e.get("reagent") == "FeSO4" and e["ok"]]
    assert feso4 == []  # not dispensed again
    assert [e["action_id"] for e in events if e["event"] == "interrupted_marked_done"] == [cut[0]["action_id"]]


def killed_at_heater_on(tmp_path: Path, tail: str = "") -> tuple[Path, Path, int]:
    """A magnetite run, and a copy of it cut just after the heater's switch-on started (its journal to that
    line, then ``tail``; its saved world): (the full run's folder, the cut one's, the cut line's index)."""
    full = tmp_path / "full"
    assert main(["run", "trees/magnetite.yaml", "--out", str(full), "--quiet"]) == 0
    lines = (full / "journal.jsonl").read_text().splitlines()
    cut = next(i for i, line in enumerate(lines)
               if '"action_started"' in line and '"relay": "heater"' in line and '"on": true' in line)
    killed = tmp_path / "killed"
    killed.mkdir()
    (killed / "journal.jsonl").write_text("\n".join(lines[:cut + 1]) + "\n" + tail)
    (killed / "sim_state.json").write_text((full / "sim_state.json").read_text())
    return full, killed, cut


def test_an_interrupted_relay_marked_done_is_switched_back_on(tmp_path, capsys):
    _, killed, _ = killed_at_heater_on(tmp_path, tail='{"time": 9, "ev')  # a torn tail
    capsys.readouterr()
    assert main(["resume", str(killed), "--quiet", "--interrupted", "done"]) == 0
    events = read_journal(killed)
    decision = [e for e in events if e["event"] == "interrupted_marked_done"]
    assert len(decision) == 1 and decision[0]["relay"] == "heater"  # kept although the journal was torn
    assert {"relay": "heater", "on": True}.items() <= next(
        e for e in events if e["event"] == "restored" and e.get("relay") == "heater").items()
    assert events[-1]["event"] == "safe_state"


@pytest.mark.parametrize("saved, where, message", [
    ('{"format": "bt-lab sim world", "version": 99}', ":1:1: ", "version 99"),
    ("garbage", ":1:1: ", "not valid JSON"),
    ("\udcff\udcfe", ":1:1: ", "not UTF-8 text"),
])
def test_a_bad_saved_world_is_refused_before_the_resume_writes_anything(tmp_path, capsys, saved, where, message):
    """A resume with a saved simulated world it cannot read (another bt-lab's version, a broken file) wrote
    the operator's decision and run_resumed, then failed the run (exit 1) for good: mended, the folder said
    'this run ended (failed ...): nothing to resume'. It is now refused as a bad journal line is: located,
    exit 2, the journal as it was; mended, the resume goes on."""
    full, killed, _ = killed_at_heater_on(tmp_path)
    good = json.loads((full / "sim_state.json").read_text())
    bad = saved.replace("bt-lab sim world", str(good.get("format")))
    (killed / "sim_state.json").write_bytes(bad.encode("utf-8", "surrogateescape"))  # the last: not UTF-8
    before = (killed / "journal.jsonl").read_bytes()
    capsys.readouterr()
    assert main(["resume", str(killed), "--quiet", "--interrupted", "done"]) == 2
    err = capsys.readouterr().err
    assert f"sim_state.json{where}" in err and message in err and "Traceback" not in err, err
    assert (killed / "journal.jsonl").read_bytes() == before
    (killed / "sim_state.json").write_text(json.dumps(good))
    assert main(["resume", str(killed), "--quiet", "--interrupted", "done"]) == 0


def test_resume_json_prints_every_line_this_session_writes_the_decisions_included(tmp_path, capsys):
    """docs/runs.md: --json is 'every event of this session ... exactly the journal's fields'. A resume's
    decision about the cut action (interrupted_marked_done) went into the journal but not onto stdout."""
    _, killed, cut = killed_at_heater_on(tmp_path)
    capsys.readouterr()
    assert main(["resume", str(killed), "--json", "--interrupted", "done"]) == 0
    printed = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    written = read_journal(killed)[cut + 1:]
    assert written[0]["event"] == "interrupted_marked_done"
    assert printed == written
