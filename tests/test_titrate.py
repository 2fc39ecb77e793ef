"""Issue 13, "a dose from a reading": the ``titrate`` node (bt_lab/tree/titrate.py): the dose rule, its
ends (within the tolerance, overshoot, the total used), pre-flight's bound, the console, a kill -9 in the
middle and the resume, and the shipped trees/magnetite_ph10.yaml on the simulated lab."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from py_trees.common import Status

from bt_lab.run.journal import read_journal
from bt_lab.run.volumes import check_volumes
from bt_lab.testing import TickFailed, make_context, mock_bench, tick_until
from bt_lab.tree.builder import build_tree
from bt_lab.tree.loader import loads_protocol
from bt_lab.tree.titrate import next_dose_ml

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-c", "import sys; from bt_lab.cli import main; sys.exit(main())"]


def titrate_tree(**over):
    p = {"reagent": "NaOH", "probe": "ph", "target": "10", "largest_dose": "10 mL", "smallest_dose": "0.1 mL",
         "total": "300 mL", "settle": "30 s"}
    p.update(over)
    return "protocol: t\ntree:\n  titrate: {" + ", ".join(f"{k}: {v}" for k, v in p.items()) + "}\n"


def run_on_mocks(curve, **over):
    bench = mock_bench(ph_curve=curve)
    ctx = make_context(bench)
    root = build_tree(loads_protocol(titrate_tree(**over), lab=bench.lab).root, ctx)
    return bench, ctx, root


def doses(events):
    return [e for e in events if e["event"] == "action_started" and e.get("kind") == "dispense"]


# -- the dose rule ---------------------------------------------------------------------------------------

def test_the_first_dose_is_the_largest_then_a_damped_secant_step():
    assert next_dose_ml([(0.0, 3.0)], 10.0, 10.0, 0.1, 300.0) == 10.0
    # 2 pH per 10 mL, 2 pH to go: the full secant step is 10 mL; damped by 0.5 it is 5 mL, by 0.15 1.5 mL
    assert next_dose_ml([(0.0, 6.0), (10.0, 8.0)], 10.0, 50.0, 0.1, 300.0, damping=0.5) == pytest.approx(5.0)
    assert next_dose_ml([(0.0, 6.0), (10.0, 8.0)], 10.0, 50.0, 0.1, 300.0, damping=0.15) == pytest.approx(1.5)


def test_a_dose_is_clamped_to_its_bounds_what_is_left_and_twice_the_last():
    flat = [(0.0, 7.0), (10.0, 7.01)]  # a flat stretch: the secant step is huge
    assert next_dose_ml(flat, 10.0, 10.0, 0.1, 300.0) == 10.0  # at most largest (and twice the last: 20)
    assert next_dose_ml([(0.0, 7.0), (1.0, 7.01)], 10.0, 10.0, 0.1, 300.0) == pytest.approx(2.0)  # twice the last
    steep = [(0.0, 9.0), (1.0, 9.9)]  # 0.1 pH to go at 0.9 pH/mL: 0.017 mL, raised to the smallest
    assert next_dose_ml(steep, 10.0, 10.0, 0.1, 300.0) == 0.1
    assert next_dose_ml(flat, 10.0, 10.0, 0.1, 4.0) == 4.0  # what is left of the total
    assert next_dose_ml([(0.0, 7.0), (2.0, 6.99)], 10.0, 10.0, 0.1, 300.0) == 2.0  # noise: the last dose again
    # a falling titration (acid into base) follows the same rule
    assert next_dose_ml([(0.0, 12.0), (1.0, 11.0)], 10.0, 10.0, 0.1, 300.0, damping=0.5) == pytest.approx(0.5)


def test_a_scripted_curve_is_titrated_with_doses_that_shrink_near_the_target():
    bench, ctx, root = run_on_mocks(lambda v: 2.0 + 8.0 * (v / 100.0) ** 4)  # steepening, pH 10 at 100 mL
    assert tick_until(root, bench.clock) == Status.SUCCESS
    assert abs(bench.chemistry.ph() - 10.0) <= 0.2
    volumes = [e["volume_ml"] for e in doses(ctx.recorder.events)]
    assert volumes[0] == 10.0 and volumes[-1] < 2.0 and sum(volumes) == pytest.approx(bench.chemistry.added_ml["naoh"])
    # each dose is an ordinary dispense action, its computed volume and the reading in action_started
    started = doses(ctx.recorder.events)
    assert all(e["computed"] and e["requested_ml"] == e["volume_ml"] and "ph" in e for e in started)
    assert len({e["action_id"] for e in started}) == len(started)
    ph = [e for e in ctx.recorder.events if e["event"] == "measurement" and e["kind"] == "ph"]
    assert len(ph) == len(started) + 1  # a reading before every dose and one after the last
    assert bench.clock.now() >= 30.0 * len(started)  # settled after every dose


def test_a_fresh_reading_is_reused_for_the_first_round():
    bench = mock_bench(ph_curve=lambda v: 2.0 + 8.0 * (v / 100.0) ** 4)
    ctx = make_context(bench)
    text = ("protocol: t\ntree:\n  sequence:\n    - measure: {probe: ph}\n    - titrate: {reagent: NaOH, "
            "target: 10, largest_dose: 10 mL, smallest_dose: 0.1 mL, total: 300 mL}\n")
    root = build_tree(loads_protocol(text, lab=bench.lab).root, ctx)
    assert tick_until(root, bench.clock) == Status.SUCCESS
    first = [e for e in ctx.recorder.events if e["event"] == "measurement"][:2]
    assert first[1]["source"] == "reused" and first[1]["value"] == first[0]["value"]
    assert len(bench.probes["ph"].called("request")) == len(doses(ctx.recorder.events)) + 1  # read once


def test_overshoot_fails_with_the_reason():
    bench, ctx, root = run_on_mocks(lambda v: 3.0 if v < 5.0 else 12.5)  # a cliff: the first dose is past it
    with pytest.raises(TickFailed) as failed:
        tick_until(root, bench.clock)
    assert "overshoot: pH 12.50 is past the target 10 +- 0.2" in failed.value.reason
    assert len(doses(ctx.recorder.events)) == 1
    end, = [e for e in ctx.recorder.events if e["event"] == "titration_finished"]
    assert end["status"] == "FAILURE" and "overshoot" in end["reason"]


def test_the_total_caps_what_it_adds():
    bench, ctx, root = run_on_mocks(lambda v: 7.0, total="25 mL")  # the pH never moves
    with pytest.raises(TickFailed) as failed:
        tick_until(root, bench.clock)
    assert "used all 25 mL of NaOH (total)" in failed.value.reason
    assert bench.chemistry.added_ml["naoh"] == pytest.approx(25.0)
    assert [e["volume_ml"] for e in doses(ctx.recorder.events)] == pytest.approx([10.0, 10.0, 5.0])


def test_a_probe_error_fails_the_titration_after_its_attempts():
    bench, ctx, root = run_on_mocks(lambda v: 7.0, attempts="3")
    bench.probes["ph"].fail = True
    with pytest.raises(TickFailed) as failed:
        tick_until(root, bench.clock)
    assert "mock probe: no reading" in failed.value.reason
    assert len(bench.probes["ph"].called("request")) == 3 and not doses(ctx.recorder.events)


# -- validate and pre-flight -----------------------------------------------------------------------------

def test_a_smallest_dose_above_the_largest_is_a_located_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(titrate_tree(smallest_dose="20 mL"))
    r = subprocess.run(CLI + ["validate", str(bad)], check=False, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"{bad}:3:" in r.stderr and "'smallest_dose' of titrate (20) is more than 'largest_dose' (10)" in r.stderr


def test_preflight_bounds_the_total_a_flask_overflow_and_an_empty_reservoir_are_refused(tmp_path):
    text = (ROOT / "trees" / "magnetite_ph10.yaml").read_text()
    bench = mock_bench()
    ok = check_volumes(loads_protocol(text, lab=bench.lab), bench.lab)
    assert ok.ok and ok.fills["flask"] == pytest.approx(400.0)  # 100 mL FeSO4 + the whole 300 mL total
    over = check_volumes(loads_protocol(text.replace("total: 300 mL", "total: 420 mL"), lab=bench.lab), bench.lab)
    assert any("flask (500 mL) would overflow" in p.message for p in over.problems)
    assert over.problems[0].line == text.splitlines().index("    - titrate:") + 1
    empty = check_volumes(loads_protocol(text.replace("total: 300 mL", "total: 460 mL"), lab=bench.lab), bench.lab)
    assert any("draws 460 mL of NaOH with 450 mL left" in p.message for p in empty.problems)
    bad = tmp_path / "over.yaml"
    bad.write_text(text.replace("total: 300 mL", "total: 420 mL"))
    r = subprocess.run(CLI + ["run", str(bad), "--out", str(tmp_path / "run"), "--quiet"], check=False, cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode in (1, 2) and "would overflow" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "run").exists() or not any(
        e.get("kind") == "dispense" for e in read_journal(tmp_path / "run") if e["event"] == "action_started")


def test_schema_knows_titrate(capsys):
    import jsonschema
    import yaml

    from bt_lab.cli import main

    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert "titrate" in json.dumps(schema)
    tree = yaml.safe_load((ROOT / "trees" / "magnetite_ph10.yaml").read_text())
    jsonschema.validate(tree, schema)
    tree["tree"]["sequence"][-3]["titrate"]["largest"] = tree["tree"]["sequence"][-3]["titrate"].pop("largest_dose")
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(tree, schema)


# -- the shipped example on the simulated lab ------------------------------------------------------------

def final_ph(folder):
    return [e["value"] for e in read_journal(folder) if e["event"] == "measurement" and e["kind"] == "ph"][-1]


def test_magnetite_ph10_ends_within_the_tolerance_where_fixed_doses_overshoot(tmp_path, capsys):
    from bt_lab.cli import main

    assert main(["run", "trees/magnetite_ph10.yaml", "--out", str(tmp_path / "titrate")]) == 0
    out = capsys.readouterr().out
    assert abs(final_ph(tmp_path / "titrate") - 10.0) <= 0.2
    events = read_journal(tmp_path / "titrate")
    volumes = [e["volume_ml"] for e in doses(events) if e.get("reagent") == "NaOH"]
    assert volumes[0] == 10.0 and min(volumes) < 0.5  # doses got smaller near the target
    assert all(f"{v:.2f} mL" in out for v in volumes)  # the console shows each computed volume
    from bt_lab.run.report.html import write_report

    report = write_report(tmp_path / "titrate").read_text()  # and the report's titration section
    assert f"{len(volumes)} doses computed from the readings" in report
    assert ", ".join(f"{v:.2f}" for v in volumes) + " mL" in report
    rows = (tmp_path / "titrate" / "data" / "titration.csv").read_text().splitlines()[1:]
    assert len(rows) == len(volumes) + 1  # the 0 mL row and one per dose, on the NaOH axis
    assert rows[0].startswith("0.0,") and float(rows[-1].split(",")[0]) == pytest.approx(sum(volumes), abs=0.01)  # (written at 0.01 mL)
    # today's fixed-dose loop, stopping at pH 10 instead of 12, overshoots (to about 11.2)
    fixed = tmp_path / "fixed.yaml"
    fixed.write_text((ROOT / "trees" / "magnetite.yaml").read_text().replace("value: 12}", "value: 10}"))
    assert main(["run", str(fixed), "--out", str(tmp_path / "fixed"), "--quiet"]) == 0
    assert final_ph(tmp_path / "fixed") > 11.0


def test_a_kill_in_the_middle_of_the_titration_and_a_resume_give_no_dose_twice(tmp_path):
    protocol = tmp_path / "magnetite_ph10.yaml"
    protocol.write_text((ROOT / "trees" / "magnetite_ph10.yaml").read_text())
    folder = tmp_path / "run"
    proc = subprocess.Popen(CLI + ["run", str(protocol), "--out", str(folder), "--speed", "600", "--quiet"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120:  # killed after 5 computed doses: the secant step under way
            if sum(e["event"] == "action_finished" and e.get("kind") == "dispense" and e.get("reagent") == "NaOH"
                   for e in read_journal(folder)) >= 5:
                break
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    before = read_journal(folder)
    done_before = {e["action_id"]: e for e in before if e["event"] == "action_finished" and e.get("reagent") == "NaOH"}
    assert 5 <= len(done_before) and not any(e["event"] == "titration_finished" for e in before)
    open_doses = [e for e in doses(before) if e["action_id"] not in done_before and e.get("reagent") == "NaOH"]
    args = ["resume", str(folder), "--quiet"] + (["--interrupted", "done"] if open_doses else [])
    r = subprocess.run(CLI + args, check=False, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    events = read_journal(folder)
    finished = [e["action_id"] for e in events if e["event"] == "action_finished" and e.get("ok", True)]
    assert len(finished) == len(set(finished))  # no action twice, no dose twice
    started = [e["action_id"] for e in doses(events) if e.get("reagent") == "NaOH"]
    assert len(started) == len(set(started))
    assert abs(final_ph(folder) - 10.0) <= 0.2
    # the resumed doses were computed from the journaled readings: the same rule over the whole record
    ph = [(e["titrant_ml"], e["value"]) for e in events if e["event"] == "measurement" and "titrant_ml" in e]
    later = [e for e in doses(events) if e.get("reagent") == "NaOH" and e["action_id"] not in done_before
             and e["action_id"] not in {o["action_id"] for o in open_doses}]
    assert later
    for dose in later:
        k = next(i for i, (v, _) in enumerate(ph) if v >= ph[0][0] + dose["titration_used_ml"] - 1e-6)
        expected = next_dose_ml(ph[:k + 1], 10.0, 10.0, 0.1, 300.0 - dose["titration_used_ml"])
        assert dose["volume_ml"] == pytest.approx(expected, abs=1e-3)  # (the journal's 0.1 uL resolution)


def test_a_probe_dropout_is_retried_settle_apart_and_the_titration_goes_on():
    bench, ctx, root = run_on_mocks(lambda v: 2.0 + 8.0 * (v / 100.0) ** 4, attempts="3")
    bench.probes["ph"].drop = {2}  # the third reading drops out
    assert tick_until(root, bench.clock) == Status.SUCCESS
    assert len(bench.probes["ph"].called("request")) == len(doses(ctx.recorder.events)) + 2
    ids = [e["action_id"] for e in ctx.recorder.events if e["event"] == "measurement"]
    assert "root/read#r2.r1" in ids and "root/read#r2.r0" not in ids  # round 2's second attempt


def test_a_falling_curve_is_titrated_down_to_the_target_and_its_overshoot_is_below_it():
    bench, ctx, root = run_on_mocks(lambda v: 12.0 - 3.0 * (v / 50.0) ** 2)  # pH 10 at about 40.8 mL
    assert tick_until(root, bench.clock) == Status.SUCCESS
    assert abs(bench.chemistry.ph() - 10.0) <= 0.2
    bench, ctx, root = run_on_mocks(lambda v: 12.0 if v < 5.0 else 8.0)
    with pytest.raises(TickFailed) as failed:
        tick_until(root, bench.clock)
    assert "overshoot: pH 8.00 is past the target 10" in failed.value.reason
