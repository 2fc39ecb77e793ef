"""bt-lab run / plan / resume from the command line, on the simulated lab: exit codes, the journal, the
data files, pre-flight refusal, fault injection, Ctrl-C and SIGTERM."""

import csv
import json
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


def bt_lab(*args, **kw):
    return subprocess.run(CLI + list(args), cwd=ROOT, capture_output=True, text=True, timeout=240, **kw)


def journal(folder):
    return read_journal(folder)


def test_run_writes_a_journal_and_ends_safe(tmp_path):
    r = bt_lab("run", "trees/pick_pour_place.yaml", "--out", str(tmp_path / "run"))
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    lines = (tmp_path / "run" / "journal.jsonl").read_text().splitlines()
    events = [json.loads(line) for line in lines]
    assert all("time" in e and "event" in e for e in events)
    assert events[0]["event"] == "run_started"
    assert events[-1]["event"] == "safe_state"
    assert "arm stopped" in events[-1]["made_safe"]
    motions = [e for e in events if e["event"] == "action_finished" and e["kind"] == "motion"]
    assert [m["skill"] for m in motions] == ["pick", "pour", "place"]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] == "success"
    assert "[0:00:00.0] pick beaker_pick" in r.stdout  # progress: the leaf and the run's time


def test_bad_protocol_is_exit_2_with_locations_and_no_traceback(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("protocol: x\ntree:\n  sequence:\n    - dispense: {reagent: NaOH, volume: 4 s}\n"
                   "    - pik: {object: flask}\n")
    r = bt_lab("run", str(bad), "--out", str(tmp_path / "run"))
    assert r.returncode == 2
    assert f"{bad}:4:" in r.stderr and f"{bad}:5:" in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "run").exists()  # nothing was started


def infeasible_lab(tmp_path) -> Path:
    text = (ROOT / "devices" / "sim_lab.yaml").read_text()
    old = "flask:            {position: [0.55, 0.15, 0.14]"
    assert old in text
    lab = tmp_path / "far_lab.yaml"
    # out of the tool's reach (0.95 m from the shoulder), not of the flask's nearest point (the lab check)
    lab.write_text(text.replace(old, "flask:            {position: [1.00, 0.15, 0.14]"))
    return lab


def test_plan_names_the_motion_that_cannot_be_planned(tmp_path):
    lab = infeasible_lab(tmp_path)
    r = bt_lab("plan", "trees/pick_pour_place.yaml", "--lab", str(lab))
    assert r.returncode == 1
    assert "FAIL" in r.stdout and "pour flask" in r.stdout and "unreachable" in r.stdout
    assert "ok    root/0" in r.stdout  # the pick before it plans
    assert "trees/pick_pour_place.yaml:" in r.stderr and "cannot plan pour at flask" in r.stderr


def test_run_refuses_to_start_when_a_motion_cannot_be_planned(tmp_path):
    lab = infeasible_lab(tmp_path)
    out = tmp_path / "run"
    r = bt_lab("run", "trees/pick_pour_place.yaml", "--lab", str(lab), "--out", str(out))
    assert r.returncode == 2
    assert "cannot plan pour at flask" in r.stderr and "did not start" in r.stderr
    events = journal(out)
    assert not [e for e in events if e["event"] == "action_started"]  # nothing moved
    assert [e["ok"] for e in events if e["event"] == "preflight"] == [True, False, True]
    assert events[-1]["event"] == "safe_state"


def test_ph_dropout_is_recovered_by_the_retry(tmp_path):
    out = tmp_path / "run"
    r = bt_lab("run", "trees/magnetite.yaml", "--out", str(out), "--quiet", "--fault", "ph-dropout@30min")
    assert r.returncode == 0, r.stdout + r.stderr
    events = journal(out)
    assert [e for e in events if e["event"] == "fault_injected" and e["fault"] == "ph-dropout"]
    failed_reads = [e for e in events if e["event"] == "leaf_failed" and e["node"] == "measure"]
    assert failed_reads, "the dropout should have failed at least one read"
    rows = list(csv.DictReader(open(out / "data" / "titration.csv")))
    assert float(rows[-1]["measured_pH"]) >= 12


@pytest.mark.parametrize("fault,at,reason", [
    ("serial-disconnect", "25min", "Arduino"),
    ("robot-stop", "2s", "robot-stop"),
])
def test_faults_end_the_run_safe_with_a_reason(tmp_path, fault, at, reason):
    out = tmp_path / "run"
    r = bt_lab("run", "trees/magnetite.yaml", "--out", str(out), "--quiet", "--fault", f"{fault}@{at}")
    assert r.returncode == 1, r.stdout + r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed"
    assert reason.lower() in summary["reason"].lower(), summary["reason"]
    events = journal(out)
    assert events[-1]["event"] == "safe_state"
    assert any(e["event"] == "fault_injected" for e in events)


def test_camera_failure_fails_the_capture(tmp_path):
    proto = tmp_path / "snap.yaml"
    proto.write_text("protocol: snap\ntree:\n  sequence:\n    - wait: 10 min\n"
                     "    - capture: {name: vial_a, vial: vial_a}\n")
    out = tmp_path / "run"
    r = bt_lab("run", str(proto), "--out", str(out), "--quiet", "--fault", "camera-fail@5min")
    assert r.returncode == 1
    summary = json.loads((out / "summary.json").read_text())
    assert "camera" in summary["reason"].lower()


def test_bad_fault_is_bad_input(tmp_path):
    r = bt_lab("run", "trees/magnetite.yaml", "--fault", "meteor@1h")
    assert r.returncode == 2 and "serial-disconnect" in r.stderr


def test_titration_file_matches_the_journal(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "trees/magnetite.yaml", "--out", str(out), "--quiet"]) == 0
    events = journal(out)
    measured = [e for e in events if e["event"] == "measurement" and e["kind"] == "ph"
                and e.get("source") != "condition"]  # a row per addition; checks stay in the journal
    rows = list(csv.DictReader(open(out / "data" / "titration.csv")))
    # the 0 mL row first (issue 13): the last pH read before the first NaOH dose, the loop's first check
    first_dose = next(i for i, e in enumerate(events) if e["event"] == "action_started"
                      and e.get("reagent") == "NaOH")
    before = [e for e in events[:first_dose] if e["event"] == "measurement" and e["kind"] == "ph"][-1]
    assert before["source"] == "condition" and float(rows[0]["total_dispensed_ml"]) == 0.0
    assert float(rows[0]["measured_pH"]) == pytest.approx(before["value"]) and rows[0]["pH_first_derivative"] == ""
    rows = rows[1:]
    assert len(rows) == len(measured) > 40
    for row, e in zip(rows, measured):
        assert float(row["measured_pH"]) == pytest.approx(e["value"])
        assert float(row["total_dispensed_ml"]) == pytest.approx(e["total_dispensed_ml"])
    naoh = [e for e in events if e["event"] == "action_finished" and e["kind"] == "dispense"
            and e["reagent"] == "NaOH"]
    assert float(rows[-1]["total_dispensed_ml"]) == pytest.approx(sum(e["volume_ml"] for e in naoh), abs=1e-3)
    ids = [e["action_id"] for e in naoh]
    assert len(ids) == len(set(ids))
    relays = [e for e in events if e["event"] == "action_finished" and e["kind"] == "relay"]
    assert all("relay" in e and "on" in e for e in relays)


def start(tmp_path, *extra):
    out = tmp_path / "run"
    # 100x real time: the protocol takes ~30 s of wall time, far longer than the test needs
    proc = subprocess.Popen(CLI + ["run", "trees/magnetite.yaml", "--out", str(out), "--speed", "100",
                                   *extra], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            stdin=subprocess.DEVNULL, text=True)
    return proc, out


def wait_for(folder, event, timeout=60, count=1):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if sum(e["event"] == event for e in journal(folder)) >= count:
            return
        time.sleep(0.1)
    raise AssertionError(f"no {event} in the journal")


@pytest.fixture
def started(tmp_path):
    """A magnetite run in a subprocess, killed at the end of the test whatever happened."""
    procs = []

    def _start(*extra):
        proc, out = start(tmp_path, *extra)
        procs.append(proc)
        return proc, out

    yield _start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def test_sigterm_aborts_and_switches_the_heater_off(started):
    proc, out = started("--quiet")
    wait_for(out, "action_started")
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "aborted" and "SIGTERM" in summary["reason"]
    last = journal(out)[-1]
    assert last["event"] == "safe_state" and any("relays off" in s for s in last["made_safe"])


def test_ctrl_c_pauses_at_a_safe_point_then_goes_on(started):
    proc, out = started()
    wait_for(out, "action_started")
    proc.send_signal(signal.SIGINT)
    wait_for(out, "paused")
    events = journal(out)
    started = {e["action_id"] for e in events if e["event"] == "action_started"}
    finished = {e["action_id"] for e in events if e["event"] == "action_finished"}
    assert started == finished  # no action was cut in half
    time.sleep(0.5)
    assert not [e for e in journal(out)[len(events):] if e["event"] == "action_started"]  # held
    proc.send_signal(signal.SIGUSR1)
    wait_for(out, "unpaused")
    proc.send_signal(signal.SIGINT)  # pause again ...
    wait_for(out, "paused", count=2)
    proc.send_signal(signal.SIGINT)  # ... and a second Ctrl-C aborts
    assert proc.wait(timeout=60) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "aborted"
    assert journal(out)[-1]["event"] == "safe_state"


def test_a_camera_fail_window_ends_so_a_retry_succeeds(tmp_path):
    """``camera-fail@T+D``: the camera fails from T for D, then works again (issue 13)."""
    proto = tmp_path / "snap.yaml"
    proto.write_text("protocol: snap\ntree:\n  sequence:\n    - wait: 10 min\n"
                     "    - retry:\n        times: 5\n        pause: 1 min\n"
                     "        do: {capture: {name: vial_a, vial: vial_a}}\n")
    out = tmp_path / "run"
    r = bt_lab("run", str(proto), "--out", str(out), "--quiet", "--fault", "camera-fail@9min+2.5 min")
    assert r.returncode == 0, r.stderr
    events = journal(out)
    captures = [e for e in events if e["event"] == "action_finished" and e["kind"] == "image"]
    assert [e["ok"] for e in captures] == [False, False, True]  # at 10 and 11 min inside the window, then 12
    assert captures[-1]["time"] >= 9 * 60 + 150 > captures[-2]["time"]
    assert all("CameraError" in e["reason"] for e in captures[:2])
    assert (out / captures[-1]["file"]).is_file()
    # without a duration the fault stays: every retry fails
    r = bt_lab("run", str(proto), "--out", str(tmp_path / "run2"), "--quiet", "--fault", "camera-fail@9min")
    assert r.returncode == 1


def test_only_windowed_faults_take_a_duration(tmp_path):
    r = bt_lab("run", "trees/magnetite.yaml", "--fault", "robot-stop@1h+2min")
    assert r.returncode == 2 and "camera-fail" in r.stderr and "Traceback" not in r.stderr
    r = bt_lab("run", "trees/magnetite.yaml", "--fault", "camera-fail@1h+")
    assert r.returncode == 2 and "Traceback" not in r.stderr
