"""Issue 9, "never twice, never lost": one process per run folder, the tree's fingerprint on resume,
every millilitre accounted for, and the chemistry checked before the first drop."""

import fcntl
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bt_lab.cli import main
from bt_lab.run.journal import read_journal

ROOT = Path(__file__).resolve().parents[1]
FAST = "1000"  # the fastest --speed: a resume takes a few seconds of wall time
CLI = [sys.executable, "-c", "import sys; from bt_lab.cli import main; sys.exit(main())"]


def start(*args):
    return subprocess.Popen(CLI + list(args), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for(folder: Path, predicate, timeout_s=60.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        events = read_journal(folder)
        if predicate(events):
            return events
        time.sleep(0.01)
    raise AssertionError("the journal never showed what was awaited")


def finished_once(events):
    done = [e["action_id"] for e in events if e["event"] == "action_finished" and e.get("ok", True)]
    return len(done) == len(set(done))


# -- 1. one process per run folder ------------------------------------------------------------------------

def test_a_resume_while_the_run_goes_on_is_refused_and_writes_nothing(tmp_path):
    folder = tmp_path / "D"
    first = start("run", "trees/magnetite.yaml", "--out", str(folder), "--speed", "600", "--quiet")
    try:
        wait_for(folder, lambda ev: any(e["event"] == "action_started" for e in ev))
        second = subprocess.run(CLI + ["resume", str(folder), "--quiet"], cwd=ROOT, capture_output=True,
                                text=True, timeout=60)
        assert second.returncode == 2, second.stderr
        assert f"process {first.pid}" in second.stderr and "Traceback" not in second.stderr
        again = subprocess.run(CLI + ["run", "trees/magnetite.yaml", "--out", str(folder), "--quiet"], cwd=ROOT,
                               capture_output=True, text=True, timeout=60)
        assert again.returncode == 2 and f"process {first.pid}" in again.stderr
        assert first.wait(timeout=120) == 0
    finally:
        if first.poll() is None:
            first.kill()
    events = read_journal(folder)
    names = [e["event"] for e in events]
    assert names.count("run_started") == 1 and "run_resumed" not in names and "error" not in names
    assert names[-1] == "safe_state" and finished_once(events)
    assert json.loads((folder / "summary.json").read_text())["status"] == "success"
    rows = (folder / "data" / "titration.csv").read_text().splitlines()
    assert rows[0].startswith("total_dispensed_ml") and sum(r.startswith("total") for r in rows) == 1
    # the header, the 0 mL row, then a row per NaOH dose
    assert len(rows) - 2 == sum(e["event"] == "action_finished" and e.get("reagent") == "NaOH" for e in events)


#: bt-lab on a slow file system: opening the journal takes a second (so that two processes started
#: together are both past any check of the folder before either has written into it)
SLOW_DISK = [sys.executable, "-c",
             "import sys, time\n"
             "from bt_lab.run import journal\n"
             "original = journal.JournalRecorder.__init__\n"
             "def slow(self, *a, **k):\n"
             "    time.sleep(1.0)\n"
             "    original(self, *a, **k)\n"
             "journal.JournalRecorder.__init__ = slow\n"
             "from bt_lab.cli import main\n"
             "sys.exit(main())\n"]


def test_two_runs_started_together_into_one_folder_one_of_them_runs(tmp_path):
    folder = tmp_path / "D"
    procs = [subprocess.Popen(SLOW_DISK + ["run", "trees/magnetite.yaml", "--out", str(folder), "--speed", "600",
                                           "--quiet"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    codes = sorted(p.returncode for p in procs)
    assert codes == [0, 2], outs
    assert any("this run folder is in use by" in err for _, err in outs)  # by its pid once the holder wrote it
    events = read_journal(folder)
    assert [e["event"] for e in events].count("run_started") == 1 and finished_once(events)
    header = (folder / "data" / "titration.csv").read_text().count("total_dispensed_ml")
    assert header == 1


def test_two_resumes_of_a_killed_run_at_once_one_of_them_runs(tmp_path):
    folder = tmp_path / "D"
    run = start("run", "trees/magnetite.yaml", "--out", str(folder), "--speed", "600", "--quiet")
    wait_for(folder, lambda ev: sum(e["event"] == "action_finished" and e.get("reagent") == "NaOH"
                                    for e in ev) >= 3)
    run.send_signal(signal.SIGKILL)
    run.wait(timeout=30)
    procs = [start("resume", str(folder), "--quiet", "--interrupted", "done", "--speed", "600") for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    codes = sorted(p.returncode for p in procs)
    assert codes == [0, 2], outs
    events = read_journal(folder)
    assert finished_once(events) and events[-1]["event"] == "safe_state"
    assert [e["event"] for e in events].count("run_resumed") == 1


def test_a_lock_held_by_another_process_names_it_and_a_dead_holders_lock_is_taken_over(tmp_path, capsys):
    folder = tmp_path / "D"
    folder.mkdir()
    fd = os.open(folder / "run.lock", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    os.write(fd, b"4242\n")
    try:
        assert main(["run", "trees/pick_pour_place.yaml", "--out", str(folder), "--quiet"]) == 2
        assert "process 4242" in capsys.readouterr().err
        assert sorted(p.name for p in folder.iterdir()) == ["run.lock"]  # nothing written
    finally:
        os.close(fd)  # the holder "dies": its lock goes with it; its pid stays in the file
    assert (folder / "run.lock").read_text() == "4242\n"
    assert main(["run", "trees/pick_pour_place.yaml", "--out", str(folder), "--quiet"]) == 0
    assert read_journal(folder)[-1]["event"] == "safe_state"


# -- 4, 5. every millilitre accounted for ------------------------------------------------------------------

def summary_of(folder):
    return json.loads((folder / "summary.json").read_text())["results"]


def csv_total(folder):
    """The titration's last total (mL) and its rows after a dose (the 0 mL row, the pH before the first
    dose, is not one)."""
    rows = (folder / "data" / "titration.csv").read_text().splitlines()[1:]
    dosed = [r for r in rows if float(r.split(",")[0]) > 0]
    return float(rows[-1].split(",")[0]) if rows else 0.0, len(dosed)


def world(folder):
    return json.loads((folder / "sim_state.json").read_text())["things"]


def sigterm_during_feso4(folder):
    proc = start("run", "trees/magnetite.yaml", "--out", str(folder), "--speed", "100", "--quiet")
    try:
        wait_for(folder, lambda ev: any(e["event"] == "valve_open" and e.get("reagent") == "FeSO4" for e in ev))
        time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 1
    finally:
        if proc.poll() is None:
            proc.kill()
    cut = [e for e in read_journal(folder) if e["event"] == "dispense_cancelled"]
    assert len(cut) == 1 and 0 < cut[0]["volume_ml"] < 100 and cut[0]["estimated"] is False
    # the exit message says what the cut dose delivered
    assert f"root/2 cut: {cut[0]['volume_ml']:.1f} of 100 mL FeSO4 delivered" in out, out
    return cut[0]


def test_a_dose_cut_by_sigterm_says_what_it_delivered_and_done_counts_that_once(tmp_path, capsys):
    folder = tmp_path / "run"
    cut = sigterm_during_feso4(folder)
    capsys.readouterr()
    assert main(["resume", str(folder), "--quiet"]) == 3
    err = capsys.readouterr().err
    assert f"{cut['volume_ml']:.1f} of 100 mL delivered" in err and "--interrupted rest" in err
    assert main(["resume", str(folder), "--quiet", "--interrupted", "done", "--speed", FAST]) == 0
    results = summary_of(folder)
    assert results["dispensed_ml"]["FeSO4"] == pytest.approx(cut["volume_ml"], abs=0.001)
    total, rows = csv_total(folder)
    assert results["dispensed_ml"]["NaOH"] == pytest.approx(total, abs=0.01)
    assert results["doses"]["NaOH"] == rows and results["doses"]["FeSO4"] == 1
    poured = world(folder)["flask"]["contents"]["FeSO4"]
    assert poured == pytest.approx(cut["volume_ml"], rel=0.025)  # the true flow is within 2 % of the model


def test_rest_delivers_only_what_is_missing(tmp_path, capsys):
    folder = tmp_path / "run"
    cut = sigterm_during_feso4(folder)
    assert main(["resume", str(folder), "--quiet", "--interrupted", "rest", "--speed", FAST]) == 0
    events = read_journal(folder)
    rest = [e for e in events if e["event"] == "action_finished" and e.get("reagent") == "FeSO4" and e["ok"]]
    assert len(rest) == 1
    again = [e for e in events if e["event"] == "action_started" and e.get("reagent") == "FeSO4"][1:]
    assert len(again) == 1 and again[0]["rest_of_cut_dose"] and again[0]["requested_ml"] == 100
    assert rest[0]["volume_ml"] == pytest.approx(100 - cut["volume_ml"], abs=0.05)
    assert summary_of(folder)["dispensed_ml"]["FeSO4"] == pytest.approx(100.0, abs=0.05)
    assert world(folder)["flask"]["contents"]["FeSO4"] == pytest.approx(100.0, rel=0.025)
    assert finished_once(events)


def test_a_kill_during_a_dose_is_rebuilt_from_its_valve_events(tmp_path, capsys):
    folder = tmp_path / "run"
    proc = start("run", "trees/magnetite.yaml", "--out", str(folder), "--speed", "100", "--quiet")
    try:
        wait_for(folder, lambda ev: any(e["event"] == "valve_open" and e.get("reagent") == "FeSO4" for e in ev))
        time.sleep(0.15)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    events = read_journal(folder)
    opened = [e for e in events if e["event"] == "valve_open" and e.get("reagent") == "FeSO4"]
    assert opened and all("up_to_ml" in e and "time" in e and "ms" in e for e in opened)
    if any(e["event"] == "action_finished" and e.get("reagent") == "FeSO4" for e in events):
        pytest.skip("the dose finished before the kill")
    sent = opened[-1]["up_to_ml"]  # the board ends an opening it was sent by itself
    capsys.readouterr()
    assert main(["resume", str(folder), "--quiet"]) == 3
    assert f"about {sent:.1f} of 100 mL delivered" in capsys.readouterr().err
    assert main(["resume", str(folder), "--quiet", "--interrupted", "done", "--speed", FAST]) == 0
    assert summary_of(folder)["dispensed_ml"]["FeSO4"] == pytest.approx(sent, abs=0.001)
    assert world(folder)["flask"]["contents"]["FeSO4"] == pytest.approx(sent, rel=0.025)


def test_a_serial_disconnect_during_a_dose_still_journals_its_estimated_volume(tmp_path):
    folder = tmp_path / "run"
    r = subprocess.run(CLI + ["run", "trees/magnetite.yaml", "--out", str(folder), "--quiet",
                              "--fault", "serial-disconnect@40s"], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    events = read_journal(folder)
    cut = [e for e in events if e["event"] == "dispense_cancelled"]
    assert len(cut) == 1 and cut[0]["estimated"] is True and cut[0]["reagent"] == "FeSO4"
    failed = next(e for e in events if e["event"] == "action_finished" and e.get("reagent") == "FeSO4")
    assert failed["ok"] is False and failed["volume_ml"] == cut[0]["volume_ml"] and failed["estimated"]
    results = summary_of(folder)
    assert results["dispensed_ml"] == {"FeSO4": pytest.approx(cut[0]["volume_ml"], abs=0.001)}
    in_beaker = world(folder)["beaker"]["contents"]["FeSO4"]
    assert 0 < in_beaker <= cut[0]["volume_ml"] * 1.025  # an upper bound: the flow stopped with the board
    assert events[-1]["event"] == "safe_state"


# -- 3, 6. chemistry checked before the first drop; spills reported -------------------------------------

def protocol_variant(tmp_path, name, *replacements):
    text = (ROOT / "trees" / "magnetite.yaml").read_text()
    for old, new in replacements:
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / name
    path.write_text(text)
    return path


def test_an_overflowing_protocol_is_refused_before_the_first_drop(tmp_path):
    bad = protocol_variant(tmp_path, "over.yaml", ("volume: 100 mL}", "volume: 200 mL}"),
                           ("at_most: 100 ", "at_most: 105 "))
    out = tmp_path / "run"
    for command in (["run", str(bad), "--out", str(out), "--quiet"], ["plan", str(bad)],
                    ["validate", str(bad), "--lab", "devices/sim_lab.yaml"]):
        r = subprocess.run(CLI + command, cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert r.returncode in (1, 2) and "Traceback" not in r.stderr
        assert f"{bad}:30:15:" in r.stderr and "flask (500 mL) would overflow" in r.stderr, r.stderr
    assert not out.exists()


def test_a_reservoir_overdraw_is_refused_at_the_second_dose(tmp_path, capsys):
    bad = protocol_variant(tmp_path, "twice.yaml", ("    - dispense: {reagent: FeSO4, volume: 100 mL}\n",
                                                    "    - dispense: {reagent: NaOH, volume: 300 mL}\n"
                                                    "    - dispense: {reagent: NaOH, volume: 300 mL}\n"))
    assert main(["run", str(bad), "--out", str(tmp_path / "run"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:12:" in err and "150 mL left" in err and f"{bad}:11:" not in err
    assert not (tmp_path / "run").exists()


def test_a_dispense_with_nothing_under_the_spout_is_refused(tmp_path, capsys):
    bad = protocol_variant(tmp_path, "bench.yaml", ("    - predispense: {reagent: FeSO4}\n", ""))
    assert main(["run", str(bad), "--out", str(tmp_path / "run"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:10:" in err and "nothing under the spout" in err


def test_the_titration_loop_bound_is_a_warning_not_a_refusal(tmp_path, capsys):
    assert main(["run", "trees/magnetite.yaml", "--out", str(tmp_path / "run"), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "trees/magnetite.yaml:24:7" in err and "depends on a reading" in err


def test_a_spill_at_run_time_fails_the_leaf_and_is_in_the_journal_summary_and_report(tmp_path, capsys):
    """An overflow the pre-flight cannot see (its check is skipped here, as an old run folder would be):
    the simulated world's spill is a journal event, fails the leaf and is shown."""
    over = protocol_variant(tmp_path, "over.yaml", ("volume: 100 mL}", "volume: 200 mL}"),
                            ("at_most: 100 ", "at_most: 105 "))
    folder = tmp_path / "run"
    assert main(["run", str(over), "--out", str(folder), "--quiet", "--no-preflight"]) == 1
    events = read_journal(folder)
    spills = [e for e in events if e["event"] == "spill"]
    assert spills and spills[0]["reason"] == "overflow" and spills[0]["volume_ml"] > 0
    failed = [e for e in events if e["event"] == "leaf_failed"]
    assert failed and "spilled" in failed[0]["reason"] and failed[0]["path"] == "root/10/repeat/0"
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["results"]["spills"][0]["reason"] == "overflow"
    assert "SPILL at" in (folder / "report.html").read_text()
    state = json.loads((folder / "sim_state.json").read_text())
    assert len(state["spills"]) == len(spills)


# -- 2. the tree is fingerprinted -------------------------------------------------------------------------

def killed_in_titration(tmp_path, rounds=3):
    protocol = tmp_path / "magnetite.yaml"
    protocol.write_text((ROOT / "trees" / "magnetite.yaml").read_text())
    folder = tmp_path / "run"
    proc = start("run", str(protocol), "--out", str(folder), "--speed", "600", "--quiet")
    try:
        wait_for(folder, lambda ev: sum(e["event"] == "action_finished" and e.get("reagent") == "NaOH"
                                        for e in ev) >= rounds)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    return protocol, folder


def naoh_rounds(events):
    return [e["action_id"].split("#")[1] for e in events
            if e["event"] == "action_finished" and e.get("reagent") == "NaOH" and e["ok"]]


def test_resume_refuses_a_changed_tree_and_accept_changes_matches_nodes_by_identity(tmp_path, capsys):
    protocol, folder = killed_in_titration(tmp_path)
    text = protocol.read_text()
    protocol.write_text(text.replace("  sequence:\n    - pick:", "  sequence:\n    - wait: 1 s\n    - pick:", 1))
    before = (folder / "journal.jsonl").read_text()
    capsys.readouterr()
    assert main(["resume", str(folder), "--quiet", "--interrupted", "rest"]) == 2
    err = capsys.readouterr().err
    assert "the expanded tree" in err and f"{protocol}:9:7: + root/0 wait" in err and "--accept-changes" in err
    assert (folder / "journal.jsonl").read_text() == before  # nothing written
    assert main(["resume", str(folder), "--quiet", "--interrupted", "rest", "--accept-changes",
                 "--speed", FAST]) == 0
    events = read_journal(folder)
    assert events[-1]["event"] == "safe_state"
    feso4 = [e for e in events if e["event"] == "action_finished" and e.get("reagent") == "FeSO4" and e["ok"]]
    assert len(feso4) == 1  # not dispensed again at the shifted position
    motions = [e.get("skill") for e in events if e["event"] == "action_finished" and e.get("kind") == "motion"]
    assert motions.count("postdispense") == 1 and motions.count("pour") == 1
    rounds = naoh_rounds(events)
    assert len(rounds) == len(set(rounds)) and rounds[0] == "r0"  # the loop kept its rounds (no restart)
    resumed = next(e for e in events if e["event"] == "run_resumed")
    assert any("root/0 wait" in c for c in resumed["accepted_changes"])
    total, rows = csv_total(folder)
    assert summary_of(folder)["dispensed_ml"]["NaOH"] == pytest.approx(total, abs=0.01)


def test_a_changed_volume_mid_titration_is_refused_then_applied_to_the_rounds_to_come(tmp_path, capsys):
    protocol, folder = killed_in_titration(tmp_path)
    # at most 45 rounds of 8 mL: the changed tree passes the chemistry pre-flight (100 of 8 mL would not)
    protocol.write_text(protocol.read_text().replace("{reagent: NaOH, volume: 4 mL}", "{reagent: NaOH, volume: 8 mL}")
                        .replace("at_most: 100 ", "at_most: 45 "))
    capsys.readouterr()
    assert main(["resume", str(folder), "--quiet", "--interrupted", "rest"]) == 2
    assert "8.0" in capsys.readouterr().err
    assert main(["resume", str(folder), "--quiet", "--interrupted", "done", "--accept-changes",
                 "--speed", FAST]) == 0
    events = read_journal(folder)
    doses = [round(e["volume_ml"]) for e in events if e["event"] == "action_finished" and e.get("reagent") == "NaOH"
             and e["ok"]]
    assert doses[:3] == [4, 4, 4] and set(doses[3:]) == {8}
    rounds = naoh_rounds(events)
    assert len(rounds) == len(set(rounds))  # no round done twice, the count went on


def test_a_changed_lab_file_is_refused_too(tmp_path, capsys):
    lab = tmp_path / "lab.yaml"
    lab.write_text((ROOT / "devices" / "sim_lab.yaml").read_text())
    folder = tmp_path / "run"
    proc = start("run", "trees/magnetite.yaml", "--lab", str(lab), "--out", str(folder), "--speed", "600", "--quiet")
    wait_for(folder, lambda ev: any(e["event"] == "action_finished" and e.get("reagent") == "FeSO4" for e in ev))
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    lab.write_text(lab.read_text().replace("watchdog: 2 s", "watchdog: 3 s"))
    capsys.readouterr()
    assert main(["resume", str(folder), "--quiet", "--interrupted", "redo"]) == 2
    assert f"lab file {lab.resolve()} changed" in capsys.readouterr().err


def test_the_issues_case_a_wait_inserted_then_redo_redoes_the_motion_not_a_dispense(tmp_path, capsys):
    """Killed during the postdispense motion just after the FeSO4 dose, '- wait: 1 s' added as the
    first step, then resume --accept-changes --interrupted redo: the motion is redone, FeSO4 is not."""
    protocol = tmp_path / "magnetite.yaml"
    protocol.write_text((ROOT / "trees" / "magnetite.yaml").read_text())
    folder = tmp_path / "run"
    proc = start("run", str(protocol), "--out", str(folder), "--speed", "10", "--quiet")
    try:
        wait_for(folder, lambda ev: any(e["event"] == "action_started" and e.get("skill") == "postdispense"
                                        for e in ev), timeout_s=120)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    events = read_journal(folder)
    if any(e["event"] == "action_finished" and e.get("skill") == "postdispense" for e in events):
        pytest.skip("the motion finished before the kill")
    protocol.write_text(protocol.read_text().replace("  sequence:\n    - pick:", "  sequence:\n    - wait: 1 s\n"
                                                                                  "    - pick:", 1))
    capsys.readouterr()
    assert main(["resume", str(folder), "--quiet", "--interrupted", "redo", "--accept-changes",
                 "--speed", FAST]) == 0
    events = read_journal(folder)
    feso4 = [e for e in events if e["event"] == "action_started" and e.get("reagent") == "FeSO4"]
    assert len(feso4) == 1
    redone = [e for e in events if e["event"] == "action_started" and e.get("skill") == "postdispense"]
    assert len(redone) == 2 and redone[1]["path"] == "root/4"  # its new place, after the inserted wait
    rounds = naoh_rounds(events)
    assert len(rounds) == len(set(rounds)) and len(rounds) <= 100
    assert json.loads((folder / "summary.json").read_text())["results"]["spills"] == []


def test_a_dose_with_nothing_under_the_spout_at_run_time_is_a_spill_that_fails_the_leaf(tmp_path, capsys):
    bench = protocol_variant(tmp_path, "bench.yaml", ("    - predispense: {reagent: FeSO4}\n", ""))
    folder = tmp_path / "run"
    assert main(["run", str(bench), "--out", str(folder), "--quiet", "--no-preflight"]) == 1
    events = read_journal(folder)
    spill = [e for e in events if e["event"] == "spill"]
    assert spill and all(e["reason"] == "nothing under the spout" and e["path"] == "root/1" for e in spill)
    assert sum(e["volume_ml"] for e in spill) == pytest.approx(100.0, rel=0.025)  # one a valve opening
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "failed" and "spilled" in summary["reason"]
    assert summary["results"]["dispensed_ml"]["FeSO4"] == pytest.approx(100.0, abs=0.01)  # it left the reservoir


def test_summary_json_is_strict_json_even_with_a_non_finite_figure(tmp_path):
    """(--speed inf once put Infinity and NaN into summary.json; a clock figure that is not finite is null.)"""
    from types import SimpleNamespace

    from bt_lab.run.runner import RunOutcome
    from bt_lab.run.session import _write_summary

    folder = tmp_path / "run"
    assert main(["run", "trees/pick_pour_place.yaml", "--out", str(folder), "--quiet"]) == 0
    _write_summary(folder, SimpleNamespace(name="p"), RunOutcome("aborted", "x", 0, 0.0, float("inf")), 0.0)
    text = (folder / "summary.json").read_text()
    summary = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in summary.json"))
    assert summary["durations"]["run_clock_s"] is None


def test_the_capacity_comes_from_the_labware_model(tmp_path, capsys):
    lab = tmp_path / "lab.yaml"
    text = (ROOT / "devices" / "sim_lab.yaml").read_text()
    assert "flask:            {kind: flask, at: flask}" in text
    lab.write_text(text.replace("flask:            {kind: flask, at: flask}",
                                "flask:            {kind: flask, at: flask, capacity: 400 mL}"))
    assert main(["run", "trees/magnetite.yaml", "--lab", str(lab), "--out", str(tmp_path / "run"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "the flask (400 mL) would overflow" in err and "in round 76 of 100" in err


def test_after_a_cut_titrant_dose_marked_done_the_titration_row_counts_the_titrant(tmp_path, capsys):
    """(Found by the soak.) Killed during the first NaOH dose, marked done: the next pH row's volume is
    the NaOH total (what the cut dose delivered), not the FeSO4 dispensed before it."""
    folder = tmp_path / "run"
    proc = start("run", "trees/magnetite.yaml", "--out", str(folder), "--speed", "100", "--quiet")
    try:
        wait_for(folder, lambda ev: any(e["event"] == "valve_opened" and e.get("reagent") == "NaOH" for e in ev),
                 timeout_s=120)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    events = read_journal(folder)
    if any(e["event"] == "action_finished" and e.get("reagent") == "NaOH" for e in events):
        pytest.skip("the first NaOH dose finished before the kill")
    assert main(["resume", str(folder), "--quiet", "--interrupted", "done", "--speed", FAST]) == 0
    events = read_journal(folder)
    cut = next(e for e in events if e["event"] == "dispense_cancelled")
    first_row = next(e for e in events if e["event"] == "measurement" and "total_dispensed_ml" in e)
    assert first_row["titrant"] == "NaOH"
    assert first_row["total_dispensed_ml"] == pytest.approx(cut["volume_ml"], abs=1e-3)
    total, rows = csv_total(folder)
    assert summary_of(folder)["dispensed_ml"]["NaOH"] == pytest.approx(total, abs=0.01)


def test_a_change_accepted_on_resume_is_checked_by_the_chemistry_pre_flight(tmp_path, capsys):
    """(review 9) --accept-changes once skipped the volume check: a titrant dose raised from 4 mL to
    300 mL went on and overflowed the flask. The changed tree is refused, located, before a drop."""
    protocol, folder = killed_in_titration(tmp_path)
    protocol.write_text(protocol.read_text().replace("{reagent: NaOH, volume: 4 mL}",
                                                     "{reagent: NaOH, volume: 300 mL}"))
    before = (folder / "journal.jsonl").read_text()
    capsys.readouterr()
    assert main(["resume", str(folder), "--quiet", "--interrupted", "done", "--accept-changes",
                 "--speed", FAST]) == 2
    err = capsys.readouterr().err
    assert f"{protocol}:30:15:" in err and "would overflow" in err and "Traceback" not in err, err
    assert (folder / "journal.jsonl").read_text() == before  # nothing written, no drop dispensed


def test_rest_after_an_accepted_volume_change_delivers_what_the_new_tree_asks(tmp_path, capsys):
    """(review 9) a cut 100 mL dose whose node now asks less: ``--interrupted rest --accept-changes``
    delivered the rest of the OLD 100 mL (the journal's request), more than the protocol now asks."""
    protocol = tmp_path / "magnetite.yaml"
    protocol.write_text((ROOT / "trees" / "magnetite.yaml").read_text())
    folder = tmp_path / "run"
    proc = start("run", str(protocol), "--out", str(folder), "--speed", "100", "--quiet")
    try:
        wait_for(folder, lambda ev: any(e["event"] == "valve_open" and e.get("reagent") == "FeSO4" for e in ev))
        time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    cut = next(e for e in read_journal(folder) if e["event"] == "dispense_cancelled")["volume_ml"]
    assert 0 < cut < 80
    new = float(int(cut) + 10)
    protocol.write_text(protocol.read_text().replace("{reagent: FeSO4, volume: 100 mL}",
                                                     f"{{reagent: FeSO4, volume: {new:g} mL}}"))
    capsys.readouterr()
    assert main(["resume", str(folder), "--quiet", "--interrupted", "rest", "--accept-changes",
                 "--speed", FAST]) == 0
    events = read_journal(folder)
    rest = next(e for e in events if e["event"] == "interrupted_rest")
    assert rest["rest_ml"] == pytest.approx(new - cut, abs=0.001)
    assert summary_of(folder)["dispensed_ml"]["FeSO4"] == pytest.approx(new, abs=0.05)


def test_every_child_of_a_selector_counts_in_the_chemistry_pre_flight(tmp_path, capsys):
    """(review 9) the pre-flight walked a selector's first child only: the documented
    ``selector: [ph_at_least: 12, dispense ...]`` counted the condition and never the dose, so 100 rounds
    of 8 mL (800 mL into a 500 mL flask) passed. A selector's later child runs when an earlier one fails
    (which may have dosed already): its volume counts too."""
    bad = protocol_variant(tmp_path, "sel.yaml", ("            - dispense: {reagent: NaOH, volume: 4 mL}\n",
                                                  "            - selector:\n"
                                                  "                - ph_at_least: {probe: ph, value: 12}\n"
                                                  "                - dispense: {reagent: NaOH, volume: 8 mL}\n"))
    assert main(["run", str(bad), "--out", str(tmp_path / "run"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:32:19:" in err and "flask (500 mL) would overflow" in err, err
    assert not (tmp_path / "run").exists()
    good = protocol_variant(tmp_path, "sel_ok.yaml", ("            - dispense: {reagent: NaOH, volume: 4 mL}\n",
                                                      "            - selector:\n"
                                                      "                - ph_at_least: {probe: ph, value: 12}\n"
                                                      "                - dispense: {reagent: NaOH, volume: 4 mL}\n"))
    assert main(["validate", str(good), "--lab", "devices/sim_lab.yaml"]) == 0


#: bt-lab killed (SIGKILL) inside the serial round trip of round 5's NaOH opening: the board has it (the
#: simulated world's valve is open), the host died before journaling the board's confirmation
KILLED_BEFORE_CONFIRMATION = (
    "import os, signal, sys\n"
    "from bt_lab.run import journal\n"
    "original = journal.JournalRecorder.emit\n"
    "def emit(self, event):\n"
    "    if event.EVENT == 'valve_opened' and str(event.action_id).endswith('#r5'):\n"
    "        os.kill(os.getpid(), signal.SIGKILL)\n"
    "    return original(self, event)\n"
    "journal.JournalRecorder.emit = emit\n"
    "from bt_lab.cli import main\n"
    "sys.exit(main())\n")


def test_done_after_a_kill_between_valve_open_and_its_confirmation_counts_the_opening(tmp_path, capsys):
    """(the flaky titration-loop test of test_sim_persistence) the operator sees the dose in the flask
    and says ``done``: the opening that was sent and never confirmed ran, so it counts (``assumed_ml``);
    it was counted 0, and the titration's next row repeated the volume before it (a step of 0 mL)."""
    folder = tmp_path / "run"
    r = subprocess.run([sys.executable, "-c", KILLED_BEFORE_CONFIRMATION, "run", "trees/magnetite.yaml",
                        "--out", str(folder), "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == -signal.SIGKILL, r.stderr
    saved = json.loads((folder / "sim_state.json").read_text())
    assert "NaOH" in saved["open_valves"]  # the board had it: the NaOH is on its way into the flask
    opened = [e for e in read_journal(folder) if e["event"] == "valve_open" and e["action_id"].endswith("#r5")]
    assert len(opened) == 1 and opened[0]["before_ml"] == 0.0  # one opening makes a 4 mL dose
    capsys.readouterr()
    assert main(["resume", str(folder), "--quiet"]) == 3
    err = capsys.readouterr().err
    assert "up to 4.0: the last opening was sent and never confirmed" in err and "'done' records 4.0 mL" in err, err
    assert main(["resume", str(folder), "--quiet", "--interrupted", "done", "--speed", FAST]) == 0
    events = read_journal(folder)
    (decision,) = [e for e in events if e["event"] == "interrupted_marked_done"]
    assert decision["assumed_ml"] == pytest.approx(4.0) and decision["delivered_ml"] == pytest.approx(4.0)
    rows = (folder / "data" / "titration.csv").read_text().splitlines()[1:]
    volumes = [float(r.split(",")[0]) for r in rows]
    steps = [round(b - a, 2) for a, b in zip(volumes, volumes[1:])]
    assert steps and all(s == pytest.approx(4.0, abs=0.01) for s in steps), steps
    results = summary_of(folder)
    assert results["dispensed_ml"]["NaOH"] == pytest.approx(volumes[-1], abs=0.01)
    flask = world(folder)["flask"]["contents"]["NaOH"]
    assert flask == pytest.approx(results["dispensed_ml"]["NaOH"], rel=0.025)  # the flow is within 2 % of the model
